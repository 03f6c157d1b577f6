"""The thesis' *Stab* criterion (Eq. 7.1) as a streaming ``torchmetrics.Metric``."""

from typing import Any, Dict, Optional

import torch
from torch import Tensor
from torchmetrics import Metric
from torchmetrics.utilities import dim_zero_cat

from stn_stab.metrics._streaming import counts_as_update
from stn_stab.metrics.functional._features import check_working_size
from stn_stab.metrics.functional.reference import _feature_displacement_compute, _feature_displacement_update
from stn_stab.metrics.functional.stab import stab


class Stab(Metric):
    """``Stab = D_f(x) + D_f(y) + alpha / En_low`` (Eq. 7.1, lower is better).

    See :func:`~stn_stab.metrics.functional.stab`.

    ``update(stabilized, ground_truth, path=None)`` takes a chunk of ``(T, C, H, W)`` stabilised and
    ground-truth frames (for the feature displacement, tracked as in
    :func:`~stn_stab.metrics.functional.feature_displacement` with its default settings) and optionally the
    next ``(t, P)`` rows of the accumulated camera path of the ``P`` filtered parameters; path rows are
    concatenated in update order (``dist_reduce_fx="cat"``), so the path may also be given in one update.
    ``compute()`` needs at least 3 path rows.

    Args:
        alpha: proportionality constant of the frequency term (0.01: see the functional).
        num_low: number of low frequencies of ``En_low``.
        eps: energy regulariser of ``En_low``.
        working_size: track the features at a working resolution (long side in pixels, ``None``: full
            resolution), the distances scaled back to full-frame pixels.
        kwargs: forwarded to ``torchmetrics.Metric``.
    """

    is_differentiable = False
    higher_is_better = False
    full_state_update = False

    def __init__(self, alpha: float = 0.01, num_low: int = 5, eps: float = 1e-6,
                 working_size: Optional[int] = None, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        if alpha < 0.0:
            raise ValueError(f"alpha must be >= 0, got {alpha}.")
        check_working_size(working_size)
        self.working_size = working_size
        self.alpha = float(alpha)
        self.num_low = int(num_low)
        self.eps = float(eps)
        for name in ("sum_dx", "sum_dy", "sum_dx_px", "sum_dy_px"):
            self.add_state(name, default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("num_valid_frames", default=torch.tensor(0), dist_reduce_fx="sum")
        self.add_state("num_skipped_frames", default=torch.tensor(0), dist_reduce_fx="sum")
        self.add_state("path", default=[], dist_reduce_fx="cat")

    def update(self, stabilized: Tensor, ground_truth: Tensor, path: Optional[Tensor] = None) -> None:
        """Track the features of a chunk of frame pairs and append path rows."""
        self.update_from_statistics(_feature_displacement_update(stabilized, ground_truth,
                                                                 working_size=self.working_size), path)

    @counts_as_update
    def update_from_statistics(self, stats: Dict[str, Tensor], path: Optional[Tensor] = None) -> None:
        """Add feature-displacement statistics of frames tracked already
        (:func:`~stn_stab.metrics.functional.reference.feature_displacement_statistics`, shared with
        :class:`~stn_stab.metrics.FeatureDisplacement`) and the next path rows."""
        for name, value in stats.items():
            setattr(self, name, getattr(self, name) + value.to(self.device))
        if path is not None:
            if not isinstance(path, Tensor) or not path.is_floating_point():
                raise TypeError("path must be a floating point tensor of shape (t, P) or (t,).")
            if path.dim() not in (1, 2):
                raise ValueError(f"path must have shape (t, P) or (t,), got {tuple(path.shape)}.")
            rows = path.detach().to(self.device, torch.float64)
            self.path.append(rows.unsqueeze(-1) if rows.dim() == 1 else rows)

    def compute(self) -> Tensor:
        """Stab of all frames and path rows seen."""
        if len(self.path) == 0:
            raise ValueError("Stab needs the camera path: pass path rows to update().")
        displacement = _feature_displacement_compute(self.sum_dx, self.sum_dy, self.sum_dx_px, self.sum_dy_px,
                                                     self.num_valid_frames, self.num_skipped_frames)
        value = stab(displacement["dx"], displacement["dy"], dim_zero_cat(self.path), alpha=self.alpha,
                     num_low=self.num_low, eps=self.eps)
        return value.to(self.dtype)
