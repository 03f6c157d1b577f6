"""Still-camera detection: does the smoothed camera path stay so close to one position that the camera was
meant to stand still (a tripod, a hand held still)? Then the best target is that one position.

A low-pass filter keeps the part of the shake below its cut-off: on a still camera that is all the filter leaves
wrong. Locking the view to the path's mean removes it too. Measured in memory (shipped estimator, our
end handling, homography-filter) on still cameras shaken as Algorithm 1 does: SSIM 0.797 -> 0.844 (procedural),
0.941 -> 0.984 and 0.882 -> 0.941 (a bikes and a carphone frame repeated). On a moving camera it would undo the
intended motion (carphone: 0.820 -> 0.736), so the lock needs a path that stays still after smoothing.

Largest deviation of the smoothed similarity path from its mean (x, y as % of width / height, angle, scale), on
the 5-clip dataset of docs/benchmarks.md, the two still clips made from the shared clips, and 12 more procedural
clips (`make-dataset --procedural 6`: seed 5 with the default shake; seed 6 with +-2 deg, 5 % shift):

| clip | x | y | angle | scale | locked |
|:---|---:|---:|---:|---:|:---|
| procedural still | 0.24 % | 0.40 % | 0.15 deg | 0.24 % | yes |
| bikes frame, still | 0.54 % | 0.73 % | 0.19 deg | 0.47 % | yes |
| carphone frame, still | 0.54 % | 0.49 % | 0.16 deg | 0.29 % | yes |
| procedural still, seed 5 (2 clips) | 1.01, 0.69 % | 0.47, 0.90 % | 0.08, 0.19 deg | 0.18, 0.31 % | yes |
| procedural still, strong shake (2 clips) | 0.71, 0.77 % | 0.95, 0.68 % | 0.69, 0.44 deg | 0.24, 0.25 % | no, yes |
| carphone (hand-held, car) | 1.53 % | 0.69 % | 0.66 deg | 1.50 % | no |
| bikes (follows riders) | 3.53 % | 5.55 % | 3.68 deg | 5.86 % | no |
| procedural pans (10 clips) | >= 4 % in x or y | | | | no |

A clip is still only when all four deviations are within the thresholds below. Carphone, the moving clip closest
to still, is outside three of them. The strongly shaken still clip that is not locked falls back to the filter,
which is what it got before the lock existed.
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
