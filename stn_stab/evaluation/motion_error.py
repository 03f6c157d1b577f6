"""Accuracy of the motion estimator on a dataset clip: its ``prev_homo_cur`` against the true one.

The estimate is the one every system of ours plans from: :class:`~stn_stab.motion.estimator.MotionEstimator`
(the shipped weights, the CLI's ``--refine`` default) streamed over ``unstable.mp4`` with lag 1, exactly as
pass 1 of ``stn-stab stabilize`` does (:func:`stn_stab.streaming.estimate_stream`). It is a property of the
estimator, not of the path planner, so it is measured once per video.
"""

from typing import Dict, Iterable, Optional

import torch
from torch import Tensor

from stn_stab.metrics.functional import motion_parameter_error
from stn_stab.motion.estimator import MotionEstimator
from stn_stab.streaming import estimate_stream

__all__ = ["estimate_prev_homo_cur", "motion_error"]


@torch.no_grad()
def estimate_prev_homo_cur(batches: Iterable[Tensor], estimator: MotionEstimator) -> Tensor:
    """Frame-to-frame motion of a video given as consecutive ``(N, C, H, W)`` float batches in ``[0, 1]``.

    Returns:
        ``(T - 1, 3, 3)`` float64 pixel homographies; element ``t`` maps pixels of frame ``t + 1`` to frame
        ``t`` (non-finite or degenerate estimates replaced by the identity, as the CLI does).
    """
    motion = estimate_stream(batches, estimator, [1])
    return motion.past_homo_cur[1:, 0].double().cpu()


def motion_error(estimated: Tensor, true: Optional[Tensor], height: int, width: int) -> Optional[Dict[str, float]]:
    """Errors of ``estimated`` ``(T - 1, 3, 3)`` against ``true`` (same shape), or None when ``true`` is None.

    Returns:
        :func:`stn_stab.metrics.functional.motion_parameter_error` as floats: ``corner_px`` (mean corner error,
        pixels), ``corner_px_median``, ``corner_px_max``, ``param_mse`` (the thesis's 8 parameters, normalised
        coordinates), ``num_valid`` and ``num_skipped`` (pairs); None where no true motion is known.
    """
    if true is None:
        return None
    values = motion_parameter_error(estimated.double(), true.double(), height, width)
    return {key: (float(value) if value.is_floating_point() else int(value)) for key, value in values.items()}
