import numpy as np
import pytest
import scipy.signal
import torch

from stn_stab.smoothing import EWMA, DualEWMA, dual_ewma, ewma, span_to_alpha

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


def lfilter_reference(x: np.ndarray, alpha: float) -> np.ndarray:
    """scipy's first-order IIR along axis 1 from the steady state of x[0]."""
    b, a = [alpha], [1.0, alpha - 1.0]
    zi = scipy.signal.lfilter_zi(b, a)[None, :, None] * x[:, :1]
    return scipy.signal.lfilter(b, a, x, axis=1, zi=zi)[0]


def loop_reference(x: np.ndarray, alpha: float) -> np.ndarray:
    y = np.empty_like(x)
    y[:, 0] = x[:, 0]
    for t in range(1, x.shape[1]):
        y[:, t] = alpha * x[:, t] + (1.0 - alpha) * y[:, t - 1]
    return y


class TestEWMA:
    def test_shapes(self):
        check_shapes(EWMA(0.2))

    def test_errors(self):
        check_input_errors(EWMA(0.5))
        for alpha in (0.0, -0.1, 1.5, float("nan")):
            with pytest.raises(ValueError, match="alpha"):
                EWMA(alpha)
            with pytest.raises(ValueError, match="alpha"):
                ewma(random_path(), alpha)

    @pytest.mark.parametrize("alpha", [1.0, 0.5, 0.1, 0.01, 1e-4])
    @pytest.mark.parametrize("frames", FRAME_COUNTS)
    def test_reference(self, alpha, frames):
        path = random_path(2, frames, 3)
        assert_close(ewma(path, alpha), lfilter_reference(path.numpy(), alpha), atol=1e-10)
        assert_close(ewma(path, alpha), loop_reference(path.numpy(), alpha), atol=1e-10)

    def test_float32_reference(self):
        path = random_path(1, 2000, 8, torch.float32)
        scale = float(path.abs().max())
        assert_close(ewma(path, 0.05), lfilter_reference(path.double().numpy(), 0.05), atol=1e-5 * scale)

    def test_alpha_one_is_identity(self):
        path = random_path()
        assert_close(ewma(path, 1.0), path.numpy(), atol=1e-12)

    def test_from_span(self):
        assert EWMA.from_span(20).alpha == pytest.approx(2.0 / 21.0)
        assert span_to_alpha(1) == 1.0
        with pytest.raises(ValueError, match="span"):
            span_to_alpha(0.5)

    def test_causal(self):
        check_causal(EWMA(0.3))

    def test_batch_independent(self):
        check_batch_independent(EWMA(0.3))

    def test_constant(self):
        check_constant(EWMA(0.05))

    def test_single_frame(self):
        check_single_frame(EWMA(0.05))

    def test_gradcheck(self):
        check_gradcheck(EWMA(0.3))

    def test_module_equals_function(self):
        path = random_path()
        torch.testing.assert_close(EWMA(0.3)(path), ewma(path, 0.3))
        assert "alpha=0.3" in repr(EWMA(0.3))

    def test_scripted(self):
        function = script(ewma)
        check_scripted(EWMA(0.2), lambda p: function(p, 0.2))


class TestDualEWMA:
    def test_shapes(self):
        check_shapes(DualEWMA(20))

    def test_errors(self):
        check_input_errors(DualEWMA(20))
        with pytest.raises(ValueError, match="span"):
            DualEWMA(0)
        with pytest.raises(TypeError, match="int"):
            DualEWMA(2.5)

    @pytest.mark.parametrize("span", [1, 2, 7, 20])
    @pytest.mark.parametrize("frames", FRAME_COUNTS)
    def test_reference(self, span, frames):
        path = random_path(2, frames, 3)
        x = path.numpy()
        long_term = lfilter_reference(x, 2.0 / (span + 1))
        short_term = lfilter_reference(x, 2.0 / (max(span // 2, 1) + 1))
        assert_close(dual_ewma(path, span), 0.5 * (long_term + short_term), atol=1e-10)

    def test_causal(self):
        check_causal(DualEWMA(10))

    def test_constant(self):
        check_constant(DualEWMA(20))

    def test_single_frame(self):
        check_single_frame(DualEWMA(20))

    def test_gradcheck(self):
        check_gradcheck(DualEWMA(6))

    def test_module_equals_function(self):
        path = random_path()
        torch.testing.assert_close(DualEWMA()(path), dual_ewma(path, 20))

    def test_scripted(self):
        function = script(dual_ewma)
        check_scripted(DualEWMA(9), lambda p: function(p, 9))
