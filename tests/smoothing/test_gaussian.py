import math

import pytest
import scipy.ndimage
import torch

from stn_stab.smoothing import Gaussian, gaussian, gaussian_kernel1d

from ._helpers import (
    FRAME_COUNTS,
    assert_close,
    check_batch_independent,
    check_constant,
    check_gradcheck,
    check_input_errors,
    check_scripted,
    check_shapes,
    check_single_frame,
    random_path,
    script,
)


def scipy_reference(path: torch.Tensor, sigma: float, truncate: float = 4.0):
    return scipy.ndimage.gaussian_filter1d(path.numpy(), sigma, axis=1, mode="reflect", truncate=truncate)


class TestGaussian:
    def test_shapes(self):
        check_shapes(Gaussian(6.0))

    def test_errors(self):
        check_input_errors(Gaussian(2.0))
        for sigma in (0.0, -1.0, float("inf"), float("nan")):
            with pytest.raises(ValueError, match="sigma"):
                Gaussian(sigma)
            with pytest.raises(ValueError, match="sigma"):
                gaussian(random_path(), sigma)
        with pytest.raises(ValueError, match="truncate"):
            Gaussian(2.0, truncate=0.0)

    def test_kernel(self):
        kernel = gaussian_kernel1d(2.0)
        assert kernel.shape == (17,)  # radius int(4 * 2 + 0.5) = 8
        assert float(kernel.sum()) == pytest.approx(1.0, abs=1e-15)
        assert float(kernel[8] / kernel[9]) == pytest.approx(math.exp(0.5 / 4.0))
        torch.testing.assert_close(kernel, kernel.flip(0))

    @pytest.mark.parametrize("sigma", [0.3, 1.0, 6.0, 8.0, 9.0, 10.0, 12.0])
    @pytest.mark.parametrize("frames", FRAME_COUNTS)
    def test_reference(self, sigma, frames):
        # The short trajectories are shorter than the kernel radius: scipy keeps reflecting.
        path = random_path(2, frames, 3)
        assert_close(gaussian(path, sigma), scipy_reference(path, sigma), atol=1e-10)

    @pytest.mark.parametrize("truncate", [1.0, 2.5])
    def test_truncate_reference(self, truncate):
        path = random_path(2, 40, 2)
        assert_close(gaussian(path, 3.0, truncate), scipy_reference(path, 3.0, truncate), atol=1e-10)

    def test_float32_reference(self):
        path = random_path(1, 3000, 8, torch.float32)
        expected = scipy_reference(path.double(), 12.0)
        assert_close(gaussian(path, 12.0), expected, atol=1e-5 * float(path.abs().max()))

    def test_batch_independent(self):
        check_batch_independent(Gaussian(3.0))

    def test_constant(self):
        check_constant(Gaussian(12.0))

    def test_single_frame(self):
        check_single_frame(Gaussian(12.0))

    def test_gradcheck(self):
        check_gradcheck(Gaussian(2.0))
        check_gradcheck(Gaussian(8.0))  # radius 32 > T: repeated reflections

    def test_module_equals_function(self):
        path = random_path()
        torch.testing.assert_close(Gaussian(6.0, 3.0)(path), gaussian(path, 6.0, 3.0))
        assert "sigma=6.0" in repr(Gaussian(6.0))

    def test_scripted(self):
        function = script(gaussian)
        check_scripted(Gaussian(6.0), lambda p: function(p, 6.0, 4.0))
