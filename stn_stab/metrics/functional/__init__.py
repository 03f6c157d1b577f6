"""Functional forms of the evaluation metrics (frames, camera paths or files in, values out)."""

from stn_stab.metrics.functional.motion_error import motion_parameter_error
from stn_stab.metrics.functional.no_reference import (
    camera_path_from_homographies,
    cropping_ratio,
    cropping_ratio_from_homographies,
    distortion_from_homographies,
    distortion_value,
    estimate_consecutive_homographies,
    estimate_homographies,
    interframe_psnr,
    interframe_transformation_fidelity,
    stability_score,
    stability_score_from_path,
)
from stn_stab.metrics.functional.reference import (
    center_crop_to_match,
    feature_displacement,
    final_resolution,
    resolution_preservation,
    video_mse,
    video_mse_per_frame,
    video_ssim,
    video_ssim_per_frame,
)
from stn_stab.metrics.functional.stab import low_frequency_energy_ratio, stab
from stn_stab.metrics.functional.vmaf import find_vmaf_ffmpeg, vmaf, vmaf_available

__all__ = [
    "camera_path_from_homographies",
    "center_crop_to_match",
    "cropping_ratio",
    "cropping_ratio_from_homographies",
    "distortion_from_homographies",
    "distortion_value",
    "estimate_consecutive_homographies",
    "estimate_homographies",
    "feature_displacement",
    "final_resolution",
    "find_vmaf_ffmpeg",
    "interframe_psnr",
    "interframe_transformation_fidelity",
    "low_frequency_energy_ratio",
    "motion_parameter_error",
    "resolution_preservation",
    "stab",
    "stability_score",
    "stability_score_from_path",
    "video_mse",
    "video_mse_per_frame",
    "video_ssim",
    "video_ssim_per_frame",
    "vmaf",
    "vmaf_available",
]
