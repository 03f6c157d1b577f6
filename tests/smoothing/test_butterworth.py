import math

import numpy as np
import pytest
import scipy.signal
import torch

from stn_stab.smoothing import Butterworth, butterworth, butterworth_coefficients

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


def lfilter_reference(b: np.ndarray, a: np.ndarray, x: np.ndarray) -> np.ndarray:
    zi = scipy.signal.lfilter_zi(b, a)[None, :, None] * x[:, :1]
    return scipy.signal.lfilter(b, a, x, axis=1, zi=zi)[0]


def filtfilt_reference(b: np.ndarray, a: np.ndarray, x: np.ndarray) -> np.ndarray:
    """scipy.signal.filtfilt with its default padding, or the largest scipy accepts (T - 1)."""
    padlen = min(3 * max(len(a), len(b)), x.shape[1] - 1)
    return scipy.signal.filtfilt(b, a, x, axis=1, padlen=padlen)


DESIGNS = [(1, 50.0), (2, 20.0), (2, 60.0), (2, 70.0), (4, 30.0)]


class TestButterworth:
    def test_shapes(self):
        check_shapes(Butterworth())
        check_shapes(Butterworth(zero_phase=False))

    def test_errors(self):
        check_input_errors(Butterworth())
        check_input_errors(Butterworth(zero_phase=False))
        with pytest.raises(ValueError, match="order"):
            Butterworth(order=0)
        with pytest.raises(TypeError, match="order"):
            Butterworth(order=2.0)
        with pytest.raises(ValueError, match="Nyquist"):
            Butterworth(cutoff=1500.0, fps=30.0)  # 15 Hz = Nyquist at 30 fps
        with pytest.raises(ValueError, match="Nyquist"):
            Butterworth(cutoff=70.0, fps=1.0)
        for cutoff in (0.0, -20.0):
            with pytest.raises(ValueError, match="cut-off"):
                Butterworth(cutoff=cutoff)
        with pytest.raises(ValueError, match="fps"):
            Butterworth(fps=0.0)

    def test_coefficient_errors(self):
        path = random_path()
        b, a = butterworth_coefficients(2, 0.6)
        with pytest.raises(ValueError, match="padlen"):
            butterworth(path, b, a, True, -1)
        with pytest.raises(ValueError, match="a\\[0\\]"):
            butterworth(path, b, torch.tensor([0.0, 1.0, 0.5], dtype=torch.float64))
        with pytest.raises(ValueError, match="pole at z = 1"):
            butterworth(path, b, torch.tensor([1.0, -1.0], dtype=torch.float64))
        with pytest.raises(ValueError, match="unstable"):
            butterworth(random_path(1, 2000, 1), b, torch.tensor([1.0, -1.5], dtype=torch.float64))
        with pytest.raises(ValueError, match="1-D"):
            butterworth(path, b[None], a)

    @pytest.mark.parametrize("order", [1, 2, 3, 4, 6, 8])
    @pytest.mark.parametrize("cutoff_hz", [0.05, 0.2, 0.7, 3.0, 14.0])
    def test_design_matches_scipy_butter(self, order, cutoff_hz):
        b, a = butterworth_coefficients(order, cutoff_hz, 30.0)
        expected_b, expected_a = scipy.signal.butter(order, cutoff_hz / 15.0, btype="low")
        np.testing.assert_allclose(b.numpy(), expected_b, rtol=1e-10, atol=1e-15)
        np.testing.assert_allclose(a.numpy(), expected_a, rtol=1e-10, atol=1e-15)

    def test_coefficients_are_scipy_butter_buffers(self):
        module = Butterworth(order=2, cutoff=60.0, fps=30.0)
        b, a = scipy.signal.butter(2, 0.6 / 15.0)
        np.testing.assert_allclose(module.b.numpy(), b, rtol=1e-15)
        np.testing.assert_allclose(module.a.numpy(), a, rtol=1e-15)
        assert module.cutoff_hz == pytest.approx(0.6)
        assert set(module.state_dict()) == {"b", "a"}
        assert "0.6 Hz" in repr(module)

    @pytest.mark.parametrize("order, cutoff", DESIGNS)
    @pytest.mark.parametrize("frames", FRAME_COUNTS)
    def test_causal_reference(self, order, cutoff, frames):
        module = Butterworth(order, cutoff, zero_phase=False)
        path = random_path(2, frames, 3)
        expected = lfilter_reference(module.b.numpy(), module.a.numpy(), path.numpy())
        assert_close(module(path), expected, atol=1e-8)

    @pytest.mark.parametrize("order, cutoff", DESIGNS)
    @pytest.mark.parametrize("frames", FRAME_COUNTS + (2000,))
    def test_zero_phase_reference(self, order, cutoff, frames):
        module = Butterworth(order, cutoff)
        path = random_path(2, frames, 3)
        expected = filtfilt_reference(module.b.numpy(), module.a.numpy(), path.numpy())
        assert_close(module(path), expected, atol=1e-8)

    @pytest.mark.parametrize("padlen", [0, 1, 4, 30])
    def test_explicit_padlen(self, padlen):
        b, a = butterworth_coefficients(2, 0.5)
        path = random_path(1, 40, 2)
        expected = scipy.signal.filtfilt(b.numpy(), a.numpy(), path.numpy(), axis=1, padlen=padlen)
        assert_close(butterworth(path, b, a, True, padlen), expected, atol=1e-8)

    def test_float32_reference(self):
        module = Butterworth(2, 20.0)
        path = random_path(1, 3000, 8, torch.float32)
        expected = filtfilt_reference(module.b.numpy(), module.a.numpy(), path.double().numpy())
        assert_close(module(path), expected, atol=1e-5 * float(path.abs().max()))

    def test_frequency_response(self):
        # 0.1 Hz camera motion passes, 3 Hz hand-held jitter is removed (cut-off 0.6 Hz at 30 fps).
        t = torch.arange(900, dtype=torch.float64) / 30.0
        slow = torch.sin(2 * math.pi * 0.1 * t)
        jitter = torch.sin(2 * math.pi * 3.0 * t)
        out = Butterworth(2, 60.0)((slow + jitter).view(1, -1, 1))[0, :, 0]
        inner = slice(100, -100)
        assert (out - slow)[inner].abs().max() < 0.02

    def test_causal(self):
        check_causal(Butterworth(zero_phase=False))

    def test_batch_independent(self):
        check_batch_independent(Butterworth())

    def test_constant(self):
        check_constant(Butterworth())
        check_constant(Butterworth(4, 20.0, zero_phase=False))

    def test_single_frame(self):
        check_single_frame(Butterworth())
        check_single_frame(Butterworth(zero_phase=False))

    def test_gradcheck(self):
        check_gradcheck(Butterworth(2, 300.0))
        check_gradcheck(Butterworth(2, 300.0, zero_phase=False))

    def test_module_equals_function(self):
        module = Butterworth(3, 50.0, fps=25.0)
        path = random_path()
        torch.testing.assert_close(module(path), butterworth(path, module.b, module.a))

    def test_float64_buffers_follow_module_dtype(self):
        module = Butterworth().to(torch.float32)
        path = random_path()
        reference = Butterworth()(path)
        torch.testing.assert_close(module(path), reference, atol=1e-4, rtol=0.0)

    def test_scripted(self):
        function = script(butterworth)
        module = Butterworth(2, 60.0)
        check_scripted(module, lambda p: function(p, module.b, module.a, True, None))
        causal = Butterworth(2, 60.0, zero_phase=False)
        check_scripted(causal, lambda p: function(p, causal.b, causal.a, False, None))
