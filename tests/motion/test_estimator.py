import pytest
import torch

from stn_stab.motion.estimator import MotionEstimator, sanitize_homographies
from stn_stab.motion.localization import LocalizationNet


def _estimator(refine: int = 0, full_frame: bool = False) -> MotionEstimator:
    torch.manual_seed(0)
    net = LocalizationNet().eval()
    torch.nn.init.normal_(net.head[-1].weight, std=1e-3)
    return MotionEstimator(net, refine_iterations=refine, batch_size=3, full_frame=full_frame)


class TestMotionEstimator:
    def test_forward_shape(self):
        frames = torch.rand(5, 3, 72, 96)
        assert _estimator()(frames).shape == (4, 3, 3)

    def test_lagged_matches_pairwise(self):
        est = _estimator()
        frames = torch.rand(6, 3, 60, 80)
        lagged, valid = est.lagged(frames, [1, 2, 3])
        assert lagged.shape == (6, 3, 3, 3) and valid.shape == (6, 3)
        assert valid.sum() == 5 + 4 + 3
        assert torch.allclose(lagged[0], torch.eye(3).expand(3, 3, 3))
        with torch.no_grad():
            prev_homo_cur = est(frames)
        assert torch.allclose(lagged[1:, 0], prev_homo_cur, atol=1e-5)

    def test_errors(self):
        est = _estimator()
        with pytest.raises(ValueError):
            est(torch.rand(1, 3, 60, 80))
        with pytest.raises(TypeError):
            est(torch.zeros(3, 3, 60, 80, dtype=torch.uint8))
        with pytest.raises(ValueError):
            est(torch.rand(3, 3, 8, 8))
        with pytest.raises(ValueError):
            est.lagged(torch.rand(3, 3, 60, 80), [0])
        with pytest.raises(ValueError):
            MotionEstimator(LocalizationNet(), batch_size=0)

    def test_scripted_equals_eager(self):
        est = _estimator(refine=1).eval()
        frames = torch.rand(4, 3, 60, 80)
        scripted = torch.jit.script(est)
        assert torch.allclose(scripted(frames), est(frames), atol=1e-5)


class TestSanitize:
    def test_replaces_bad(self):
        homo = torch.eye(3).repeat(4, 1, 1)
        homo[1, 0, 0] = float("nan")
        homo[2] = 0.0
        cleaned, bad = sanitize_homographies(homo)
        assert bad == 2 and torch.allclose(cleaned, torch.eye(3).expand(4, 3, 3))


class TestFullFrameMode:
    @pytest.mark.parametrize("size", [(60, 120), (72, 64)])
    def test_lagged_matches_pairwise_and_script(self, size):
        est = _estimator(full_frame=True)
        assert est.full_frame
        frames = torch.rand(5, 3, *size)
        with torch.no_grad():
            lagged, _ = est.lagged(frames, [1, 2])
            prev_homo_cur = est(frames)
        # pixel units; float32 batches of other sizes round differently (~2e-5 px)
        assert torch.allclose(lagged[1:, 0], prev_homo_cur, atol=1e-4)
        assert torch.allclose(torch.jit.script(est)(frames), prev_homo_cur, atol=1e-4)

    def test_prepare_layout(self):
        est = _estimator(full_frame=True)
        assert est.prepare(torch.rand(2, 3, 60, 120)).shape == (2, 1, 120, 160 + 240)
        est.full_frame = False
        assert est.prepare(torch.rand(2, 3, 60, 120)).shape == (2, 1, 120, 160)

    def test_static_camera_with_moving_object(self):
        # textured static scene, a large object sliding through the centre: the estimated camera motion
        # stays near the identity, not the object's 6 px per frame
        g = torch.Generator().manual_seed(0)
        scene = torch.nn.functional.interpolate(torch.rand(1, 1, 30, 70, generator=g), size=(120, 280),
                                                mode="bicubic", align_corners=False).clamp(0, 1)
        thing = torch.nn.functional.interpolate(torch.rand(1, 1, 30, 20, generator=g), size=(120 + 40, 80),
                                                mode="bicubic", align_corners=False).clamp(0, 1)
        frames = []
        for t in range(3):
            img = scene.clone()
            img[..., 100:180] = 0.5 + 0.5 * thing[..., 6 * t:6 * t + 120, :]
            frames.append(img)
        frames = torch.cat(frames)
        net = LocalizationNet().eval()                    # identity start: what matters is the refinement
        with torch.no_grad():
            ours = MotionEstimator(net, full_frame=True)(frames)
        shift = (ours[:, :2, 2]).abs().max()
        assert shift < 1.0, f"{shift}"
