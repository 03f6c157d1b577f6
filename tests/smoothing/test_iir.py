import numpy as np
import pytest
import scipy.signal
import torch

from stn_stab.smoothing._iir import (
    filtfilt_steady,
    first_order_lowpass,
    iir_dc_gain,
    iir_impulse_response,
    lfilter_steady,
)

from ._helpers import random_path, script


def design(order: int = 2, wn: float = 0.04):
    b, a = scipy.signal.butter(order, wn)
    return b, a, torch.as_tensor(b), torch.as_tensor(a)


class TestIirImpulseResponse:
    @pytest.mark.parametrize("order, wn", [(1, 0.3), (2, 0.04), (4, 0.02)])
    def test_scipy_lfilter_impulse(self, order, wn):
        b, a, bt, at = design(order, wn)
        h = iir_impulse_response(bt, at, 50_000)
        impulse = np.zeros(h.shape[0] + 200)
        impulse[0] = 1.0
        expected = scipy.signal.lfilter(b, a, impulse)
        peak = np.abs(expected).max()
        np.testing.assert_allclose(h.numpy(), expected[: h.shape[0]], rtol=0, atol=1e-11 * peak)
        # It stopped early, once the rest had decayed below 1e-13 of the peak.
        assert h.shape[0] < 50_000
        assert np.abs(expected[h.shape[0] :]).max() < 1e-12 * np.abs(expected).max()

    def test_length_cap_and_unnormalised_a(self):
        h = iir_impulse_response(torch.tensor([2.0]), torch.tensor([2.0, -1.0]), 5)
        np.testing.assert_allclose(h.numpy(), [1.0, 0.5, 0.25, 0.125, 0.0625])

    def test_fir(self):
        h = iir_impulse_response(torch.tensor([0.25, 0.5, 0.25]), torch.tensor([1.0]), 100)
        np.testing.assert_allclose(h.numpy(), [0.25, 0.5, 0.25])

    def test_scripted_is_float64_exact(self):
        _, _, bt, at = design()
        torch.testing.assert_close(
            script(iir_impulse_response)(bt, at, 2000, 1e-13),
            iir_impulse_response(bt, at, 2000),
            atol=0,
            rtol=0,
        )

    def test_errors(self):
        with pytest.raises(ValueError, match="a\\[0\\]"):
            iir_impulse_response(torch.tensor([1.0]), torch.tensor([0.0, 1.0]), 10)
        with pytest.raises(ValueError, match="unstable"):
            iir_impulse_response(torch.tensor([1.0]), torch.tensor([1.0, -3.0]), 10_000)
        with pytest.raises(ValueError, match="NaN"):
            iir_impulse_response(torch.tensor([float("nan")]), torch.tensor([1.0]), 10)
        with pytest.raises(ValueError, match="non-empty"):
            iir_impulse_response(torch.tensor([]), torch.tensor([1.0]), 10)


class TestIirDcGain:
    def test_values(self):
        _, _, bt, at = design()
        assert iir_dc_gain(bt, at) == pytest.approx(1.0, abs=1e-12)
        assert iir_dc_gain(torch.tensor([1.0, 1.0]), torch.tensor([4.0])) == 0.5
        with pytest.raises(ValueError, match="pole at z = 1"):
            iir_dc_gain(torch.tensor([1.0]), torch.tensor([1.0, -1.0]))


class TestLfilterSteady:
    def test_scipy(self):
        b, a, bt, at = design()
        x = random_path(1, 400, 3)[0].T.contiguous()
        expected = scipy.signal.lfilter(b, a, x.numpy(), zi=scipy.signal.lfilter_zi(b, a) * x.numpy()[:, :1])[
            0
        ]
        out = lfilter_steady(x, iir_impulse_response(bt, at, 400), iir_dc_gain(bt, at))
        np.testing.assert_allclose(out.numpy(), expected, rtol=0, atol=1e-10)


class TestFiltfiltSteady:
    def test_scipy(self):
        b, a, bt, at = design()
        x = random_path(1, 400, 3)[0].T.contiguous()
        expected = scipy.signal.filtfilt(b, a, x.numpy(), padlen=25)
        out = filtfilt_steady(x, iir_impulse_response(bt, at, 450), iir_dc_gain(bt, at), 25)
        np.testing.assert_allclose(out.numpy(), expected, rtol=0, atol=1e-10)


class TestFirstOrderLowpass:
    def test_loop(self):
        x = random_path(1, 50, 2)[0].T.contiguous()
        initial = torch.tensor([[3.0], [-1.0]], dtype=torch.float64)
        expected = np.empty((2, 50))
        state = initial[:, 0].numpy()
        for t in range(50):
            state = 0.2 * x[:, t].numpy() + 0.8 * state
            expected[:, t] = state
        np.testing.assert_allclose(first_order_lowpass(x, 0.2, initial).numpy(), expected, atol=1e-12)
