import math

import numpy as np
import pytest
import torch

from stn_stab.smoothing import FFTLowPass, fft_lowpass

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


def numpy_reference(x: np.ndarray, cutoff_hz: float, fps: float, detrend: bool = True) -> np.ndarray:
    frames = x.shape[1]
    if frames == 1:
        return x
    if detrend:
        ramp = (np.arange(frames) / (frames - 1))[None, :, None]
        trend = x[:, :1] + (x[:, -1:] - x[:, :1]) * ramp
    else:
        trend = np.zeros_like(x[:, :1])
    spectrum = np.fft.rfft(x - trend, axis=1)
    spectrum[:, np.fft.rfftfreq(frames, d=1.0 / fps) > cutoff_hz] = 0.0
    return np.fft.irfft(spectrum, n=frames, axis=1) + trend


class TestFFTLowPass:
    def test_shapes(self):
        check_shapes(FFTLowPass(100.0))

    def test_errors(self):
        check_input_errors(FFTLowPass(50.0))
        with pytest.raises(ValueError, match="Nyquist"):
            FFTLowPass(1500.0)  # 15 Hz = Nyquist at 30 fps
        with pytest.raises(ValueError, match="Nyquist"):
            fft_lowpass(random_path(), 15.0, 30.0)
        with pytest.raises(ValueError, match="cut-off"):
            FFTLowPass(0.0)
        with pytest.raises(ValueError, match="fps"):
            FFTLowPass(50.0, fps=-30.0)

    @pytest.mark.parametrize("cutoff", [40.0, 50.0, 75.0, 85.0, 100.0])
    @pytest.mark.parametrize("frames", FRAME_COUNTS + (201,))
    def test_reference(self, cutoff, frames):
        path = random_path(2, frames, 3)
        expected = numpy_reference(path.numpy(), cutoff / 100.0, 30.0)
        assert_close(FFTLowPass(cutoff)(path), expected, atol=1e-10)

    @pytest.mark.parametrize("fps", [25.0, 60.0])
    def test_reference_without_detrend(self, fps):
        path = random_path(2, 120, 3)
        expected = numpy_reference(path.numpy(), 0.8, fps, detrend=False)
        assert_close(fft_lowpass(path, 0.8, fps, False), expected, atol=1e-10)

    def test_float32_reference(self):
        path = random_path(1, 3000, 8, torch.float32)
        expected = numpy_reference(path.double().numpy(), 0.5, 30.0)
        assert_close(fft_lowpass(path, 0.5), expected, atol=1e-5 * float(path.abs().max()))

    def test_step_like_cut(self):
        # 300 frames at 30 fps: bins every 0.1 Hz. 0.5 Hz (at the cut-off) stays, 0.6 Hz goes entirely.
        t = torch.arange(300, dtype=torch.float64) / 30.0
        kept = torch.sin(2 * math.pi * 0.5 * t)
        removed = torch.sin(2 * math.pi * 0.6 * t)
        out = fft_lowpass((kept + removed).view(1, -1, 1), 0.5, 30.0, detrend=False)[0, :, 0]
        assert_close(out, kept.numpy(), atol=1e-10)

    def test_detrend_keeps_end_points_of_a_ramp(self):
        ramp = torch.linspace(0.0, 50.0, 100, dtype=torch.float64).view(1, -1, 1)
        assert_close(fft_lowpass(ramp, 0.4), ramp.numpy(), atol=1e-10)
        # Without detrending the periodic extension jumps from 50 back to 0 and the ends ring.
        assert float((fft_lowpass(ramp, 0.4, 30.0, False) - ramp).abs().max()) > 5.0

    def test_batch_independent(self):
        check_batch_independent(FFTLowPass(75.0))

    def test_constant(self):
        check_constant(FFTLowPass(40.0))

    def test_single_frame(self):
        check_single_frame(FFTLowPass(40.0))

    def test_gradcheck(self):
        check_gradcheck(FFTLowPass(300.0))

    def test_module_equals_function(self):
        path = random_path()
        torch.testing.assert_close(FFTLowPass(85.0, 25.0)(path), fft_lowpass(path, 0.85, 25.0))
        assert "0.85 Hz" in repr(FFTLowPass(85.0))

    def test_scripted(self):
        function = script(fft_lowpass)
        check_scripted(FFTLowPass(50.0), lambda p: function(p, 0.5, 30.0, True))
