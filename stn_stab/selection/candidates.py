"""The filter-selection candidates: Table 7.1's 20 filter-levels, the two filter systems, their fixed defaults."""

from typing import List, NamedTuple, Tuple

from stn_stab.smoothing.units import TABLE_7_1_LEVELS
from stn_stab.systems import default_level

#: the two Ch. 7 systems the thesis selects filters for (Tables 7.2 / 7.3)
SELECTION_SYSTEMS: Tuple[str, ...] = ("translation-filter", "homography-filter")


class Candidate(NamedTuple):
    """One filter-level of Table 7.1, e.g. ``Candidate("butterworth", 70.0)``."""

    filter_name: str
    level: float

    @property
    def label(self) -> str:
        """``"butterworth 70"``: the name used in reports and win tables."""
        return candidate_label(self.filter_name, self.level)


def candidate_label(filter_name: str, level: float) -> str:
    """``"<filter> <level>"`` with the level printed as in Table 7.1 (``70``, not ``70.0``)."""
    return f"{filter_name} {float(level):g}"


def table_7_1_candidates() -> List[Candidate]:
    """The 20 filter-levels of Table 7.1, filter by filter in the table's order.

    Returns:
        Butterworth 20/30/50/60/70, Gaussian 6/8/9/10/12, Kalman 1/5/10/30/50, FFT 40/50/75/85/100.
    """
    return [Candidate(name, float(level)) for name, levels in TABLE_7_1_LEVELS.items() for level in levels]


def check_system(system: str) -> str:
    """Return ``system`` if it is one of :data:`SELECTION_SYSTEMS`, else raise ``ValueError``."""
    if system not in SELECTION_SYSTEMS:
        raise ValueError(f"unknown system {system!r}; choose one of {', '.join(SELECTION_SYSTEMS)}")
    return system


def path_model(system: str) -> str:
    """The camera-path model a system filters: ``"translation"`` (x, y) or ``"homography"`` (8 parameters)."""
    return check_system(system).split("-")[0]


def fixed_default(system: str) -> Candidate:
    """The thesis's fixed choice: Butterworth 70 for translation (Table 7.3), Butterworth 60 for homography (7.2)."""
    return Candidate("butterworth", float(default_level(check_system(system), "butterworth")))


class CandidateResult(NamedTuple):
    """The scores of one system x filter-level on one video (plain numbers, JSON-ready).

    Attributes:
        system: ``"translation-filter"`` or ``"homography-filter"``.
        filter_name: Table 7.1 filter.
        level: its level.
        dx: D_f(x), mean horizontal feature distance to the ground truth over the frame width.
        dy: D_f(y), the same vertically over the frame height.
        en_low: ``En_low`` in ``(0, 1]``: low-frequency (2nd-6th) energy fraction of the smoothed path, minimum
            over the filtered parameters (x, y or the 8 homography parameters).
        ssim: mean SSIM against the ground truth (not part of Stab; reported alongside).
        border_px: largest black-border excess of the plan over the frames (:func:`border_excess`), pixels.
        skipped_frames: frames where no feature could be tracked (left out of D_f).
    """

    system: str
    filter_name: str
    level: float
    dx: float
    dy: float
    en_low: float
    ssim: float
    border_px: float
    skipped_frames: int
