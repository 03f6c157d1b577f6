"""Still-camera detection: does the smoothed camera path stay so close to one position that the camera was
meant to stand still (a tripod, a hand held still)? Then the best target is that one position.

A low-pass filter keeps the part of the shake below its cut-off: on a still camera that is all the filter leaves
wrong. Locking the view to the path's mean removes it too, and raised SSIM on every still clip measured. On a
moving camera it would undo the intended motion, so the lock needs a path that stays still after smoothing.
The thresholds below sit between the still and the moving clips' largest deviations (docs/benchmarks.md, "Still
cameras made from the shared clips"); a still clip shaken too strongly falls back to the filter.
"""

import math

import torch
from torch import Tensor

#: largest deviation from the mean of a still camera's smoothed path: shift as a fraction of the frame's width
#: (x) and height (y), rotation in degrees, log of the scale
STILL_MAX_SHIFT = 0.0125
STILL_MAX_ANGLE_DEG = 0.5
STILL_MAX_LOG_SCALE = 0.008


def still_camera_deviation(smooth_similarity_path: Tensor, height: int, width: int) -> Tensor:
    """The largest deviation of a smoothed similarity path from its mean, per parameter.

    Args:
        smooth_similarity_path: ``(T, 4)`` ``(log scale, angle (rad), x (px), y (px))`` of frame ``t`` to frame 0
            (:func:`~stn_stab.planning.camera_path.path_from_homographies` with ``"similarity"``), smoothed.
        height: frame height in pixels.
        width: frame width in pixels.

    Returns:
        ``(4,)``: ``(|log scale|, |angle| in degrees, |x| / width, |y| / height)``, each the maximum over frames.
    """
    if smooth_similarity_path.dim() != 2 or smooth_similarity_path.shape[1] != 4:
        raise ValueError(f"smooth_similarity_path must be (T, 4), got {list(smooth_similarity_path.shape)}")
    deviation = (smooth_similarity_path - smooth_similarity_path.mean(dim=0, keepdim=True)).abs().amax(dim=0)
    scale = torch.tensor([1.0, 180.0 / math.pi, 1.0 / width, 1.0 / height], dtype=deviation.dtype,
                         device=deviation.device)
    return deviation * scale


def is_still_camera(smooth_similarity_path: Tensor, height: int, width: int, max_shift: float = STILL_MAX_SHIFT,
                    max_angle_deg: float = STILL_MAX_ANGLE_DEG, max_log_scale: float = STILL_MAX_LOG_SCALE) -> Tensor:
    """Whether every deviation of :func:`still_camera_deviation` is within its threshold.

    Returns a 0-dim bool tensor, not a Python bool, so that a ``torch.export`` graph keeps the choice in the
    data (``torch.where``) instead of fixing it at export time.

    Args:
        smooth_similarity_path: ``(T, 4)`` smoothed similarity path, as :func:`still_camera_deviation`.
        height: frame height in pixels.
        width: frame width in pixels.
        max_shift: largest x / y deviation, as a fraction of the frame's width / height.
        max_angle_deg: largest rotation deviation in degrees.
        max_log_scale: largest deviation of the log scale.
    """
    deviation = still_camera_deviation(smooth_similarity_path, height, width)
    limits = torch.tensor([max_log_scale, max_angle_deg, max_shift, max_shift], dtype=deviation.dtype,
                          device=deviation.device)
    return (deviation <= limits).all()
