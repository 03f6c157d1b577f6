import pytest
import torch
import torch.nn.functional as F

from stn_stab.geometry import normalized_from_pixel_matrix, pixel_from_normalized_matrix
from stn_stab.motion.full_frame import local_contrast_normalize
from stn_stab.motion.refine import (
    DominantMotionRefiner,
    LucasKanadeRefiner,
    dominant_motion_refine,
    lucas_kanade_refine,
)

HEIGHT, WIDTH = 60, 128


def _texture(seed: int, height: int, width: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    noise = torch.randn(1, 1, height // 4, width // 4, generator=g)
    return F.interpolate(noise, size=[height, width], mode="bicubic", align_corners=False)


def _shift_norm(dx: float, dy: float, batch: int = 1) -> torch.Tensor:
    """ref_homo_cur_norm of a shift of (dx, dy) pixels (x_ref = x_cur + d) at HEIGHT x WIDTH."""
    pix = torch.eye(3).repeat(batch, 1, 1)
    pix[:, 0, 2] = dx
    pix[:, 1, 2] = dy
    return normalized_from_pixel_matrix(HEIGHT, WIDTH, pix) @ pix @ pixel_from_normalized_matrix(HEIGHT, WIDTH, pix)


def _scene(camera: float, obj: float):
    """A faint static background and a bright, strongly textured object over 30 % of the width that moves
    ``obj`` px down while the camera moves ``camera`` px right: cur(x) = ref(x + d) per region."""
    big_h, big_w = HEIGHT + 40, WIDTH + 40
    background = 0.3 * _texture(0, big_h, big_w)
    thing = 3.0 + 2.0 * _texture(1, big_h, big_w)
    c0, c1 = int(0.35 * WIDTH) + 20, int(0.65 * WIDTH) + 20

    def frame(cam: float, o: float) -> torch.Tensor:
        img = background.clone()
        shifted = torch.roll(thing, shifts=int(o), dims=2)
        img[..., c0:c1] = shifted[..., c0:c1]
        # camera: sub-pixel shift of the whole frame by resampling
        theta = torch.tensor([[[1.0, 0.0, 2.0 * cam / (big_w - 1)], [0.0, 1.0, 0.0]]])
        grid = F.affine_grid(theta, [1, 1, big_h, big_w], align_corners=True)
        img = F.grid_sample(img, grid, align_corners=True)
        return img[..., 20:20 + HEIGHT, 20:20 + WIDTH]

    ref = frame(0.0, 0.0)
    cur = frame(camera, obj)
    return local_contrast_normalize(ref), local_contrast_normalize(cur)


class TestDominantMotionRefine:
    def test_follows_background_not_object(self):
        ref, cur = _scene(camera=0.5, obj=8.0)
        object_motion = _shift_norm(0.0, -8.0)        # where a network fooled by the object would start
        background_motion = _shift_norm(0.5, 0.0)
        ours = dominant_motion_refine(ref, cur, object_motion)
        crop_lk = lucas_kanade_refine(ref, cur, object_motion)
        err_ours = (ours - background_motion).abs().max()
        err_lk = (crop_lk - background_motion).abs().max()
        # the background within about a pixel (the object still pulls a little); the crop refinement stays
        # on the object, 8 px away
        assert err_ours < 0.03, f"{err_ours}"
        assert err_lk > 0.2 and err_lk > 5 * err_ours

    def test_keeps_a_good_start(self):
        ref, cur = _scene(camera=1.5, obj=0.0)
        start = _shift_norm(1.0, 0.3)
        out = dominant_motion_refine(ref, cur, start)
        assert (out - _shift_norm(1.5, 0.0)).abs().max() < 0.01

    def test_shapes_and_module(self):
        ref, cur = _scene(camera=0.5, obj=2.0)
        ref, cur = ref.repeat(3, 1, 1, 1), cur.repeat(3, 1, 1, 1)
        start = _shift_norm(0.0, 0.0, 3)
        out = dominant_motion_refine(ref, cur, start, 1, 2)
        assert out.shape == (3, 3, 3)
        module = DominantMotionRefiner(1, 2)
        assert torch.allclose(module(ref, cur, start), out)
        scripted = torch.jit.script(module)
        assert torch.allclose(scripted(ref, cur, start), out, atol=1e-6)

    def test_diverged_start_keeps_given(self):
        # textureless frames: nothing to refine, both starts stay, the given estimate is returned
        ref = torch.zeros(2, 1, HEIGHT, WIDTH)
        start = _shift_norm(2.0, 1.0, 2)
        assert torch.allclose(dominant_motion_refine(ref, ref.clone(), start), start, atol=1e-5)

    def test_errors(self):
        with pytest.raises(ValueError):
            DominantMotionRefiner(-1)
        with pytest.raises(ValueError):
            DominantMotionRefiner(cost_clip=0.0)
        with pytest.raises(ValueError):
            LucasKanadeRefiner(coarse_iterations=-1)

    def test_gradcheck(self):
        ref, cur = _scene(camera=0.5, obj=2.0)
        ref = F.avg_pool2d(ref, 4).double()
        cur = F.avg_pool2d(cur, 4).double().requires_grad_(True)
        start = _shift_norm(0.0, 0.0).double()
        assert torch.autograd.gradcheck(lambda c: dominant_motion_refine(ref, c, start, 1, 0, margin=1), (cur,),
                                        atol=1e-5)


class TestFineStride:
    """The full-resolution steps on every second pixel of every second row agree with every pixel."""

    @pytest.mark.parametrize("refine", [lucas_kanade_refine, dominant_motion_refine])
    def test_stride_two_matches_every_pixel(self, refine):
        ref, cur = _scene(camera=1.3, obj=0.0)
        start = _shift_norm(0.6, 0.4)
        truth = _shift_norm(1.3, 0.0)
        every = refine(ref, cur, start, fine_stride=1)
        strided = refine(ref, cur, start, fine_stride=2)
        assert (every - truth).abs().max() < 0.01 and (strided - truth).abs().max() < 0.01
        assert (strided - every).abs().max() < 0.005

    def test_stride_changes_the_estimate(self):
        # the option is real: a coarse stride sees other pixels and gives other (worse) numbers
        ref, cur = _scene(camera=1.3, obj=0.0)
        start = _shift_norm(0.6, 0.4)
        assert not torch.equal(lucas_kanade_refine(ref, cur, start, fine_stride=1),
                               lucas_kanade_refine(ref, cur, start, fine_stride=7))
