"""Frequency units of the thesis' filter levels: the one place where they are interpreted.

The thesis (Tables 7.1-7.3) gives Butterworth cut-offs 20, 30, 50, 60, 70 and FFT cut-offs
40, 50, 75, 85, 100 without units. Here a cut-off *level* ``L`` means ``L / 100`` Hz (centihertz) at the
video's frame rate (30 fps unless told otherwise), i.e. the normalised digital frequency
``Wn = (L / 100) / (fps / 2)`` (1 = Nyquist), as ``scipy.signal.butter`` expects.

This puts the Butterworth levels at 0.2-0.7 Hz and the FFT levels at 0.4-1.0 Hz: the band that separates
intentional camera motion (below about 1 Hz) from hand-held jitter (2-10 Hz), and the -3 dB frequencies of
the Gaussian sigmas 6-12 frames of the same table (about 0.13 / sigma cycles per frame, 0.33-0.66 Hz at
30 fps). Gaussian sigmas are in frames and Kalman levels are the ratio R / Q (see ``kalman.py``).
"""

from typing import Dict, Tuple

from stn_stab.smoothing._checks import check_positive

DEFAULT_FPS: float = 30.0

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
        raise ValueError(f"cut-off {hz} Hz must be below the Nyquist frequency {fps / 2.0} Hz (fps / 2)")
    return normalized


def level_to_normalized(level: float, fps: float = DEFAULT_FPS) -> float:
    """Thesis cut-off level to normalised frequency: ``hz_to_normalized(level_to_hz(level), fps)``."""
    return hz_to_normalized(level_to_hz(level), fps)
