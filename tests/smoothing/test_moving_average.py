import numpy as np
import pytest
import scipy.ndimage
import torch

from stn_stab.smoothing import DualMovingAverage, MovingAverage, dual_moving_average, moving_average

from ._helpers import (
    FRAME_COUNTS,
    assert_close,
    check_batch_independent,
    check_causal,
    check_constant,
    check_gradcheck,
    check_input_errors,
    check_scripted,
    check_shapes,
    check_single_frame,
    random_path,
    script,
)


def causal_mean_reference(x: np.ndarray, window: int) -> np.ndarray:
    """Mean of the current and previous window - 1 samples; fewer at the start (shrinking window)."""
    return np.stack([x[:, max(0, t - window + 1) : t + 1].mean(axis=1) for t in range(x.shape[1])], axis=1)


class TestMovingAverage:
    def test_shapes(self):
        check_shapes(MovingAverage(5))
        check_shapes(MovingAverage(4, causal=False))

    def test_errors(self):
        check_input_errors(MovingAverage(3))
        check_input_errors(lambda p: moving_average(p, 3, False))
        with pytest.raises(ValueError, match="window"):
            MovingAverage(0)
        with pytest.raises(ValueError, match="window"):
            moving_average(random_path(), -2)
        with pytest.raises(TypeError, match="int"):
            MovingAverage(2.5)

    @pytest.mark.parametrize("window", [1, 2, 3, 20])
    @pytest.mark.parametrize("frames", FRAME_COUNTS)
    def test_causal_reference(self, window, frames):
        path = random_path(2, frames, 3)
        expected = causal_mean_reference(path.numpy(), window)
        assert_close(moving_average(path, window), expected, atol=1e-10)

    @pytest.mark.parametrize("window", [1, 2, 3, 4, 5, 8, 21])
    @pytest.mark.parametrize("frames", FRAME_COUNTS)
    def test_centred_reference(self, window, frames):
        path = random_path(2, frames, 3)
        expected = scipy.ndimage.uniform_filter1d(path.numpy(), window, axis=1, mode="nearest")
        assert_close(moving_average(path, window, causal=False), expected, atol=1e-10)

    def test_float32_reference(self):
        path = random_path(2, 500, 3, torch.float32)
        expected = scipy.ndimage.uniform_filter1d(path.double().numpy(), 9, axis=1, mode="nearest")
        scale = float(path.abs().max())
        assert_close(moving_average(path, 9, causal=False), expected, atol=1e-5 * scale)
        expected = causal_mean_reference(path.double().numpy(), 20)
        assert_close(moving_average(path, 20), expected, atol=1e-5 * scale)

    def test_known_values(self):
        path = torch.tensor([1.0, 2.0, 6.0, 3.0], dtype=torch.float64).view(1, 4, 1)
        assert_close(moving_average(path, 2)[0, :, 0], [1.0, 1.5, 4.0, 4.5], atol=1e-12)
        # Centred window 3 with repeated edges: (1 1 2), (1 2 6), (2 6 3), (6 3 3).
        assert_close(moving_average(path, 3, False)[0, :, 0], [4 / 3, 3.0, 11 / 3, 4.0], atol=1e-12)

    def test_window_one_is_identity(self):
        path = random_path()
        assert_close(moving_average(path, 1), path.numpy(), atol=1e-12)
        assert_close(moving_average(path, 1, False), path.numpy(), atol=1e-12)

    def test_causal(self):
        check_causal(MovingAverage(7))

    def test_batch_independent(self):
        check_batch_independent(MovingAverage(6, causal=False))

    def test_constant(self):
        check_constant(MovingAverage(20))
        check_constant(MovingAverage(20, causal=False))

    def test_single_frame(self):
        check_single_frame(MovingAverage(20))
        check_single_frame(MovingAverage(4, causal=False))

    def test_gradcheck(self):
        check_gradcheck(MovingAverage(5))
        check_gradcheck(MovingAverage(4, causal=False))

    def test_module_equals_function(self):
        path = random_path()
        torch.testing.assert_close(MovingAverage(6, False)(path), moving_average(path, 6, False))
        assert "window=6, causal=False" in repr(MovingAverage(6, False))

    def test_scripted(self):
        function = script(moving_average)
        check_scripted(MovingAverage(5), lambda p: function(p, 5, True))
        check_scripted(MovingAverage(4, causal=False), lambda p: function(p, 4, False))


class TestDualMovingAverage:
    def test_shapes(self):
        check_shapes(DualMovingAverage(20))

    def test_errors(self):
        check_input_errors(DualMovingAverage(4))
        with pytest.raises(ValueError, match="window"):
            DualMovingAverage(0)
        with pytest.raises(ValueError, match="window"):
            dual_moving_average(random_path(), 0)
        with pytest.raises(TypeError, match="int"):
            DualMovingAverage(20.0)

    @pytest.mark.parametrize("window", [1, 5, 20])
    @pytest.mark.parametrize("frames", FRAME_COUNTS)
    def test_reference(self, window, frames):
        path = random_path(2, frames, 3)
        x = path.numpy()
        expected = 0.5 * (causal_mean_reference(x, window) + causal_mean_reference(x, max(window // 2, 1)))
        assert_close(dual_moving_average(path, window), expected, atol=1e-10)

    def test_default_window_is_thesis_n(self):
        assert DualMovingAverage().window == 20
        path = random_path(1, 60, 2)
        x = path.numpy()
        expected = 0.5 * (causal_mean_reference(x, 20) + causal_mean_reference(x, 10))
        assert_close(dual_moving_average(path), expected, atol=1e-10)

    def test_causal(self):
        check_causal(DualMovingAverage(8))

    def test_constant(self):
        check_constant(DualMovingAverage(20))

    def test_single_frame(self):
        check_single_frame(DualMovingAverage(20))

    def test_gradcheck(self):
        check_gradcheck(DualMovingAverage(6))

    def test_module_equals_function(self):
        path = random_path()
        torch.testing.assert_close(DualMovingAverage(9)(path), dual_moving_average(path, 9))

    def test_scripted(self):
        function = script(dual_moving_average)
        check_scripted(DualMovingAverage(7), lambda p: function(p, 7))
