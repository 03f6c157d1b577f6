"""Frequency units of the thesis' filter levels: the one place where they are interpreted.

The thesis (Tables 7.1-7.3) gives Butterworth cut-offs 20, 30, 50, 60, 70 and FFT cut-offs
40, 50, 75, 85, 100 without units. Here a cut-off *level* ``L`` means ``L / 100`` Hz (centihertz) at the
video's frame rate (30 fps unless told otherwise), i.e. the normalised digital frequency
``Wn = (L / 100) / (fps / 2)`` (1 = Nyquist), as ``scipy.signal.butter`` expects.

This puts the Butterworth levels at 0.2-0.7 Hz and the FFT levels at 0.4-1.0 Hz: the band that separates
intentional camera motion (below about 1 Hz) from hand-held jitter (2-10 Hz), and the -3 dB frequencies of
the Gaussian sigmas 6-12 frames of the same table (about 0.13 / sigma cycles per frame, 0.33-0.66 Hz at
30 fps). Gaussian sigmas are in frames and Kalman levels are the ratio R / Q (see ``kalman.py``).

Human units (:func:`level_from_units`): a cut-off in Hz (the frequency filters and the Gaussian, through its
-3 dB point) or a smoothing window in seconds (the windowed and recursive filters, the Kalman filter through
its time constant, the Gaussian as its sigma), converted to the thesis level at the video's frame rate.

Low frame rates (:func:`usable_cutoff_hz`): a cut-off at or above :data:`MAX_NORMALIZED_CUTOFF` of the
Nyquist frequency ``fps / 2`` (e.g. the default 0.6 Hz on a 1 fps time-lapse) is lowered to it, with a
warning, so that every default filter can be built from 1 to 240 fps.
"""

import math
import warnings
from typing import Dict, Optional, Tuple

from stn_stab.smoothing._checks import check_positive

DEFAULT_FPS: float = 30.0

#: highest cut-off :func:`usable_cutoff_hz` lets through, as a fraction of the Nyquist frequency
MAX_NORMALIZED_CUTOFF: float = 0.8
#: -3 dB frequency of a Gaussian of sigma 1 frame, in cycles per frame: ``sqrt(ln 2) / (2 pi)``
GAUSSIAN_3DB_CYCLES: float = math.sqrt(math.log(2.0)) / (2.0 * math.pi)
#: filters whose level is a cut-off in centihertz
CUTOFF_FILTERS: Tuple[str, ...] = ("butterworth", "fft")
#: which human unit each filter takes in :func:`level_from_units`
HUMAN_UNITS: Dict[str, Tuple[str, ...]] = {
    "butterworth": ("cutoff_hz",),
    "fft": ("cutoff_hz",),
    "gaussian": ("cutoff_hz", "window_s"),
    "moving_average": ("window_s",),
    "dual_moving_average": ("window_s",),
    "ewma": ("window_s",),
    "dual_ewma": ("window_s",),
    "kalman": ("window_s",),
}

TABLE_7_1_LEVELS: Dict[str, Tuple[float, ...]] = {
    "butterworth": (20, 30, 50, 60, 70),
    "gaussian": (6, 8, 9, 10, 12),
    "kalman": (1, 5, 10, 30, 50),
    "fft": (40, 50, 75, 85, 100),
}
"""Table 7.1: the levels compared in the filter selection (cut-off levels, sigmas in frames, R/Q ratios)."""

TABLE_7_2_HOMOGRAPHY: Dict[str, float] = {"butterworth": 60, "kalman": 1}
"""Table 7.2: the levels selected for the homography-based system."""

TABLE_7_3_TRANSLATION: Dict[str, float] = {"butterworth": 70, "kalman": 50}
"""Table 7.3: the levels selected for the translation-based system."""


def level_to_hz(level: float) -> float:
    """Convert a thesis cut-off level to Hz: ``level / 100`` (the level is in centihertz).

    Args:
        level: cut-off level of Tables 7.1-7.3, e.g. 60 for Butterworth 60; > 0.

    Returns:
        The cut-off frequency in Hz, e.g. 0.6.

    Raises:
        ValueError: if ``level`` is not finite and positive.
    """
    check_positive(level, "cut-off level")
    return level / 100.0


def hz_to_normalized(hz: float, fps: float = DEFAULT_FPS) -> float:
    """Convert a frequency in Hz to the normalised digital frequency ``hz / (fps / 2)`` (1 = Nyquist).

    Args:
        hz: frequency in Hz, > 0.
        fps: frame rate of the trajectory in frames per second, > 0.

    Returns:
        ``Wn`` in (0, 1), as ``scipy.signal.butter`` takes it.

    Raises:
        ValueError: if ``hz`` or ``fps`` is not positive, or ``hz`` is at or above the Nyquist frequency.
    """
    check_positive(hz, "cut-off frequency")
    check_positive(fps, "fps")
    normalized = hz / (fps / 2.0)
    if normalized >= 1.0:
        raise ValueError(f"cut-off {hz} Hz must be below the Nyquist frequency {fps / 2.0} Hz (fps / 2) at "
                         f"{fps} fps: use a cut-off below {fps / 2.0} Hz (a level below {fps * 50.0})")
    return normalized


def level_to_normalized(level: float, fps: float = DEFAULT_FPS) -> float:
    """Thesis cut-off level to normalised frequency: ``hz_to_normalized(level_to_hz(level), fps)``."""
    return hz_to_normalized(level_to_hz(level), fps)


def hz_to_level(hz: float) -> float:
    """A cut-off in Hz as the thesis level (centihertz): ``100 * hz``; the inverse of :func:`level_to_hz`."""
    check_positive(hz, "cut-off frequency")
    return 100.0 * hz


def usable_cutoff_hz(hz: float, fps: float) -> float:
    """``hz``, or :data:`MAX_NORMALIZED_CUTOFF` of the Nyquist frequency where ``hz`` is at or above that.

    A cut-off the frame rate cannot represent (0.6 Hz at 1 fps, where Nyquist is 0.5 Hz) would make the filter
    impossible to design; lowering it keeps the filter a low-pass that removes the fastest motion the video
    holds. Warns (``UserWarning``) when it lowers the cut-off.

    Raises:
        ValueError: if ``hz`` or ``fps`` is not finite and positive.
    """
    check_positive(hz, "cut-off frequency")
    check_positive(fps, "fps")
    limit = MAX_NORMALIZED_CUTOFF * fps / 2.0
    if hz < limit:
        return hz
    warnings.warn(f"cut-off {hz:g} Hz is too high for {fps:g} fps (Nyquist {fps / 2.0:g} Hz): using {limit:g} Hz "
                  f"({MAX_NORMALIZED_CUTOFF:g} x Nyquist) instead", UserWarning, stacklevel=3)
    return limit


def seconds_to_frames(seconds: float, fps: float) -> float:
    """A duration in seconds as a (fractional) number of frames at ``fps``."""
    check_positive(seconds, "window")
    check_positive(fps, "fps")
    return seconds * fps


def level_from_units(name: str, fps: float, cutoff_hz: Optional[float] = None,
                     window_s: Optional[float] = None) -> float:
    """The thesis level of filter ``name`` (see :func:`~stn_stab.smoothing.registry.build_smoother`) for a
    cut-off in Hz or a smoothing window in seconds at ``fps``; exactly one of the two.

    - ``butterworth``, ``fft``: ``cutoff_hz`` -> level ``100 * cutoff_hz`` (the -3 dB frequency of the
      Butterworth, the highest frequency kept by the FFT).
    - ``gaussian``: ``cutoff_hz`` -> the sigma whose -3 dB frequency it is
      (``sigma = 0.1325 fps / cutoff_hz`` frames); ``window_s`` -> sigma ``window_s * fps`` frames.
    - ``moving_average``, ``dual_moving_average``: ``window_s`` -> window ``round(window_s * fps)`` frames
      (at least 1; the long window of the dual pair).
    - ``ewma``: ``window_s`` -> span ``window_s * fps`` frames (at least 1); ``dual_ewma``: rounded.
    - ``kalman``: ``window_s`` -> the ratio ``R / Q`` whose steady state is an EWMA with a time constant of
      ``window_s * fps`` frames (``K = 1 - exp(-1 / tau)``, ``R / Q = (1 - K) / K**2``).

    Raises:
        ValueError: an unknown filter, both or neither unit given, a unit the filter does not take, or a value
            that is not finite and positive.
    """
    if name not in HUMAN_UNITS:
        raise ValueError(f"unknown smoother {name!r}; choose one of {', '.join(HUMAN_UNITS)}")
    if (cutoff_hz is None) == (window_s is None):
        raise ValueError("give exactly one of cutoff_hz and window_s")
    unit = "cutoff_hz" if cutoff_hz is not None else "window_s"
    if unit not in HUMAN_UNITS[name]:
        raise ValueError(f"filter {name!r} takes {' or '.join(HUMAN_UNITS[name])}, not {unit}")
    check_positive(fps, "fps")
    if cutoff_hz is not None:
        check_positive(cutoff_hz, "cut-off frequency")
        if name == "gaussian":
            return GAUSSIAN_3DB_CYCLES * fps / cutoff_hz
        return hz_to_level(cutoff_hz)
    frames = seconds_to_frames(float(window_s), fps)
    if name in ("moving_average", "dual_moving_average", "dual_ewma"):
        return float(max(1, round(frames)))
    if name == "ewma":
        return max(1.0, frames)
    if name == "kalman":
        gain = 1.0 - math.exp(-1.0 / frames)
        return (1.0 - gain) / gain ** 2
    return frames  # gaussian sigma
