import math

import numpy as np
import pytest
import torch

from stn_stab.smoothing import Kalman, kalman, steady_state_gain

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


def numpy_kalman(z: np.ndarray, q: float, r: float, smoother: bool, p0=None) -> np.ndarray:
    """Textbook scalar random-walk Kalman filter (+ RTS) along axis 1 of z (B, T, P)."""
    frames = z.shape[1]
    x = np.empty_like(z)
    variance = np.empty(frames)
    x[:, 0] = z[:, 0]
    variance[0] = r if p0 is None else p0
    for t in range(1, frames):
        prior = variance[t - 1] + q
        gain = prior / (prior + r)
        x[:, t] = x[:, t - 1] + gain * (z[:, t] - x[:, t - 1])
        variance[t] = (1.0 - gain) * prior
    if not smoother:
        return x
    smoothed = x.copy()
    for t in range(frames - 2, -1, -1):
        gain = variance[t] / (variance[t] + q)  # P_t / P^-_{t+1}
        smoothed[:, t] = x[:, t] + gain * (smoothed[:, t + 1] - x[:, t])
    return smoothed


class TestKalman:
    def test_shapes(self):
        check_shapes(Kalman(50.0))
        check_shapes(Kalman(1.0, smoother=True))

    def test_errors(self):
        check_input_errors(Kalman())
        check_input_errors(Kalman(smoother=True))
        for level in (0.0, -1.0, float("nan"), float("inf")):
            with pytest.raises(ValueError, match="prediction_error_covariance"):
                Kalman(level)
        path = random_path()
        with pytest.raises(ValueError, match="process_variance"):
            kalman(path, 0.0)
        with pytest.raises(ValueError, match="measurement_variance"):
            kalman(path, 1.0, -1.0)
        with pytest.raises(ValueError, match="initial_variance"):
            kalman(path, 1.0, 1.0, False, 0.0)

    @pytest.mark.parametrize("level", [1.0, 5.0, 10.0, 30.0, 50.0, 1e4])
    @pytest.mark.parametrize("smoother", [False, True])
    @pytest.mark.parametrize("frames", FRAME_COUNTS + (600,))
    def test_reference(self, level, smoother, frames):
        path = random_path(2, frames, 3)
        expected = numpy_kalman(path.numpy(), 1.0 / level, 1.0, smoother)
        assert_close(Kalman(level, smoother)(path), expected, atol=1e-9)

    @pytest.mark.parametrize("initial_variance", [None, 1e-3, 100.0])
    def test_general_variances(self, initial_variance):
        path = random_path(2, 300, 2)
        expected = numpy_kalman(path.numpy(), 0.3, 4.0, True, initial_variance)
        assert_close(kalman(path, 0.3, 4.0, True, initial_variance), expected, atol=1e-9)

    def test_float32_reference(self):
        path = random_path(1, 3000, 8, torch.float32)
        expected = numpy_kalman(path.double().numpy(), 1.0 / 50.0, 1.0, True)
        assert_close(Kalman(50.0, smoother=True)(path), expected, atol=1e-5 * float(path.abs().max()))

    @pytest.mark.parametrize("ratio", [1.0, 5.0, 10.0, 30.0, 50.0])
    def test_steady_state_gain(self, ratio):
        gain = steady_state_gain(ratio)
        assert ratio * gain**2 + gain - 1.0 == pytest.approx(0.0, abs=1e-14)
        assert gain == pytest.approx((math.sqrt(1 + 4 * ratio) - 1) / (2 * ratio), rel=1e-12)
        # The documented reading of the levels: a time constant of about sqrt(ratio) frames.
        time_constant = -1.0 / math.log(1.0 - gain)
        assert time_constant == pytest.approx(math.sqrt(ratio), rel=0.05)
        # The numpy filter's gain converges to it: an impulse at the last frame comes out times K_{T-1}.
        impulse_at_end = np.zeros((1, 400, 1))
        impulse_at_end[0, -1, 0] = 1.0
        out = numpy_kalman(impulse_at_end, 1.0 / ratio, 1.0, False)
        assert out[0, -1, 0] == pytest.approx(gain, rel=1e-9)

    def test_levels_order_smoothing(self):
        # Larger levels smooth more: less high-frequency energy left.
        path = random_path(1, 500, 2)
        roughness = [float(Kalman(level)(path).diff(dim=1).pow(2).mean()) for level in (1, 5, 10, 30, 50)]
        assert roughness == sorted(roughness, reverse=True)

    def test_causal(self):
        check_causal(Kalman(10.0))

    def test_batch_independent(self):
        check_batch_independent(Kalman(10.0, smoother=True))

    def test_constant(self):
        check_constant(Kalman(50.0))
        check_constant(Kalman(50.0, smoother=True))

    def test_single_frame(self):
        check_single_frame(Kalman(50.0))
        check_single_frame(Kalman(50.0, smoother=True))

    def test_gradcheck(self):
        check_gradcheck(Kalman(5.0))
        check_gradcheck(Kalman(5.0, smoother=True))
        check_gradcheck(Kalman(1.0, smoother=True), frames=40)  # settles within T: steady-state branch

    def test_module_equals_function(self):
        path = random_path()
        torch.testing.assert_close(Kalman(30.0, True)(path), kalman(path, 1.0 / 30.0, 1.0, True))
        assert "prediction_error_covariance=30.0" in repr(Kalman(30.0))

    def test_scripted(self):
        function = script(kalman)
        check_scripted(Kalman(50.0), lambda p: function(p, 1.0 / 50.0, 1.0, False, None))
        check_scripted(Kalman(1.0, True), lambda p: function(p, 1.0, 1.0, True, None))
