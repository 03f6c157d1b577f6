"""Motion-vector integration with damping (thesis Eq. 2.2)."""

from typing import List

import torch
from torch import Tensor, nn

from stn_stab.planning.camera_path import (
    PATH_MODELS,
    accumulate_path,
    homographies_from_path,
    path_from_homographies,
)


class MotionIntegrationPlanner(nn.Module):
    r"""Correction vectors by damped integration of the frame-to-frame motion (Eq. 2.2).

    :math:`V_{int}(n) = k \, V_{int}(n-1) + V_{act}(n)`, with :math:`V_{act}` the frame-to-frame motion in the
    ``model``'s parameters; the integrated vector is the part of the accumulated path that is removed, so
    slow (intentional) motion leaks through at a rate set by the damping ``k`` in ``[0, 1)``.

    Args:
        damping: k; closer to 1 stabilises more but lets the frame drift further.
        model: ``"translation"``, ``"similarity"`` or ``"homography"``.
    """

    lags: List[int]
    damping: float
    model: str

    def __init__(self, damping: float = 0.9, model: str = "translation") -> None:
        super().__init__()
        if not 0.0 <= damping < 1.0:
            raise ValueError(f"damping must be in [0, 1), got {damping}")
        if model not in PATH_MODELS:
            raise ValueError(f"model must be one of {PATH_MODELS}, got {model!r}")
        self.damping = damping
        self.model = model
        self.lags = [1]

    def forward(self, past_homo_cur: Tensor, valid: Tensor, height: int, width: int) -> Tensor:
        """Corrections ``stable_homo_cur`` ``(T, 3, 3)`` from ``past_homo_cur`` ``(T, 1, 3, 3)``."""
        path = path_from_homographies(accumulate_path(past_homo_cur[1:, 0]), self.model, height, width)
        v_act = torch.cat([torch.zeros_like(path[:1]), path[1:] - path[:-1]], dim=0)
        v_int: List[Tensor] = [torch.zeros_like(path[0])]
        for t in range(1, path.shape[0]):
            v_int.append(self.damping * v_int[t - 1] + v_act[t])
        integrated = torch.stack(v_int, dim=0)
        first_homo_cur = homographies_from_path(path, self.model, height, width)
        first_homo_stable = homographies_from_path(path - integrated, self.model, height, width)
        stable_homo_cur = torch.linalg.solve(first_homo_stable, first_homo_cur)
        return stable_homo_cur / stable_homo_cur[:, 2:3, 2:3]
