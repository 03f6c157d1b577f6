"""IRLS M-estimators in the Gauss-Newton refinement: a moving patch stops pulling the camera's motion."""

import pytest
import torch
import torch.nn.functional as F

from stn_stab.geometry import normalized_from_pixel_matrix, pixel_from_normalized_matrix
from stn_stab.motion.full_frame import local_contrast_normalize
from stn_stab.motion.refine import (
    DominantMotionRefiner,
    LucasKanadeRefiner,
    dominant_motion_refine,
    dominant_motion_refine_with_confidence,
    lucas_kanade_refine,
    lucas_kanade_refine_with_confidence,
    robust_weights,
)

HEIGHT, WIDTH = 96, 128


def _texture(seed: int, height: int, width: int, cell: int = 4) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    noise = torch.randn(1, 1, height // cell, width // cell, generator=g)
    return F.interpolate(noise, size=[height, width], mode="bicubic", align_corners=False)


def _shift(image: torch.Tensor, dx: float, dy: float) -> torch.Tensor:
    """``out(x) = image(x + d)``: sub-pixel resampling."""
    h, w = image.shape[-2:]
    theta = torch.tensor([[[1.0, 0.0, 2.0 * dx / (w - 1)], [0.0, 1.0, 2.0 * dy / (h - 1)]]])
    grid = F.affine_grid(theta, [1, 1, h, w], align_corners=True)
    return F.grid_sample(image, grid, align_corners=True)


def _pair(camera=(1.0, 0.5), obj=(2.5, -1.0), share=0.2):
    """Background moving by ``camera``, a pasted textured patch over ``share`` of the frame moving by ``obj``."""
    pad = 16
    background = _texture(0, HEIGHT + 2 * pad, WIDTH + 2 * pad)
    thing = 2.0 * _texture(1, HEIGHT + 2 * pad, WIDTH + 2 * pad, cell=3)
    side_h = int(round((share * HEIGHT * WIDTH / 1.5) ** 0.5))
    side_w = int(round(1.5 * side_h))
    top, left = pad + (HEIGHT - side_h) // 2, pad + (WIDTH - side_w) // 2 + 10

    def frame(cam, o):
        img = _shift(background, *cam).clone()
        patch = _shift(thing, *o)
        img[..., top:top + side_h, left:left + side_w] = patch[..., top:top + side_h, left:left + side_w]
        return img[..., pad:pad + HEIGHT, pad:pad + WIDTH]

    return local_contrast_normalize(frame((0.0, 0.0), (0.0, 0.0))), local_contrast_normalize(frame(camera, obj))


def _shift_norm(dx: float, dy: float) -> torch.Tensor:
    pix = torch.eye(3)[None].clone()
    pix[:, 0, 2] = dx
    pix[:, 1, 2] = dy
    return normalized_from_pixel_matrix(HEIGHT, WIDTH, pix) @ pix @ pixel_from_normalized_matrix(HEIGHT, WIDTH, pix)


def _corner_px(homo: torch.Tensor, truth: torch.Tensor) -> float:
    to_pix = pixel_from_normalized_matrix(HEIGHT, WIDTH, homo)
    to_norm = normalized_from_pixel_matrix(HEIGHT, WIDTH, homo)
    corners = torch.tensor([[0.0, 0.0, 1.0], [WIDTH - 1.0, 0.0, 1.0], [WIDTH - 1.0, HEIGHT - 1.0, 1.0],
                            [0.0, HEIGHT - 1.0, 1.0]])
    a = corners @ (to_pix @ homo @ to_norm)[0].T
    b = corners @ (to_pix @ truth @ to_norm)[0].T
    return float((a[:, :2] / a[:, 2:] - b[:, :2] / b[:, 2:]).norm(dim=1).mean())


class TestRobustWeights:
    def test_tukey_rejects_far_residuals(self):
        residual = torch.cat([0.1 * torch.randn(1, 900, generator=torch.Generator().manual_seed(0)),
                              torch.full((1, 100), 5.0)], dim=1)
        inside = torch.ones_like(residual)
        w = robust_weights(residual, inside, "tukey", 0.5)
        assert float(w[0, 900:].max()) == 0.0 and float(w[0, :900].mean()) > 0.9
        gm = robust_weights(residual, inside, "geman_mcclure", 0.5)
        assert float(gm[0, 900:].max()) < 0.01 and float(gm[0, :900].mean()) > 0.7
        huber = robust_weights(residual, inside, "huber", 0.5)
        assert float(huber[0, 900:].min()) == pytest.approx(0.1)

    def test_outside_pixels_get_no_weight_and_no_say_in_the_scale(self):
        residual = torch.cat([0.1 * torch.ones(1, 50), 100.0 * torch.ones(1, 50)], dim=1)
        inside = torch.cat([torch.ones(1, 50), torch.zeros(1, 50)], dim=1)
        w = robust_weights(residual, inside, "tukey", 0.5)
        assert float(w[0, 50:].abs().max()) == 0.0 and float(w[0, :50].min()) > 0.5

    def test_unknown_loss(self):
        ref, cur = _pair()
        with pytest.raises(ValueError):
            lucas_kanade_refine(ref, cur, torch.eye(3)[None], loss="cauchy")
        with pytest.raises(ValueError):
            LucasKanadeRefiner(loss="l1")
        with pytest.raises(ValueError):
            DominantMotionRefiner(loss="l1")


class TestRobustRefinement:
    @pytest.mark.parametrize("loss", ["tukey", "geman_mcclure"])
    def test_moving_patch_does_not_pull(self, loss):
        ref, cur = _pair(camera=(1.0, 0.5), obj=(2.5, -1.0), share=0.2)
        camera = _shift_norm(1.0, 0.5)
        start = torch.eye(3)[None]
        robust = _corner_px(lucas_kanade_refine(ref, cur, start, loss=loss), camera)
        plain = _corner_px(lucas_kanade_refine(ref, cur, start, huber=1e6), camera)  # plain least squares
        huber = _corner_px(lucas_kanade_refine(ref, cur, start), camera)
        # least squares lands between the camera and the patch; the redescending loss ignores the patch
        assert robust < 0.2, robust
        assert plain > 0.5 and plain > 4.0 * robust, (plain, robust)
        assert huber > 2.0 * robust, (huber, robust)

    def test_dominant_motion_with_tukey(self):
        ref, cur = _pair(camera=(1.0, 0.5), obj=(2.5, -1.0), share=0.25)
        camera = _shift_norm(1.0, 0.5)
        start = _shift_norm(2.5, -1.0)  # a start captured by the object
        robust = _corner_px(dominant_motion_refine(ref, cur, start, 2, 5, loss="tukey"), camera)
        plain = _corner_px(dominant_motion_refine(ref, cur, start, 2, 5, huber=1e6), camera)
        assert robust < 0.2 and plain > 2.0 * robust, (robust, plain)

    def test_confidence_tracks_the_outlier_share(self):
        ref, cur = _pair(camera=(1.0, 0.5), obj=(2.5, -1.0), share=0.3)
        clean_ref, clean_cur = _pair(camera=(1.0, 0.5), obj=(1.0, 0.5), share=0.3)
        start = torch.eye(3)[None]
        _, with_object = lucas_kanade_refine_with_confidence(ref, cur, start, loss="tukey")
        _, without = lucas_kanade_refine_with_confidence(clean_ref, clean_cur, start, loss="tukey")
        assert 0.0 <= float(with_object) <= 1.0 and 0.0 <= float(without) <= 1.0
        assert float(without) > float(with_object) + 0.1, (float(without), float(with_object))
        homo, confidence = dominant_motion_refine_with_confidence(ref, cur, start, loss="tukey")
        assert torch.allclose(homo, dominant_motion_refine(ref, cur, start, loss="tukey"))
        assert confidence.shape == (1,) and float(confidence) < float(without)

    def test_scripted_equals_eager(self):
        ref, cur = _pair()
        start = torch.eye(3)[None]
        for module in (LucasKanadeRefiner(loss="tukey"), DominantMotionRefiner(loss="geman_mcclure")):
            scripted = torch.jit.script(module)
            torch.testing.assert_close(scripted(ref, cur, start), module(ref, cur, start), atol=1e-6, rtol=0.0)

    @pytest.mark.parametrize("loss", ["tukey", "geman_mcclure"])
    def test_gradcheck(self, loss):
        ref, cur = _pair(share=0.2)
        ref = F.avg_pool2d(ref, 4).double()
        cur = F.avg_pool2d(cur, 4).double().requires_grad_(True)
        start = torch.eye(3, dtype=torch.float64)[None]
        assert torch.autograd.gradcheck(
            lambda c: lucas_kanade_refine(ref, c, start, 1, 0, margin=1, loss=loss, fine_stride=1), (cur,),
            atol=1e-5)
