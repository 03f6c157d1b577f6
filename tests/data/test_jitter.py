import math

import cv2
import numpy as np
import pytest
import torch

from stn_stab.data.jitter import RandomShakePath, homography_to_shake, random_shake_path, shake_to_homography

pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.script` is deprecated:FutureWarning")


def gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def numpy_ewma(values: np.ndarray, alpha: float) -> np.ndarray:
    out = np.empty_like(values)
    out[0] = values[0]
    for t in range(1, len(values)):
        out[t] = alpha * values[t] + (1 - alpha) * out[t - 1]
    return out


class TestRandomShakePath:
    def test_shape_dtype(self):
        shake = random_shake_path(17, gen(0))
        assert shake.shape == (17, 4)
        assert shake.dtype == torch.float32
        assert random_shake_path(3, gen(0), dtype=torch.float64).dtype == torch.float64

    @pytest.mark.parametrize("alpha", [1.0, 0.5])
    def test_bounds(self, alpha):
        shake = random_shake_path(400, gen(1), max_angle_deg=2.0, max_shift_frac=0.05, max_log_scale=0.01,
                                  smoothing_alpha=alpha)
        bounds = torch.tensor([0.01, math.radians(2.0), 0.05, 0.05])
        assert (shake.abs() <= bounds + 1e-7).all()
        # the range is used, not just respected
        assert (shake.abs().amax(0) > (0.9 if alpha == 1.0 else 0.5) * bounds).all()

    def test_deterministic_and_diverse(self):
        shake = random_shake_path(20, gen(2))
        torch.testing.assert_close(random_shake_path(20, gen(2)), shake, rtol=0, atol=0)
        assert not torch.allclose(random_shake_path(20, gen(2)), random_shake_path(20, gen(3)))

    def test_ewma_matches_reference(self):
        raw = random_shake_path(50, gen(4), smoothing_alpha=1.0, dtype=torch.float64)
        smooth = random_shake_path(50, gen(4), smoothing_alpha=0.3, dtype=torch.float64)
        np.testing.assert_allclose(smooth.numpy(), numpy_ewma(raw.numpy(), 0.3), rtol=0, atol=1e-12)

    def test_smoothing_reduces_frame_to_frame_variance(self):
        raw = random_shake_path(500, gen(5), smoothing_alpha=1.0)
        smooth = random_shake_path(500, gen(5), smoothing_alpha=0.5)
        ratio = smooth.diff(dim=0).var(dim=0) / raw.diff(dim=0).var(dim=0)
        # i.i.d. input of variance v: raw differences have variance 2v, EWMA(a) ones 2 a^2 v / (2 - a) = v / 3
        assert (ratio > 0.12).all() and (ratio < 0.22).all()

    def test_pool_sampling(self):
        pool = torch.randn(6, 4, generator=gen(6), dtype=torch.float64) * 0.01
        raw = random_shake_path(40, gen(7), smoothing_alpha=1.0, pool=pool)
        # every frame is one of the pool's rows, and several rows are used
        matches = (raw[:, None, :] == pool[None, :, :]).all(-1)
        assert (matches.sum(1) == 1).all()
        assert int(matches.any(0).sum()) >= 4
        smooth = random_shake_path(40, gen(7), smoothing_alpha=0.4, pool=pool)
        np.testing.assert_allclose(smooth.numpy(), numpy_ewma(raw.numpy(), 0.4), rtol=0, atol=1e-12)

    def test_module_matches_function_and_script(self):
        pool = torch.randn(5, 4, generator=gen(8)) * 0.01
        for kwargs in ({}, {"pool": pool}):
            module = RandomShakePath(max_angle_deg=0.5, smoothing_alpha=0.7, **kwargs)
            expected = random_shake_path(12, gen(9), max_angle_deg=0.5, smoothing_alpha=0.7, **kwargs)
            torch.testing.assert_close(module(12, gen(9)), expected, rtol=0, atol=0)
            torch.testing.assert_close(torch.jit.script(module)(12, gen(9)), expected, rtol=0, atol=0)

    def test_errors(self):
        with pytest.raises(ValueError):
            random_shake_path(0, gen(0))
        with pytest.raises(ValueError):
            random_shake_path(5, gen(0), smoothing_alpha=0.0)
        with pytest.raises(ValueError):
            random_shake_path(5, gen(0), smoothing_alpha=1.5)
        with pytest.raises(ValueError):
            random_shake_path(5, gen(0), max_angle_deg=-1.0)
        with pytest.raises(ValueError):
            random_shake_path(5, gen(0), pool=torch.zeros(3, 3))
        with pytest.raises(ValueError):
            random_shake_path(5, gen(0), pool=torch.zeros(0, 4))
        with pytest.raises(TypeError):
            random_shake_path(5, gen(0), pool=torch.zeros(3, 4, dtype=torch.long))
        with pytest.raises(TypeError, match="torch.Generator"):
            random_shake_path(5, 0)


class TestShakeToHomography:
    def test_identity(self):
        identity = torch.eye(3).expand(2, 3, 3)
        torch.testing.assert_close(shake_to_homography(torch.zeros(2, 4), 48, 64), identity)

    def test_shift_in_fractions_of_the_frame(self):
        homography = shake_to_homography(torch.tensor([0.0, 0.0, 0.1, -0.25]), 40, 80)
        torch.testing.assert_close(homography[:2, 2], torch.tensor([8.0, -10.0]))

    def test_matches_opencv_rotation_about_the_centre(self):
        height, width = 45, 64
        log_scale, angle = 0.03, 0.02
        homography = shake_to_homography(torch.tensor([log_scale, angle, 0.05, 0.02], dtype=torch.float64),
                                         height, width)
        centre = ((width - 1) / 2.0, (height - 1) / 2.0)
        # OpenCV's angle is counter-clockwise on screen (y down), ours turns x towards y
        expected = cv2.getRotationMatrix2D(centre, -math.degrees(angle), math.exp(log_scale))
        expected[:, 2] += [0.05 * width, 0.02 * height]
        np.testing.assert_allclose(homography[:2].numpy(), expected, atol=1e-10)
        np.testing.assert_allclose(homography[2].numpy(), [0.0, 0.0, 1.0])

    def test_round_trip(self):
        shake = random_shake_path(10, gen(0), max_angle_deg=5.0, dtype=torch.float64)
        recovered = homography_to_shake(shake_to_homography(shake, 30, 50), 30, 50)
        torch.testing.assert_close(recovered, shake, atol=1e-12, rtol=0)

    def test_gradcheck(self):
        shake = (torch.rand(3, 4, generator=gen(1), dtype=torch.float64) * 0.1).requires_grad_()
        assert torch.autograd.gradcheck(lambda s: shake_to_homography(s, 12, 16), (shake,))

    def test_errors(self):
        with pytest.raises(TypeError):
            shake_to_homography(torch.zeros(4, dtype=torch.long), 10, 10)
        with pytest.raises(ValueError):
            shake_to_homography(torch.zeros(3), 10, 10)
        with pytest.raises(ValueError):
            shake_to_homography(torch.zeros(4), 0, 10)
        with pytest.raises(ValueError):
            homography_to_shake(torch.eye(3), 10, 0)
