"""Frame-position smoothing (thesis Eq. 2.1, Ch. 7): low-pass the accumulated path, correct the difference."""

from typing import List

import torch
from torch import Tensor, nn

from stn_stab.planning.camera_path import (
    PATH_MODELS,
    accumulate_path,
    homographies_from_path,
    path_from_homographies,
)


def corrections_from_paths(path: Tensor, smooth_path: Tensor, model: str, height: int, width: int) -> Tensor:
    """Corrections ``stable_homo_cur`` ``(T, 3, 3)`` that move each frame from ``path`` onto ``smooth_path``.

    Args:
        path: ``(T, P)`` the actual camera trajectory ``X_act`` (:func:`path_from_homographies`).
        smooth_path: ``(T, P)`` the low-passed trajectory ``X_lpf``.
        model: the trajectories' parameterisation.
        height: frame height in pixels.
        width: frame width in pixels.

    Returns:
        Pixel homographies mapping frame ``t`` to output frame ``t``, ``h33 = 1``. Both paths go through
        the same model, so equal paths give the identity and the translation model gives pure translations
        by ``path - smooth_path`` (what the whole-pixel synthesis needs).
    """
    first_homo_cur = homographies_from_path(path, model, height, width)
    first_homo_stable = homographies_from_path(smooth_path, model, height, width)
    # the virtual stable camera at t sees frame t through X_lpf^-1 X_act (Eq. 2.1's V_cor as a warp)
    stable_homo_cur = torch.linalg.solve(first_homo_stable, first_homo_cur)
    return stable_homo_cur / stable_homo_cur[:, 2:3, 2:3]


def end_point_trend(path: Tensor) -> Tensor:
    """The straight line ``(T, P)`` through the first and last samples of ``path`` ``(T, P)``."""
    num = path.shape[0]
    if num < 2:
        return torch.zeros_like(path)
    ramp = torch.linspace(0.0, 1.0, num, dtype=path.dtype, device=path.device)[:, None]
    return path[:1] + ramp * (path[-1:] - path[:1])


def plan_path_smoothing(prev_homo_cur: Tensor, smoother: nn.Module, model: str, height: int,
                        width: int, detrend: bool = True) -> Tensor:
    """Corrections ``stable_homo_cur`` ``(T, 3, 3)`` from frame-to-frame motion ``(T - 1, 3, 3)``.

    With ``detrend`` the line through the path's end points is taken out before filtering and put back
    after, so that filters padding by reflection (Gaussian, moving average) keep a pan a pan up to the
    clip's ends instead of bending it flat there; the filters are linear, so nothing else changes.

    Eager-mode convenience (TorchScript can't take a module argument): :class:`PathSmoothingPlanner`
    runs the same steps.
    """
    path = path_from_homographies(accumulate_path(prev_homo_cur), model, height, width)    # X_act
    trend = end_point_trend(path) if detrend else torch.zeros_like(path)
    smooth_path = smoother((path - trend).unsqueeze(0)).squeeze(0) + trend                   # X_lpf
    return corrections_from_paths(path, smooth_path, model, height, width)


class PathSmoothingPlanner(nn.Module):
    """Plan corrections by smoothing the accumulated camera path (frame-position smoothing, Eq. 2.1).

    The accumulated global motion ``X_act`` is parameterised by ``model`` (translation, similarity or the
    8 homography parameters), each parameter is low-passed by ``smoother`` (any ``(B, T, P)`` filter of
    :mod:`stn_stab.smoothing`) into ``X_lpf``, and each frame is warped from ``X_act`` onto ``X_lpf``.

    Args:
        smoother: the path filter.
        model: ``"translation"``, ``"similarity"`` or ``"homography"``.
        detrend: filter the path minus the line through its end points (see :func:`plan_path_smoothing`).
            Only for offline (non-causal) use: the end point is in the future.
    """

    lags: List[int]
    model: str
    detrend: bool

    def __init__(self, smoother: nn.Module, model: str = "similarity", detrend: bool = True) -> None:
        super().__init__()
        if model not in PATH_MODELS:
            raise ValueError(f"model must be one of {PATH_MODELS}, got {model!r}")
        self.smoother = smoother
        self.model = model
        self.detrend = detrend
        self.lags = [1]

    def forward(self, past_homo_cur: Tensor, valid: Tensor, height: int, width: int) -> Tensor:
        """Corrections ``stable_homo_cur`` ``(T, 3, 3)``.

        Args:
            past_homo_cur: ``(T, 1, 3, 3)`` motion to the previous frame (row 0 unused).
            valid: ``(T, 1)`` validity mask (unused: row 0 is the only invalid one).
            height: frame height in pixels.
            width: frame width in pixels.
        """
        path = path_from_homographies(accumulate_path(past_homo_cur[1:, 0]), self.model, height, width)
        trend = end_point_trend(path) if self.detrend else torch.zeros_like(path)
        smooth_path = self.smoother((path - trend).unsqueeze(0)).squeeze(0) + trend
        return corrections_from_paths(path, smooth_path, self.model, height, width)
