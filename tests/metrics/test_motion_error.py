import math

import cv2
import numpy as np
import pytest
import torch

from stn_stab.metrics import MotionParameterError
from stn_stab.metrics.functional import motion_parameter_error

H, W = 48, 64


def _random_homographies(num: int, seed: int = 0, spread: float = 0.02) -> torch.Tensor:
    """``(num, 3, 3)`` float64 pixel homographies near the identity: shifts of a few px, small linear parts."""
    generator = torch.Generator().manual_seed(seed)
    homographies = torch.eye(3, dtype=torch.float64).repeat(num, 1, 1)
    homographies[:, :2, :2] += spread * torch.randn(num, 2, 2, dtype=torch.float64, generator=generator)
    homographies[:, :2, 2] += 3.0 * torch.randn(num, 2, dtype=torch.float64, generator=generator)
    homographies[:, 2, :2] += 1e-4 * torch.randn(num, 2, dtype=torch.float64, generator=generator)
    return homographies


def _numpy_reference(estimated: np.ndarray, true: np.ndarray, height: int, width: int) -> tuple:
    """Per-pair corner error (cv2.perspectiveTransform) and parameter MSE, written out with NumPy."""
    corners = np.array([[[0, 0]], [[width - 1, 0]], [[width - 1, height - 1]], [[0, height - 1]]], np.float64)
    cx, cy = (width - 1) / 2, (height - 1) / 2
    norm_from_pix = np.array([[1 / cx, 0, -1], [0, 1 / cy, -1], [0, 0, 1]])
    corner_px, param_mse = [], []
    for est, tru in zip(estimated, true, strict=True):
        offsets = cv2.perspectiveTransform(corners, est) - cv2.perspectiveTransform(corners, tru)
        corner_px.append(np.linalg.norm(offsets.reshape(4, 2), axis=1).mean())
        params = []
        for homography in (est, tru):
            normalised = norm_from_pix @ homography @ np.linalg.inv(norm_from_pix)
            params.append((normalised / normalised[2, 2] - np.eye(3)).reshape(9)[:8])
        param_mse.append(np.mean((params[0] - params[1]) ** 2))
    return np.array(corner_px), np.array(param_mse)


class TestMotionParameterError:
    def test_identical_is_zero(self):
        true = _random_homographies(7)
        out = motion_parameter_error(true, true.clone(), H, W)
        for key in ("corner_px", "corner_px_median", "corner_px_max", "param_mse"):
            assert out[key].item() == 0.0
        assert out["num_valid"].item() == 7 and out["num_skipped"].item() == 0

    def test_known_translation(self):
        true = _random_homographies(5, seed=1)
        shift = torch.eye(3, dtype=torch.float64)
        shift[0, 2], shift[1, 2] = 3.0, 4.0  # 5 px away for every point
        out = motion_parameter_error(shift @ true, true, H, W)
        assert out["corner_px"].item() == pytest.approx(5.0, rel=1e-9)
        assert out["corner_px_median"].item() == pytest.approx(5.0, rel=1e-9)
        # For pure translations the 8 parameters differ in h13, h23 only, by the shift in normalised units.
        pure = torch.eye(3, dtype=torch.float64).repeat(2, 1, 1)
        out = motion_parameter_error(shift @ pure, pure, H, W)
        expected = ((3.0 / ((W - 1) / 2)) ** 2 + (4.0 / ((H - 1) / 2)) ** 2) / 8
        assert out["param_mse"].item() == pytest.approx(expected, rel=1e-9)

    def test_against_numpy(self):
        estimated, true = _random_homographies(9, seed=2), _random_homographies(9, seed=3)
        corner_px, param_mse = _numpy_reference(estimated.numpy(), true.numpy(), H, W)
        out = motion_parameter_error(estimated, true, H, W)
        assert out["corner_px"].item() == pytest.approx(corner_px.mean(), rel=1e-9)
        assert out["corner_px_median"].item() == pytest.approx(np.median(corner_px), rel=1e-9)
        assert out["corner_px_max"].item() == pytest.approx(corner_px.max(), rel=1e-9)
        assert out["param_mse"].item() == pytest.approx(param_mse.mean(), rel=1e-9)

    def test_median_of_an_even_count_interpolates(self):
        true = torch.eye(3, dtype=torch.float64).repeat(4, 1, 1)
        estimated = true.clone()
        estimated[:, 0, 2] = torch.tensor([1.0, 2.0, 4.0, 9.0], dtype=torch.float64)
        out = motion_parameter_error(estimated, true, H, W)
        assert out["corner_px_median"].item() == 3.0
        assert out["corner_px"].item() == 4.0 and out["corner_px_max"].item() == 9.0

    def test_unusable_pairs_are_skipped(self):
        estimated, true = _random_homographies(8, seed=4), _random_homographies(8, seed=5)
        estimated[1] = float("nan")
        true[3, 0, 2] = float("inf")
        estimated[5] = 0.0  # singular
        out = motion_parameter_error(estimated, true, H, W)
        keep = [0, 2, 4, 6, 7]
        expected = motion_parameter_error(estimated[keep], true[keep], H, W)
        assert out["num_valid"].item() == 5 and out["num_skipped"].item() == 3
        for key in ("corner_px", "corner_px_median", "corner_px_max", "param_mse"):
            assert math.isfinite(out[key].item())
            torch.testing.assert_close(out[key], expected[key])
        nothing = motion_parameter_error(estimated[[1]], true[[1]], H, W)
        assert math.isnan(nothing["corner_px"].item()) and math.isnan(nothing["param_mse"].item())
        assert nothing["num_skipped"].item() == 1

    def test_shapes_and_dtype(self):
        out = motion_parameter_error(_random_homographies(3).float(), _random_homographies(3, 1).float(), H, W)
        assert all(value.shape == () for value in out.values())
        assert out["corner_px"].dtype == torch.float32 and out["num_valid"].dtype == torch.int64

    def test_errors(self):
        true = _random_homographies(3)
        with pytest.raises(TypeError):
            motion_parameter_error(true.long(), true, H, W)
        with pytest.raises(TypeError):
            motion_parameter_error(true.numpy(), true, H, W)
        with pytest.raises(ValueError, match="shape"):
            motion_parameter_error(true, true[:2], H, W)
        with pytest.raises(ValueError, match=r"\(T - 1, 3, 3\)"):
            motion_parameter_error(true[0], true[0], H, W)
        with pytest.raises(ValueError, match="height"):
            motion_parameter_error(true, true, 1, W)

    def test_gradcheck(self):
        estimated = _random_homographies(3, seed=6).requires_grad_()
        true = _random_homographies(3, seed=7)
        assert torch.autograd.gradcheck(lambda e: motion_parameter_error(e, true, 12, 16)["corner_px"],
                                        (estimated,))
        assert torch.autograd.gradcheck(lambda e: motion_parameter_error(e, true, 12, 16)["param_mse"],
                                        (estimated,))
        # Equal homographies: the gradient is zero, not NaN.
        same = true.clone().requires_grad_()
        motion_parameter_error(same, true, H, W)["corner_px"].backward()
        assert torch.equal(same.grad, torch.zeros_like(same))

    def test_jit(self):
        scripted = torch.jit.script(motion_parameter_error)
        estimated, true = _random_homographies(4, seed=8), _random_homographies(4, seed=9)
        estimated[2] = float("nan")
        eager = motion_parameter_error(estimated, true, H, W)
        for key, value in scripted(estimated, true, H, W).items():
            torch.testing.assert_close(value, eager[key])

    def test_metric_chunks_equal_functional(self):
        estimated, true = _random_homographies(11, seed=10), _random_homographies(11, seed=11)
        estimated[4] = float("nan")
        expected = motion_parameter_error(estimated, true, H, W)
        metric = MotionParameterError(H, W)
        metric.set_dtype(torch.float64)
        for est, tru in zip(estimated.split(4), true.split(4), strict=True):
            metric.update(est, tru)
        out = metric.compute()
        assert set(out) == set(expected)
        for key in expected:
            torch.testing.assert_close(out[key], expected[key])
        metric.reset()
        metric.update(estimated[[4]], true[[4]])
        assert math.isnan(metric.compute()["corner_px"].item())

    def test_metric_errors(self):
        with pytest.raises(ValueError):
            MotionParameterError(0, W)
        with pytest.raises(ValueError):
            MotionParameterError(H, W).update(torch.eye(3), torch.eye(3))
