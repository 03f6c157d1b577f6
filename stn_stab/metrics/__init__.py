"""Evaluation metrics: the thesis' full-reference framework (Ch. 3.4), Liu et al.'s no-reference ones, Stab.

Metrics work on frames (``(T, C, H, W)`` float tensors in ``[0, 1]``) and camera paths, never on the network.
Each metric has a functional form in :mod:`stn_stab.metrics.functional` and a streaming
``torchmetrics.Metric`` class here (``update`` on chunks of frames, ``compute`` at the end).
"""

from typing import Dict, Optional

from torch import Tensor

from stn_stab.metrics.functional.no_reference import (
    _masked_mean_min,
    cropping_ratio_from_homographies,
    distortion_from_homographies,
    estimate_homographies,
    interframe_transformation_fidelity,
    stability_score,
)
from stn_stab.metrics.functional.reference import (
    center_crop_to_match,
    feature_displacement,
    final_resolution,
    resolution_preservation,
    video_mse,
    video_ssim,
)
from stn_stab.metrics.functional.stab import stab as stab_criterion
from stn_stab.metrics.no_reference import (
    CroppingRatio,
    DistortionValue,
    InterframeTransformationFidelity,
    StabilityScore,
)
from stn_stab.metrics.reference import (
    FeatureDisplacement,
    FinalResolution,
    ResolutionPreservation,
    VideoMSE,
    VideoSSIM,
)
from stn_stab.metrics.stab import Stab


def evaluate_video_pair(
    stabilized: Tensor,
    ground_truth: Tensor,
    unstable: Optional[Tensor] = None,
    camera_path: Optional[Tensor] = None,
    detector: str = "auto",
    alpha: float = 0.01,
) -> Dict[str, float]:
    """Compute every metric that the given videos allow, as plain Python numbers.

    Full-reference metrics are always computed; when the stabilised and ground-truth frames differ in size,
    MSE, SSIM and the feature displacement use both videos centre-cropped to the common size
    (:func:`center_crop_to_match`), while ResPrev and the final resolution use the uncropped output.

    Keys:
        - always: ``mse``, ``ssim``, ``dx``, ``dy``, ``dx_px``, ``dy_px``, ``feature_skipped_frames``,
          ``res_prev``, ``final_resolution``;
        - with ``T >= 2``: ``itf`` (dB);
        - with ``T >= 3``: ``stability`` (min of translation and rotation), ``stability_translation``,
          ``stability_rotation``, ``stability_x``, ``stability_y``, ``stability_average``,
          ``stability_failed`` (pairs without a homography);
        - with ``unstable``: ``cropping_ratio`` (mean), ``cropping_ratio_min``, ``distortion`` (min),
          ``distortion_mean``, ``homography_failed`` (frames without an input->output homography);
        - with ``camera_path``: ``stab`` (Eq. 7.1 with ``alpha``, from ``dx``, ``dy`` and the path).

    Args:
        stabilized: ``(T, C, H, W)`` float output video in ``[0, 1]``.
        ground_truth: ``(T, C, H', W')`` float stable ground truth in ``[0, 1]``.
        unstable: optional ``(T, C, H'', W'')`` float unstable input video in ``[0, 1]``.
        camera_path: optional ``(T, P)`` (or ``(T,)``) accumulated camera path of the filtered parameters.
        detector: feature detector of the homography-based metrics: ``"sift"``, ``"orb"`` or ``"auto"``.
        alpha: proportionality constant of Stab.

    Returns:
        Dict from metric name to float (counts and the final resolution as int).
    """
    st_cropped, gt_cropped = center_crop_to_match(stabilized, ground_truth)
    displacement = feature_displacement(st_cropped, gt_cropped)
    results: Dict[str, float] = {
        "mse": float(video_mse(st_cropped, gt_cropped)),
        "ssim": float(video_ssim(st_cropped, gt_cropped)),
        "dx": float(displacement["dx"]),
        "dy": float(displacement["dy"]),
        "dx_px": float(displacement["dx_px"]),
        "dy_px": float(displacement["dy_px"]),
        "feature_skipped_frames": int(displacement["num_skipped_frames"]),
        "res_prev": float(resolution_preservation(stabilized, ground_truth)),
        "final_resolution": int(final_resolution(stabilized)),
    }
    if stabilized.shape[0] >= 2:
        results["itf"] = float(interframe_transformation_fidelity(stabilized))
    if stabilized.shape[0] >= 3:
        scores = stability_score(stabilized, detector=detector)
        results["stability"] = float(scores["stability"])
        for key in ("translation", "rotation", "average"):
            results[f"stability_{key}"] = float(scores[key])
        results["stability_x"] = float(scores["translation_x"])
        results["stability_y"] = float(scores["translation_y"])
        results["stability_failed"] = int(scores["num_failed"])
    if unstable is not None:
        out_homo_in, valid = estimate_homographies(unstable, stabilized, detector=detector)
        crop_mean, crop_min = _masked_mean_min(cropping_ratio_from_homographies(out_homo_in), valid)
        distortion_mean, distortion_min = _masked_mean_min(distortion_from_homographies(out_homo_in), valid)
        results["cropping_ratio"] = float(crop_mean)
        results["cropping_ratio_min"] = float(crop_min)
        results["distortion"] = float(distortion_min)
        results["distortion_mean"] = float(distortion_mean)
        results["homography_failed"] = int((~valid).sum())
    if camera_path is not None:
        results["stab"] = float(stab_criterion(displacement["dx"].double(), displacement["dy"].double(),
                                               camera_path.double(), alpha=alpha))
    return results


__all__ = [
    "CroppingRatio",
    "DistortionValue",
    "FeatureDisplacement",
    "FinalResolution",
    "InterframeTransformationFidelity",
    "ResolutionPreservation",
    "Stab",
    "StabilityScore",
    "VideoMSE",
    "VideoSSIM",
    "evaluate_video_pair",
]
