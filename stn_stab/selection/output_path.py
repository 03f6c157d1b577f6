"""The camera path of a planned output: the accumulated motion after the corrections, in the filtered parameters."""

from torch import Tensor

from stn_stab.metrics.functional import low_frequency_energy_ratio
from stn_stab.planning.camera_path import PATH_MODELS, accumulate_path, path_from_homographies


def output_path(prev_homo_cur: Tensor, stable_homo_cur: Tensor, model: str, height: int, width: int) -> Tensor:
    """The smoothed path ``X_lpf`` ``(T, P)`` that corrections ``stable_homo_cur`` move the frames onto.

    The input path is ``first_homo_cur = accumulate_path(prev_homo_cur)`` (frame ``t`` -> frame 0); the output
    camera sees frame ``t`` through ``stable_homo_cur[t]``, so its path is
    ``first_homo_stable = first_homo_cur @ stable_homo_cur^-1``, parameterised like the filter parameterised it
    (:func:`~stn_stab.planning.camera_path.path_from_homographies`: x, y in pixels for ``"translation"``, the 8
    normalised homography parameters for ``"homography"``). For a path-smoothing plan this is exactly the
    filtered path the planner computed, the path whose low-frequency energy the thesis's Stab (Eq. 7.1) scores.

    Args:
        prev_homo_cur: ``(T - 1, 3, 3)`` pixel motion, element ``t`` maps frame ``t + 1`` to frame ``t``.
        stable_homo_cur: ``(T, 3, 3)`` pixel corrections, frame ``t`` -> output frame ``t``.
        model: ``"translation"``, ``"similarity"`` or ``"homography"``.
        height: frame height in pixels.
        width: frame width in pixels.

    Returns:
        ``(T, P)`` path in the dtype of ``prev_homo_cur`` (use float64 for the spectra).

    Raises:
        ValueError: shapes that do not fit together, or an unknown model.
    """
    if model not in PATH_MODELS:
        raise ValueError(f"model must be one of {PATH_MODELS}, got {model!r}")
    if prev_homo_cur.dim() != 3 or prev_homo_cur.shape[-2:] != (3, 3):
        raise ValueError(f"prev_homo_cur must be (T - 1, 3, 3), got {list(prev_homo_cur.shape)}")
    if stable_homo_cur.shape != (prev_homo_cur.shape[0] + 1, 3, 3):
        raise ValueError(f"stable_homo_cur must be ({prev_homo_cur.shape[0] + 1}, 3, 3) for "
                         f"{prev_homo_cur.shape[0]} motions, got {list(stable_homo_cur.shape)}")
    first_homo_cur = accumulate_path(prev_homo_cur)
    first_homo_stable = first_homo_cur @ stable_homo_cur.to(first_homo_cur).inverse()
    return path_from_homographies(first_homo_stable, model, height, width)


def path_en_low(path: Tensor) -> float:
    """``En_low`` of a ``(T, P)`` path (Eq. 7.1): the minimum over parameters of the low-frequency energy ratio."""
    return float(low_frequency_energy_ratio(path.double()).min())
