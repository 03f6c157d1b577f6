"""Evaluation metrics: the thesis' full-reference framework (Ch. 3.4), Liu et al.'s no-reference ones, Stab,
the error of estimated motion against the true one, and VMAF.

Metrics work on frames (``(T, C, H, W)`` float tensors in ``[0, 1]``) and camera paths, never on the network.
Each metric has a functional form in :mod:`stn_stab.metrics.functional` and a streaming
``torchmetrics.Metric`` class here (``update`` on chunks of frames, ``compute`` at the end).
"""

from typing import Dict, Optional, Tuple

from torch import Tensor

from stn_stab.metrics.functional.motion_error import motion_parameter_error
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
from stn_stab.metrics.functional.vmaf import vmaf, vmaf_available
from stn_stab.metrics.motion_error import MotionParameterError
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

#: Default proportionality constant of Stab (Eq. 7.1); see :func:`stn_stab.metrics.functional.stab`.
STAB_ALPHA = 0.01


def evaluate_video_pair(
    stabilized: Tensor,
    ground_truth: Tensor,
    unstable: Optional[Tensor] = None,
    camera_path: Optional[Tensor] = None,
    detector: str = "auto",
    alpha: float = STAB_ALPHA,
    estimated_prev_homo_cur: Optional[Tensor] = None,
    true_prev_homo_cur: Optional[Tensor] = None,
    motion_size: Optional[Tuple[int, int]] = None,
) -> Dict[str, float]:
    """Compute every metric that the given videos allow, as plain Python numbers.

    Full-reference metrics are always computed. When the stabilised and ground-truth frames differ in size,
    the ground truth is centre-cropped to the output, as the thesis does (:func:`center_crop_to_match`; an
    output larger than the ground truth along an axis is cropped to it there too for MSE, SSIM and the
    feature displacement). ResPrev compares the uncropped output with the ground truth cropped to the output
    size, and the final resolution is that of the uncropped output. VMAF works on files: see
    :func:`stn_stab.metrics.functional.vmaf`.

    Keys:
        - always: ``mse``, ``ssim``, ``dx``, ``dy``, ``dx_px``, ``dy_px``, ``feature_skipped_frames``,
          ``res_prev`` (JPEG quality 90), ``final_resolution``;
        - with ``T >= 2``: ``itf`` (dB);
        - with ``T >= 3``: ``stability`` (min of the translation and rotation scores), ``stability_mean``
          (their mean), ``stability_translation``, ``stability_rotation``, ``stability_x``, ``stability_y``,
          ``stability_failed`` (consecutive pairs without a homography);
        - with ``unstable``: ``cropping_ratio`` (mean), ``cropping_ratio_min``, ``distortion`` (min),
          ``distortion_mean``, ``homography_failed`` (frames without an input->output homography);
        - with ``camera_path``: ``stab`` (Eq. 7.1 with ``alpha``, from ``dx``, ``dy`` and the path);
        - with ``estimated_prev_homo_cur`` and ``true_prev_homo_cur``: ``motion_corner_px`` (mean),
          ``motion_corner_px_median``, ``motion_corner_px_max``, ``motion_param_mse``, ``motion_skipped``
          (see :func:`motion_parameter_error`).

    Args:
        stabilized: ``(T, C, H, W)`` float output video in ``[0, 1]``.
        ground_truth: ``(T, C, H', W')`` float stable ground truth in ``[0, 1]``.
        unstable: optional ``(T, C, H'', W'')`` float unstable input video in ``[0, 1]``.
        camera_path: optional ``(T, P)`` (or ``(T,)``) accumulated camera path of the filtered parameters.
        detector: feature detector of the homography-based metrics: ``"sift"``, ``"orb"`` or ``"auto"``.
        alpha: proportionality constant of Stab (0.01, see :func:`stn_stab.metrics.functional.stab`).
        estimated_prev_homo_cur: optional ``(N, 3, 3)`` pixel homographies a stabiliser estimated.
        true_prev_homo_cur: optional ``(N, 3, 3)`` the dataset's true homographies, same convention.
        motion_size: ``(height, width)`` of the frames the homographies act on; defaults to the size of
            ``unstable`` when given, else of ``ground_truth``.

    Returns:
        Dict from metric name to float (counts and the final resolution as int).

    Raises:
        ValueError: only one of ``estimated_prev_homo_cur`` and ``true_prev_homo_cur`` is given; and the
            errors of the metrics.
    """
    if (estimated_prev_homo_cur is None) != (true_prev_homo_cur is None):
        raise ValueError("give both estimated_prev_homo_cur and true_prev_homo_cur, or neither.")
    st_cropped, gt_cropped = center_crop_to_match(stabilized, ground_truth)
    gt_for_res_prev = center_crop_to_match(ground_truth, stabilized)[0]
    displacement = feature_displacement(st_cropped, gt_cropped)
    results: Dict[str, float] = {
        "mse": float(video_mse(st_cropped, gt_cropped)),
        "ssim": float(video_ssim(st_cropped, gt_cropped)),
        "dx": float(displacement["dx"]),
        "dy": float(displacement["dy"]),
        "dx_px": float(displacement["dx_px"]),
        "dy_px": float(displacement["dy_px"]),
        "feature_skipped_frames": int(displacement["num_skipped_frames"]),
        "res_prev": float(resolution_preservation(stabilized, gt_for_res_prev)),
        "final_resolution": int(final_resolution(stabilized)),
    }
    if stabilized.shape[0] >= 2:
        results["itf"] = float(interframe_transformation_fidelity(stabilized))
    if stabilized.shape[0] >= 3:
        scores = stability_score(stabilized, detector=detector)
        results["stability"] = float(scores["stability"])
        results["stability_mean"] = float(scores["stability_mean"])
        results["stability_translation"] = float(scores["translation"])
        results["stability_rotation"] = float(scores["rotation"])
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
    if estimated_prev_homo_cur is not None and true_prev_homo_cur is not None:
        if motion_size is None:
            sized = unstable if unstable is not None else ground_truth
            motion_size = (int(sized.shape[-2]), int(sized.shape[-1]))
        motion = motion_parameter_error(estimated_prev_homo_cur, true_prev_homo_cur, motion_size[0],
                                        motion_size[1])
        results["motion_corner_px"] = float(motion["corner_px"])
        results["motion_corner_px_median"] = float(motion["corner_px_median"])
        results["motion_corner_px_max"] = float(motion["corner_px_max"])
        results["motion_param_mse"] = float(motion["param_mse"])
        results["motion_skipped"] = int(motion["num_skipped"])
    return results


__all__ = [
    "STAB_ALPHA",
    "CroppingRatio",
    "DistortionValue",
    "FeatureDisplacement",
    "FinalResolution",
    "InterframeTransformationFidelity",
    "MotionParameterError",
    "ResolutionPreservation",
    "Stab",
    "StabilityScore",
    "VideoMSE",
    "VideoSSIM",
    "evaluate_video_pair",
    "motion_parameter_error",
    "vmaf",
    "vmaf_available",
]
