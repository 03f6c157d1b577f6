"""Build a smoothing filter from its name and thesis level (e.g. from a config file)."""

from typing import Tuple

from torch import nn

from stn_stab.smoothing._checks import check_integer_level
from stn_stab.smoothing.butterworth import Butterworth
from stn_stab.smoothing.ewma import EWMA, DualEWMA
from stn_stab.smoothing.fft import FFTLowPass
from stn_stab.smoothing.gaussian import Gaussian
from stn_stab.smoothing.kalman import Kalman
from stn_stab.smoothing.moving_average import DualMovingAverage, MovingAverage
from stn_stab.smoothing.units import DEFAULT_FPS, hz_to_level, level_to_hz, usable_cutoff_hz

SMOOTHER_NAMES: Tuple[str, ...] = (
    "moving_average",
    "dual_moving_average",
    "ewma",
    "dual_ewma",
    "butterworth",
    "gaussian",
    "kalman",
    "fft",
)


def build_smoother(name: str, level: float, fps: float = DEFAULT_FPS) -> nn.Module:
    """Build the smoothing module ``name`` at the thesis level ``level``.

    What ``level`` means per name:

    - ``"moving_average"``: causal window ``n`` in frames (Ch. 5 output i; the thesis uses 20).
    - ``"dual_moving_average"``: long window ``n`` of the ``n`` / ``n // 2`` pair (Ch. 5 output ii).
    - ``"ewma"``: span ``n`` in frames, ``alpha = 2 / (n + 1)`` (Ch. 6).
    - ``"dual_ewma"``: long span ``n`` of the ``n`` / ``n // 2`` pair (Ch. 6 output ii).
    - ``"butterworth"``: cut-off level, ``level / 100`` Hz, order 2, zero phase (Tables 7.1-7.3).
    - ``"gaussian"``: sigma in frames (Table 7.1).
    - ``"kalman"``: prediction error covariance level = ``R / Q`` ratio, causal filter (Tables 7.1-7.3).
    - ``"fft"``: cut-off level, ``level / 100`` Hz, brick wall (Table 7.1).

    Args:
        name: one of :data:`SMOOTHER_NAMES`.
        level: the filter's level, as above.
        fps: frame rate of the trajectory (used by the frequency cut-offs). A Butterworth or FFT cut-off too
            high for it is lowered with a warning (:func:`~stn_stab.smoothing.units.usable_cutoff_hz`), so
            the thesis levels work at any frame rate, down to 1 fps.

    Returns:
        The configured module, mapping ``(B, T, P)`` to ``(B, T, P)``.

    Raises:
        ValueError: for an unknown name or an invalid level (e.g. a fractional window, a cut-off <= 0).

    Example:
        >>> build_smoother("butterworth", 60)
        Butterworth(order=2, cutoff=60.0 (0.6 Hz), fps=30.0, zero_phase=True)
    """
    level = float(level)
    if name in ("butterworth", "fft"):
        cutoff_hz = level_to_hz(level)
        usable = usable_cutoff_hz(cutoff_hz, fps)
        if usable != cutoff_hz:
            level = hz_to_level(usable)
    if name == "moving_average":
        return MovingAverage(check_integer_level(level, "window"), causal=True)
    if name == "dual_moving_average":
        return DualMovingAverage(check_integer_level(level, "window"))
    if name == "ewma":
        return EWMA.from_span(level)
    if name == "dual_ewma":
        return DualEWMA(check_integer_level(level, "span"))
    if name == "butterworth":
        return Butterworth(order=2, cutoff=level, fps=fps, zero_phase=True)
    if name == "gaussian":
        return Gaussian(sigma=level)
    if name == "kalman":
        return Kalman(prediction_error_covariance=level)
    if name == "fft":
        return FFTLowPass(cutoff=level, fps=fps)
    raise ValueError("unknown smoother {!r}; choose one of {}".format(name, ", ".join(SMOOTHER_NAMES)))
