"""Camera-path smoothing: filters mapping a trajectory ``(B, T, P)`` to a smoothed ``(B, T, P)``.

Each filter is a function plus an ``nn.Module`` (thesis Ch. 5-7); frequency units are in :mod:`.units`,
see ``docs/smoothing_units.md``.
"""

from stn_stab.smoothing.butterworth import Butterworth, butterworth, butterworth_coefficients
from stn_stab.smoothing.ewma import EWMA, DualEWMA, dual_ewma, ewma, span_to_alpha
from stn_stab.smoothing.fft import FFTLowPass, fft_lowpass
from stn_stab.smoothing.gaussian import Gaussian, gaussian, gaussian_kernel1d
from stn_stab.smoothing.kalman import Kalman, kalman, steady_state_gain
from stn_stab.smoothing.moving_average import (
    DualMovingAverage,
    MovingAverage,
    dual_moving_average,
    moving_average,
)
from stn_stab.smoothing.registry import SMOOTHER_NAMES, build_smoother
from stn_stab.smoothing.units import (
    DEFAULT_FPS,
    TABLE_7_1_LEVELS,
    TABLE_7_2_HOMOGRAPHY,
    TABLE_7_3_TRANSLATION,
    hz_to_normalized,
    level_to_hz,
    level_to_normalized,
)

__all__ = [
    "DEFAULT_FPS",
    "EWMA",
    "SMOOTHER_NAMES",
    "TABLE_7_1_LEVELS",
    "TABLE_7_2_HOMOGRAPHY",
    "TABLE_7_3_TRANSLATION",
    "Butterworth",
    "DualEWMA",
    "DualMovingAverage",
    "FFTLowPass",
    "Gaussian",
    "Kalman",
    "MovingAverage",
    "build_smoother",
    "butterworth",
    "butterworth_coefficients",
    "dual_ewma",
    "dual_moving_average",
    "ewma",
    "fft_lowpass",
    "gaussian",
    "gaussian_kernel1d",
    "hz_to_normalized",
    "kalman",
    "level_to_hz",
    "level_to_normalized",
    "moving_average",
    "span_to_alpha",
    "steady_state_gain",
]
