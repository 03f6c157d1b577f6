"""Every metric of the evaluation for one output video against its dataset clip, as plain numbers.

The definitions are those of :mod:`stn_stab.metrics` (docs/evaluation.md); this module only decides which
frames each metric sees:

* full reference (MSE, SSIM, feature displacement dx / dy): the output and the ground truth centre-cropped to
  their common size (:func:`stn_stab.metrics.functional.center_crop_to_match`): an output smaller than the
  ground truth (a border crop) is compared with the matching centre of the ground truth;
* ResPrev and the final resolution: the uncropped output;
* stability score, Stab and ITF: the output alone. Stab (Eq. 7.1) uses the output's own camera path
  (translation x, y and rotation accumulated from its consecutive-frame homographies, the path the stability
  score scores), so every method, ours or not, is judged by the same measured path;
* cropping ratio and distortion: the input -> output homography of each frame.

A value that cannot be computed (no feature track, no homography fit, a video too short, two identical
consecutive frames for ITF) is ``None``, never a made-up number.
"""

import math
from typing import Callable, Dict, NamedTuple, Optional

import torch
from torch import Tensor

from stn_stab.metrics.functional import (
    camera_path_from_homographies,
    center_crop_to_match,
    cropping_ratio_from_homographies,
    distortion_from_homographies,
    estimate_consecutive_homographies,
    estimate_homographies,
    feature_displacement,
    final_resolution,
    interframe_transformation_fidelity,
    stab,
    stability_score_from_path,
    video_mse_per_frame,
    video_ssim_per_frame,
)

__all__ = ["METRICS", "MetricInfo", "score_video"]


class MetricInfo(NamedTuple):
    """How a metric is reported: column label, which direction is better, one-line meaning."""

    label: str
    better: str  # "higher", "lower" or "" (neither: a size)
    meaning: str


#: every metric key of a result row, in report order
METRICS: Dict[str, MetricInfo] = {
    "mse": MetricInfo("MSE", "lower", "mean squared error vs the ground truth (Eq. 3.1)"),
    "ssim": MetricInfo("SSIM", "higher", "structural similarity vs the ground truth (Eq. 3.2)"),
    "dx": MetricInfo("D_f(x)", "lower", "feature displacement vs the ground truth, fraction of the width (Eq. 3.3)"),
    "dy": MetricInfo("D_f(y)", "lower", "feature displacement vs the ground truth, fraction of the height "
                                        "(Eq. 3.4)"),
    "res_prev": MetricInfo("ResPrev", "higher", "JPEG bytes per pixel of the output over the ground truth's "
                                                "(Eq. 3.5)"),
    "final_resolution": MetricInfo("final res. (px)", "higher", "width x height of the output (Eq. 3.6)"),
    "stab": MetricInfo("Stab", "lower", "D_f(x) + D_f(y) + 0.01 / En_low of the output's path (Eq. 7.1)"),
    "cropping_ratio": MetricInfo("cropping", "higher", "1 / scale of the input -> output homography, mean "
                                                       "over frames"),
    "distortion": MetricInfo("distortion", "higher", "singular-value ratio of that homography, worst frame"),
    "stability": MetricInfo("stability (min)", "higher", "low-frequency energy share of the output path, min "
                                                         "of translation and rotation"),
    "stability_mean": MetricInfo("stability (mean)", "higher", "the same, mean of translation and rotation"),
    "itf": MetricInfo("ITF (dB)", "higher", "mean PSNR between consecutive output frames"),
    "vmaf": MetricInfo("VMAF", "higher", "FFmpeg libvmaf vs the ground truth (null when unavailable)"),
}


CHUNK = 16  # frames per SSIM / MSE call: SSIM's Gaussian statistics take ~10 copies of what they are given


def _chunked_mean(per_frame: Callable[[Tensor, Tensor], Tensor], a: Tensor, b: Tensor) -> Tensor:
    """The mean over frames of a per-frame metric, computed ``CHUNK`` frames at a time (bounded memory)."""
    return torch.cat([per_frame(a[s:s + CHUNK], b[s:s + CHUNK]) for s in range(0, a.shape[0], CHUNK)]).mean()


def _number(value: object) -> Optional[float]:
    """A finite float, else None (JSON has no NaN / inf)."""
    number = float(value)  # type: ignore[arg-type]
    return number if math.isfinite(number) else None


@torch.no_grad()
def score_video(output: Tensor, ground_truth: Tensor, unstable: Tensor, detector: str = "auto",
                alpha: float = 0.01) -> Dict[str, Optional[float]]:
    """All frame-based metrics of one output (every key of :data:`METRICS` except ``res_prev`` and ``vmaf``,
    which :mod:`stn_stab.evaluation.runner` adds, plus the diagnostics below).

    Args:
        output: ``(T, 3, h, w)`` float output video in ``[0, 1]``.
        ground_truth: ``(T, 3, H, W)`` float stable frames in ``[0, 1]`` (the dataset's GT.mp4), ``h <= H`` and
            ``w <= W`` for the full-reference metrics to compare like with like.
        unstable: ``(T, 3, H, W)`` float input frames (unstable.mp4).
        detector: feature detector of the homography fits: ``"sift"``, ``"orb"`` or ``"auto"``.
        alpha: Stab's proportionality constant.

    Returns:
        Dict of floats (``None`` where not computable); diagnostics: ``stability_translation``,
        ``stability_rotation``, ``dx_px``, ``dy_px``, ``cropping_ratio_min``, ``distortion_mean``,
        ``feature_skipped_frames``, ``homography_failed``, ``path_failed`` (counts), ``frames``.

    Raises:
        ValueError: the three videos differ in frame count, or have fewer than 3 frames.
    """
    num = output.shape[0]
    if ground_truth.shape[0] != num or unstable.shape[0] != num:
        raise ValueError(f"output, ground truth and input must have as many frames, got {num}, "
                         f"{ground_truth.shape[0]}, {unstable.shape[0]}")
    if num < 3:
        raise ValueError(f"the metrics need at least 3 frames, got {num}")
    out_c, gt_c = center_crop_to_match(output, ground_truth)
    displacement = feature_displacement(out_c, gt_c)
    scores: Dict[str, Optional[float]] = {
        "frames": num,
        "mse": _number(_chunked_mean(video_mse_per_frame, out_c, gt_c)),
        "ssim": _number(_chunked_mean(video_ssim_per_frame, out_c, gt_c)),
        "dx": _number(displacement["dx"]),
        "dy": _number(displacement["dy"]),
        "dx_px": _number(displacement["dx_px"]),
        "dy_px": _number(displacement["dy_px"]),
        "feature_skipped_frames": int(displacement["num_skipped_frames"]),
        "final_resolution": int(final_resolution(output)),
    }
    next_homo_cur, path_valid = estimate_consecutive_homographies(output, detector)
    path = camera_path_from_homographies(next_homo_cur)
    stability = stability_score_from_path(path)
    scores["stability"] = _number(stability["stability"])
    scores["stability_mean"] = _number(stability["stability_mean"])
    scores["stability_translation"] = _number(stability["translation"])
    scores["stability_rotation"] = _number(stability["rotation"])
    scores["path_failed"] = int((~path_valid).sum())
    if scores["dx"] is None or scores["dy"] is None:
        scores["stab"] = None
    else:
        scores["stab"] = _number(stab(displacement["dx"].double(), displacement["dy"].double(), path, alpha=alpha))
    out_homo_in, valid = estimate_homographies(unstable, output, detector)
    cropping = cropping_ratio_from_homographies(out_homo_in)[valid]
    distortion = distortion_from_homographies(out_homo_in)[valid]
    scores["cropping_ratio"] = _number(cropping.mean()) if cropping.numel() else None
    scores["cropping_ratio_min"] = _number(cropping.min()) if cropping.numel() else None
    scores["distortion"] = _number(distortion.min()) if distortion.numel() else None
    scores["distortion_mean"] = _number(distortion.mean()) if distortion.numel() else None
    scores["homography_failed"] = int((~valid).sum())
    scores["itf"] = _number(interframe_transformation_fidelity(output))
    return scores
