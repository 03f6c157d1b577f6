"""Error of estimated motion parameters against the true ones as a streaming ``torchmetrics.Metric``."""

from typing import Any, Dict

import torch
from torch import Tensor
from torchmetrics import Metric
from torchmetrics.utilities import dim_zero_cat

from stn_stab.metrics.functional.motion_error import (
    _motion_parameter_error_compute,
    _motion_parameter_error_update,
)


class MotionParameterError(Metric):
    """Corner error and 8-parameter MSE of estimated motion, see :func:`.functional.motion_parameter_error`.

    ``update(estimated_prev_homo_cur, true_prev_homo_cur)`` takes ``(t, 3, 3)`` chunks of pixel homographies
    of ``height x width`` frames (any chunking: each pair is scored on its own). The per-pair corner errors
    are kept (``dist_reduce_fx="cat"``, for the median), the parameter MSE and the pair counts are summed;
    ``compute()`` returns the dict of the functional on all pairs seen (in float64 when the metric is).

    Args:
        height: frame height in pixels.
        width: frame width in pixels.
        kwargs: forwarded to ``torchmetrics.Metric``.

    Example:
        >>> metric = MotionParameterError(48, 64)
        >>> true = torch.eye(3).repeat(6, 1, 1)
        >>> for chunk in true.split(4):
        ...     metric.update(chunk, chunk)
        >>> metric.compute()["corner_px"]
        tensor(0.)
    """

    is_differentiable = True
    higher_is_better = False
    full_state_update = False

    def __init__(self, height: int, width: int, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        if height < 2 or width < 2:
            raise ValueError(f"height and width must be >= 2 pixels, got {height} x {width}.")
        self.height = int(height)
        self.width = int(width)
        self.add_state("corner_px", default=[], dist_reduce_fx="cat")
        self.add_state("sum_param_mse", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("num_valid", default=torch.tensor(0), dist_reduce_fx="sum")
        self.add_state("num_skipped", default=torch.tensor(0), dist_reduce_fx="sum")

    def update(self, estimated_prev_homo_cur: Tensor, true_prev_homo_cur: Tensor) -> None:
        """Score the homography pairs of a chunk."""
        corner_px, sum_param_mse, num_valid, num_skipped = _motion_parameter_error_update(
            estimated_prev_homo_cur, true_prev_homo_cur, self.height, self.width)
        self.corner_px.append(corner_px.to(self.device, torch.float64))
        self.sum_param_mse = self.sum_param_mse + sum_param_mse.to(self.sum_param_mse)
        self.num_valid = self.num_valid + num_valid.to(self.device)
        self.num_skipped = self.num_skipped + num_skipped.to(self.device)

    def compute(self) -> Dict[str, Tensor]:
        """Corner error statistics and parameter MSE of all pairs seen (NaN when none was usable)."""
        if isinstance(self.corner_px, Tensor):  # after a DDP sync the list is already concatenated
            corner_px = self.corner_px
        elif len(self.corner_px) == 0:
            corner_px = torch.zeros(0, dtype=torch.float64, device=self.device)
        else:
            corner_px = dim_zero_cat(self.corner_px)
        # Counts stay int64 even after set_dtype, which casts every state.
        out = _motion_parameter_error_compute(corner_px, self.sum_param_mse, self.num_valid.long(),
                                              self.num_skipped.long())
        return {key: value.to(self.dtype) if value.is_floating_point() else value for key, value in out.items()}
