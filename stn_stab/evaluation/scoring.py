"""Every metric of the evaluation for one output video against its dataset clip, as plain numbers.

:func:`score_files` is what the evaluation runs: it decodes the output, ``GT.mp4`` and ``unstable.mp4``
together, a chunk of frames at a time (uint8, never the whole video), and feeds each chunk to the streaming
metric classes of :mod:`stn_stab.metrics`; the feature-based metrics work at a working resolution
(:class:`ScoringOptions`), and what only depends on the clip comes from its :class:`ClipReference` (computed
once per clip). :func:`score_video` is the same on whole float tensors at full resolution, the direct use of
the functional metrics, kept as the reference the streaming scores are tested against.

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

ResPrev compares the uncropped output with the uncropped ground truth (bytes per pixel of each).

A value that cannot be computed (no feature track, no homography fit, a video too short, two identical
consecutive frames for ITF) is ``None``, never a made-up number.
"""

import math
from typing import Callable, Dict, Iterator, List, NamedTuple, Optional, Tuple

import numpy as np
import torch
from torch import Tensor

from stn_stab.evaluation.clip_reference import ClipReference, ScoringOptions, release_free_memory, rgb_frames
from stn_stab.metrics import (
    CroppingRatio,
    DistortionValue,
    FeatureDisplacement,
    FinalResolution,
    InterframeTransformationFidelity,
    ResolutionPreservation,
    Stab,
    StabilityScore,
    VideoMSE,
    VideoSSIM,
)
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
from stn_stab.metrics.functional._features import (
    gray_from_rgb_uint8,
    jpeg_num_bytes_rgb_uint8,
    resize_matrix,
    working_shape,
)
from stn_stab.metrics.functional.no_reference import DescribedFrame, accumulate_camera_path, describe_output_as_input
from stn_stab.metrics.functional.reference import displacement_of_gray_pair, feature_displacement_statistics

__all__ = ["METRICS", "MetricInfo", "ScoringOptions", "score_files", "score_video"]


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


def _crop_box(size: Tuple[int, int], other: Tuple[int, int]) -> Tuple[slice, slice]:
    """Rows and columns of a ``size`` frame that :func:`center_crop_to_match` keeps against ``other``."""
    height, width = min(size[0], other[0]), min(size[1], other[1])
    top, left = (size[0] - height) // 2, (size[1] - width) // 2
    return slice(top, top + height), slice(left, left + width)


class _Chunks:
    """The three videos' chunks side by side, the output's possibly shorter or longer than the clip's."""

    def __init__(self, output: Iterator[List[np.ndarray]], ground_truth: Iterator[List[np.ndarray]],
                 unstable: Iterator[List[np.ndarray]], names: Tuple[str, str, str]) -> None:
        self.output, self.ground_truth, self.unstable, self.names = output, ground_truth, unstable, names
        self.frames_out = 0

    def __iter__(self) -> Iterator[Tuple[List[np.ndarray], List[np.ndarray], List[np.ndarray]]]:
        for out_chunk in self.output:
            self.frames_out += len(out_chunk)
            gt_chunk, un_chunk = next(self.ground_truth, None), next(self.unstable, None)
            if gt_chunk is None:  # the output is longer than the clip: count its frames, score none of them
                self.frames_out += sum(len(chunk) for chunk in self.output)
                return
            if un_chunk is None or len(un_chunk) != len(gt_chunk):
                raise ValueError(f"{self.names[1]} and {self.names[2]} differ in frame count")
            num = min(len(out_chunk), len(gt_chunk))
            yield out_chunk[:num], gt_chunk[:num], un_chunk[:num]
            if num < len(gt_chunk):  # the output ended
                return


@torch.no_grad()
def score_files(output_path: str, ground_truth_path: str, unstable_path: str,
                options: ScoringOptions = ScoringOptions(), reference: Optional[ClipReference] = None,
                progress: Optional[Callable[[int], None]] = None) -> Dict[str, Optional[float]]:
    """Every frame-based metric of one output file, streamed: the keys of :func:`score_video` plus ``res_prev``
    and ``frames_out`` (every key of :data:`METRICS` but ``vmaf``).

    The three videos are decoded together, ``options.chunk_frames`` frames at a time, as uint8 arrays; frame
    ``i`` of the output is scored against frame ``i`` of the clip, over the first ``min(T_out, T)`` frames (the
    output's own frame count is ``frames_out``). Per frame, each metric class gets its share of the chunk:

    * MSE, SSIM (full resolution, the centre crop of :func:`center_crop_to_match`): ``update_decoded``;
    * D_f(x) / D_f(y) and Stab's displacement: tracked once per frame at the working resolution
      (:func:`~stn_stab.metrics.functional.reference.displacement_of_gray_pair`), the statistics fed to both
      :class:`FeatureDisplacement` and :class:`Stab`;
    * the stability score and Stab's path: the consecutive fits of the output (in its full-frame pixels) go to
      :class:`StabilityScore`, and the path rows they add
      (:func:`~stn_stab.metrics.functional.no_reference.accumulate_camera_path`) to :class:`Stab`;
    * cropping ratio and distortion: one input -> output fit per frame (the input's features from
      ``reference`` when given) for both. At a working resolution each output frame is described once, at the
      input's working shape (the reference code brings outputs to the input's size), for both kinds of fit;
      at full resolution at its own size and at the input's, as :func:`score_video` does;
    * ResPrev: the output's JPEG bytes per pixel against the ground truth's (from ``reference`` when given);
    * ITF and the final resolution: the output alone.

    Only these per-frame features, fits and running sums are kept, never frames beyond the current chunk (and
    the previous output frame of ITF).

    Args:
        output_path: the output video.
        ground_truth_path: the clip's ``GT.mp4``.
        unstable_path: the clip's ``unstable.mp4`` (the input).
        options: working resolution, detector, chunk size, ... (:class:`ScoringOptions`).
        reference: the clip's precomputed ground-truth / input quantities
            (:func:`~stn_stab.evaluation.clip_reference.prepare_clip_reference` with the same ``options``);
            ``None`` computes them on the way.
        progress: called with the number of frames of each chunk scored.

    Returns:
        Dict of floats (``None`` where not computable), as :func:`score_video`, plus ``res_prev`` and
        ``frames_out``.

    Raises:
        ValueError: fewer than 3 frames to score, ``GT.mp4`` and ``unstable.mp4`` differ in frame count, or
            ``reference`` was made with other settings.
    """
    if reference is not None and reference.settings != options.cache_settings():
        raise ValueError("the clip reference was computed with other scoring options")
    features = options.features()
    working = options.working_size
    mse, ssim, itf = VideoMSE(), VideoSSIM(), InterframeTransformationFidelity()
    displacement, res_prev, final = FeatureDisplacement(working_size=working), ResolutionPreservation(
        options.jpeg_quality), FinalResolution()
    stab_metric = Stab(alpha=options.alpha, working_size=working)
    stability = StabilityScore(detector=options.detector, working_size=working,
                               ransac_reproj_threshold=options.ransac_reproj_threshold)
    cropping = CroppingRatio(options.detector, options.ransac_reproj_threshold, working)
    distortion = DistortionValue(options.detector, options.ransac_reproj_threshold, working)
    chunks = _Chunks(rgb_frames(output_path, options), rgb_frames(ground_truth_path, options),
                     rgb_frames(unstable_path, options), (output_path, ground_truth_path, unstable_path))
    index = 0
    previous: Optional[DescribedFrame] = None
    t_homo_0 = torch.eye(3, dtype=torch.float64)
    for out_chunk, gt_chunk, un_chunk in chunks:
        out_size, in_size = out_chunk[0].shape[:2], gt_chunk[0].shape[:2]
        out_rows, out_cols = _crop_box(out_size, in_size)
        gt_rows, gt_cols = _crop_box(in_size, out_size)
        in_small = working_shape(un_chunk[0].shape[0], un_chunk[0].shape[1], working)
        in_full = tuple(un_chunk[0].shape[:2])
        # at full resolution the output is described at its own size and, resized to the input's, again (as the
        # reference code); at a working resolution once, at the input's working shape
        one_description = working is not None or tuple(out_size) == in_full
        in_map = resize_matrix(in_full[0], in_full[1], in_small[0], in_small[1])
        out_crops = [frame[out_rows, out_cols] for frame in out_chunk]
        gt_crops = [frame[gt_rows, gt_cols] for frame in gt_chunk]
        mse.update_decoded(out_crops, gt_crops)
        ssim.update_decoded(out_crops, gt_crops)
        itf.update_decoded(out_chunk)
        # the final resolution only reads the shape: a float video of that shape taking no memory
        final.update(torch.zeros((1, 1, 1, 1)).expand(len(out_chunk), 1, out_size[0], out_size[1]))
        per_frame: List[Optional[Tuple[float, float]]] = []
        steps = np.tile(np.eye(3), (len(out_chunk), 1, 1))
        steps_valid = np.zeros(len(out_chunk), dtype=bool)
        out_homo_in = np.tile(np.eye(3), (len(out_chunk), 1, 1))
        fit_valid = np.zeros(len(out_chunk), dtype=bool)
        st_bpp, gt_bpp = [], []
        for k, (out_frame, gt_frame, un_frame) in enumerate(zip(out_chunk, gt_chunk, un_chunk, strict=True)):
            out_gray, gt_gray = gray_from_rgb_uint8(out_frame), gray_from_rgb_uint8(gt_frame)
            per_frame.append(displacement_of_gray_pair(
                np.ascontiguousarray(out_gray[out_rows, out_cols]), np.ascontiguousarray(gt_gray[gt_rows, gt_cols]),
                working))
            if one_description:
                # one description per output frame, at the input's working shape, for both the consecutive fits
                # (mapped back to the output's pixels) and the fit against the input (to the input's pixels)
                described = features.describe(out_gray, in_small)
                out_as_in = DescribedFrame(described.points, described.descriptors, in_map)
            else:
                described = features.describe(out_gray)
                out_as_in = describe_output_as_input(features, out_gray, tuple(un_frame.shape[:2]), in_small)
            if previous is not None:
                step = features.fit(previous, described)
                if step is not None:
                    steps[k], steps_valid[k] = step, True
            previous = described
            if reference is not None:
                un_described = reference.unstable_features(index + k)
                gt_bpp.append(float(reference.gt_bytes_per_pixel[index + k]))
            else:
                un_described = features.describe(gray_from_rgb_uint8(un_frame))
                gt_bpp.append(jpeg_num_bytes_rgb_uint8(gt_frame, options.jpeg_quality) / (in_size[0] * in_size[1]))
            fitted = features.fit(un_described, out_as_in)
            if fitted is not None:
                out_homo_in[k], fit_valid[k] = fitted, True
            st_bpp.append(jpeg_num_bytes_rgb_uint8(out_frame, options.jpeg_quality) / (out_size[0] * out_size[1]))
        # the first frame of the video has no step before it
        first = index == 0
        step_tensor = torch.from_numpy(steps[1:] if first else steps)
        step_valid = torch.from_numpy(steps_valid[1:] if first else steps_valid)
        if step_tensor.shape[0] or first:
            stability.update_from_homographies(step_tensor, step_valid)
            rows, t_homo_0 = accumulate_camera_path(step_tensor, t_homo_0, first=first)
        else:
            rows = None
        stats = feature_displacement_statistics(per_frame, out_crops[0].shape[0], out_crops[0].shape[1])
        displacement.update_from_statistics(stats)
        stab_metric.update_from_statistics(stats, rows)
        homographies, valid = torch.from_numpy(out_homo_in), torch.from_numpy(fit_valid)
        cropping.update_from_homographies(homographies, valid)
        distortion.update_from_homographies(homographies, valid)
        res_prev.update_from_sizes(torch.tensor(st_bpp, dtype=torch.float64), torch.tensor(gt_bpp, dtype=torch.float64))
        index += len(out_chunk)
        release_free_memory()
        if progress is not None:
            progress(len(out_chunk))
    if index < 3:
        raise ValueError(f"the metrics need at least 3 frames, got {index}")
    if reference is not None and index > reference.num_frames:
        raise ValueError(f"{ground_truth_path}: more frames than its clip reference has")
    shifted = displacement.compute()
    stability_scores = stability.compute()
    crop_values, distortion_values = cropping.compute(), distortion.compute()
    scores: Dict[str, Optional[float]] = {
        "frames": index,
        "mse": _number(mse.compute()),
        "ssim": _number(ssim.compute()),
        "dx": _number(shifted["dx"]),
        "dy": _number(shifted["dy"]),
        "dx_px": _number(shifted["dx_px"]),
        "dy_px": _number(shifted["dy_px"]),
        "feature_skipped_frames": int(shifted["num_skipped_frames"]),
        "final_resolution": int(final.compute()),
        "stability": _number(stability_scores["stability"]),
        "stability_mean": _number(stability_scores["stability_mean"]),
        "stability_translation": _number(stability_scores["translation"]),
        "stability_rotation": _number(stability_scores["rotation"]),
        "path_failed": int(stability_scores["num_failed"]),
        "stab": None if _number(shifted["dx"]) is None or _number(shifted["dy"]) is None
        else _number(stab_metric.compute()),
        "cropping_ratio": _number(crop_values["cropping_ratio"]),
        "cropping_ratio_min": _number(crop_values["cropping_ratio_min"]),
        "distortion": _number(distortion_values["distortion"]),
        "distortion_mean": _number(distortion_values["distortion_mean"]),
        "homography_failed": int(crop_values["num_failed"]),
        "itf": _number(itf.compute()),
        "res_prev": _number(res_prev.compute()),
        "frames_out": chunks.frames_out,
    }
    return scores
