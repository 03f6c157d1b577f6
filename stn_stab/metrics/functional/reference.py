"""Full-reference metrics of the thesis' evaluation framework (Ch. 3.4, Eq. 3.1-3.6), functional form.

Every metric compares a stabilised video ``S_st`` with its ground truth ``S_gt``, both ``(T, C, H, W)``
float tensors in ``[0, 1]`` (``C == 3`` RGB, or ``C == 1`` grey), frame ``i`` of one against frame ``i`` of
the other.
MSE, SSIM and the feature displacement need frames of the same size; when they differ the caller first crops
both videos with :func:`center_crop_to_match`. Each metric is split torchmetrics-style into an ``_update``
function giving additive per-video statistics and a ``_compute`` function turning them into the value, so
that the classes in :mod:`stn_stab.metrics.reference` can stream a video chunk by chunk.
"""

from typing import Dict, List, Optional, Tuple

import cv2
import numpy as np
import torch
from torch import Tensor
from torchmetrics.functional.image import structural_similarity_index_measure
from torchmetrics.functional.regression import mean_squared_error

from stn_stab.metrics.functional._features import (
    JPEG_QUALITY,
    check_jpeg_quality,
    check_same_length,
    check_video,
    check_working_size,
    jpeg_num_bytes,
    resize_gray,
    to_gray_uint8,
    track_features,
    working_shape,
)


def center_crop_to_match(a: Tensor, b: Tensor) -> Tuple[Tensor, Tensor]:
    """Crop two image tensors to their common size, keeping the centre of each.

    The output height is ``min(H_a, H_b)`` and width ``min(W_a, W_b)``; when the removed margin is odd the
    extra row/column is taken from the bottom/right.

    Args:
        a: ``(..., H_a, W_a)`` tensor, e.g. a ``(T, C, H, W)`` video.
        b: ``(..., H_b, W_b)`` tensor.

    Returns:
        ``(a_cropped, b_cropped)``, views of shape ``(..., H, W)``.

    Raises:
        TypeError: an input is not a tensor.
        ValueError: an input has fewer than 2 dimensions.
    """
    if not isinstance(a, Tensor) or not isinstance(b, Tensor):
        raise TypeError("center_crop_to_match expects two torch.Tensor inputs.")
    if a.dim() < 2 or b.dim() < 2:
        raise ValueError(f"inputs must have shape (..., H, W), got {list(a.shape)} and {list(b.shape)}.")
    height = min(a.shape[-2], b.shape[-2])
    width = min(a.shape[-1], b.shape[-1])
    top_a = (a.shape[-2] - height) // 2
    left_a = (a.shape[-1] - width) // 2
    top_b = (b.shape[-2] - height) // 2
    left_b = (b.shape[-1] - width) // 2
    return (a[..., top_a:top_a + height, left_a:left_a + width],
            b[..., top_b:top_b + height, left_b:left_b + width])


def _check_pair(stabilized: Tensor, ground_truth: Tensor, same_size: bool = True) -> None:
    check_video(stabilized, "stabilized")
    check_video(ground_truth, "ground_truth")
    if same_size and stabilized.shape != ground_truth.shape:
        raise ValueError(f"stabilized and ground_truth must have the same shape (T, C, H, W), got "
                         f"{tuple(stabilized.shape)} and {tuple(ground_truth.shape)}; crop them first with "
                         "center_crop_to_match.")
    check_same_length(stabilized, ground_truth, "stabilized", "ground_truth")
    if stabilized.shape[1] != ground_truth.shape[1]:
        raise ValueError(f"stabilized and ground_truth must have the same number of channels, got "
                         f"{stabilized.shape[1]} and {ground_truth.shape[1]}.")


def video_mse_per_frame(stabilized: Tensor, ground_truth: Tensor) -> Tensor:
    """Per-frame mean squared error ``MSE_i(F_st_i, F_gt_i)`` of Eq. 3.1.

    Args:
        stabilized: ``(T, C, H, W)`` float video in ``[0, 1]``.
        ground_truth: ``(T, C, H, W)`` float video in ``[0, 1]``.

    Returns:
        ``(T,)`` tensor, the MSE over channels and pixels of each frame pair (differentiable).
    """
    _check_pair(stabilized, ground_truth)
    num_frames = stabilized.shape[0]
    # One torchmetrics "output" per frame: columns are frames, rows are the C*H*W values.
    per_frame = mean_squared_error(stabilized.reshape(num_frames, -1).t(),
                                   ground_truth.reshape(num_frames, -1).t(), num_outputs=num_frames)
    return per_frame.reshape(num_frames)


def video_mse(stabilized: Tensor, ground_truth: Tensor) -> Tensor:
    """Mean squared error of a video, Eq. 3.1: ``MSE = 1/n sum_i MSE_i(F_st_i, F_gt_i)``.

    Args:
        stabilized: ``(T, C, H, W)`` float video in ``[0, 1]``.
        ground_truth: ``(T, C, H, W)`` float video in ``[0, 1]``.

    Returns:
        Scalar tensor, the mean of the per-frame MSE (differentiable). 0 for identical videos.

    Example:
        >>> video = torch.rand(4, 3, 32, 32)
        >>> video_mse(video, video)
        tensor(0.)
    """
    return video_mse_per_frame(stabilized, ground_truth).mean()


def video_ssim_per_frame(
    stabilized: Tensor, ground_truth: Tensor, sigma: float = 1.5, k1: float = 0.01, k2: float = 0.03
) -> Tensor:
    """Per-frame structural similarity ``SSIM_i(F_st_i, F_gt_i)`` of Eq. 3.2.

    Uses ``torchmetrics.functional.structural_similarity_index_measure`` with ``data_range=1.0`` on all
    channels (RGB SSIM is the mean over channels) and its default Gaussian window: ``sigma=1.5``, from which
    torchmetrics derives an 11x11 kernel (``2 * int(3.5 * sigma + 0.5) + 1``), as in Wang et al. (2004) and
    ``skimage.metrics.structural_similarity(gaussian_weights=True, use_sample_covariance=False)``. The mean
    runs over the whole frame, the windows at the border seeing the frame mirrored (``reflect`` padding);
    skimage drops that ``(kernel - 1) / 2`` pixel border instead, which shifts values by ~1e-3.

    Args:
        stabilized: ``(T, C, H, W)`` float video in ``[0, 1]``, ``H, W >= 11``.
        ground_truth: ``(T, C, H, W)`` float video in ``[0, 1]``.
        sigma: standard deviation of the Gaussian window in pixels.
        k1: SSIM luminance stabilising constant.
        k2: SSIM contrast stabilising constant.

    Returns:
        ``(T,)`` tensor of per-frame SSIM in ``[-1, 1]`` (differentiable).
    """
    _check_pair(stabilized, ground_truth)
    return structural_similarity_index_measure(stabilized, ground_truth, gaussian_kernel=True, sigma=sigma,
                                               reduction="none", data_range=1.0, k1=k1, k2=k2)


def video_ssim(
    stabilized: Tensor, ground_truth: Tensor, sigma: float = 1.5, k1: float = 0.01, k2: float = 0.03
) -> Tensor:
    """Structural similarity of a video, Eq. 3.2: ``SSIM = 1/n sum_i SSIM_i(F_st_i, F_gt_i)``.

    See :func:`video_ssim_per_frame` for the window (Gaussian, sigma 1.5, 11x11) and data range (1.0).

    Args:
        stabilized: ``(T, C, H, W)`` float video in ``[0, 1]``.
        ground_truth: ``(T, C, H, W)`` float video in ``[0, 1]``.
        sigma: standard deviation of the Gaussian window in pixels.
        k1: SSIM luminance stabilising constant.
        k2: SSIM contrast stabilising constant.

    Returns:
        Scalar tensor, the mean per-frame SSIM (differentiable). 1 for identical videos.
    """
    return video_ssim_per_frame(stabilized, ground_truth, sigma=sigma, k1=k1, k2=k2).mean()


def mse_of_uint8_pair(stabilized: np.ndarray, ground_truth: np.ndarray) -> float:
    """MSE of ``frame / 255`` of two ``(H, W, C)`` uint8 frames (:func:`video_mse_per_frame` of one pair),
    from the exact sum of squared byte differences (``cv2.norm``, ``NORM_L2SQR``)."""
    if stabilized.shape != ground_truth.shape or stabilized.dtype != np.uint8 or ground_truth.dtype != np.uint8:
        raise ValueError(f"expected two uint8 frames of one shape, got {stabilized.shape} {stabilized.dtype} and "
                         f"{ground_truth.shape} {ground_truth.dtype}.")
    squared = cv2.norm(np.ascontiguousarray(stabilized), np.ascontiguousarray(ground_truth), cv2.NORM_L2SQR)
    return float(squared) / (stabilized.size * 255.0 * 255.0)


def _ssim_window(sigma: float) -> np.ndarray:
    """The 1-D Gaussian of torchmetrics' SSIM window (``2 * int(3.5 * sigma + 0.5) + 1`` taps, sum 1)."""
    size = 2 * int(3.5 * sigma + 0.5) + 1
    dist = np.arange((1 - size) / 2, (1 + size) / 2, 1.0, dtype=np.float32)
    gauss = np.exp(-((dist / np.float32(sigma)) ** 2) / 2).astype(np.float32)
    return gauss / gauss.sum()


def ssim_of_uint8_pair(
    stabilized: np.ndarray, ground_truth: np.ndarray, sigma: float = 1.5, k1: float = 0.01, k2: float = 0.03
) -> float:
    """SSIM of one frame pair given as ``(H, W, C)`` (or ``(H, W)``) uint8 arrays: :func:`video_ssim_per_frame` of
    ``frame / 255``, computed with OpenCV.

    The same formula, window and borders as torchmetrics' (Gaussian ``sigma``, data range 1, statistics
    clamped at 0, the frame mirrored at the border without repeating the edge, the mean over every pixel
    and channel), but the 2-D Gaussian is applied as two 1-D passes (``cv2.sepFilter2D``, the window is
    separable) instead of one 121-tap convolution, several times faster on a CPU. Values agree with
    :func:`video_ssim_per_frame` to float32 round-off (tests: within 1e-5). Not differentiable.
    """
    if stabilized.shape != ground_truth.shape or stabilized.dtype != np.uint8 or ground_truth.dtype != np.uint8:
        raise ValueError(f"expected two uint8 frames of one shape, got {stabilized.shape} {stabilized.dtype} and "
                         f"{ground_truth.shape} {ground_truth.dtype}.")
    window = _ssim_window(sigma)
    c1, c2 = k1 ** 2, k2 ** 2

    def blur(image: np.ndarray) -> np.ndarray:
        return cv2.sepFilter2D(image, cv2.CV_32F, window, window, borderType=cv2.BORDER_REFLECT_101)

    total = 0.0
    # one plane at a time: OpenCV filters a single-channel plane faster than interleaved channels
    planes = stabilized.shape[2] if stabilized.ndim == 3 else 1
    for channel in range(planes):
        x_u8 = stabilized[..., channel] if stabilized.ndim == 3 else stabilized
        y_u8 = ground_truth[..., channel] if ground_truth.ndim == 3 else ground_truth
        x = np.ascontiguousarray(x_u8, dtype=np.float32) * np.float32(1.0 / 255.0)
        y = np.ascontiguousarray(y_u8, dtype=np.float32) * np.float32(1.0 / 255.0)
        mu_x, mu_y = blur(x), blur(y)
        mu_xx, mu_yy, mu_xy = mu_x * mu_x, mu_y * mu_y, mu_x * mu_y
        sigma_xx = np.maximum(blur(x * x) - mu_xx, 0.0)
        sigma_yy = np.maximum(blur(y * y) - mu_yy, 0.0)
        sigma_xy = blur(x * y) - mu_xy
        ssim_map = ((2 * mu_xy + c1) * (2 * sigma_xy + c2)) / ((mu_xx + mu_yy + c1) * (sigma_xx + sigma_yy + c2))
        total += float(ssim_map.mean(dtype=np.float64))
    return total / planes


def displacement_of_gray_pair(
    st_gray: np.ndarray,
    gt_gray: np.ndarray,
    working_size: Optional[int] = None,
    max_corners: int = 200,
    quality_level: float = 0.01,
    min_distance: float = 8.0,
    win_size: int = 21,
    max_level: int = 3,
    max_fb_error: float = 1.0,
    border_margin: Optional[float] = None,
) -> Optional[Tuple[float, float]]:
    """Mean ``|x_st - x_gt|`` and ``|y_st - y_gt|`` in full-frame pixels of the features of one frame pair.

    Both ``(H, W)`` uint8 frames are first shrunk to :func:`working_shape` ``(h, w)`` (``INTER_AREA``; not at
    all with ``working_size=None``); features are detected and tracked there (the tracking settings are in
    working pixels) and the distances scaled back by ``W / w`` and ``H / h``, the factors that map working
    pixel offsets to full-frame ones.

    Returns:
        ``(dx_px, dy_px)``, or ``None`` when no track was kept.
    """
    height, width = gt_gray.shape[:2]
    small_h, small_w = working_shape(height, width, working_size)
    gt_points, st_points = track_features(
        resize_gray(gt_gray, small_h, small_w), resize_gray(st_gray, small_h, small_w), max_corners=max_corners,
        quality_level=quality_level, min_distance=min_distance, win_size=win_size, max_level=max_level,
        max_fb_error=max_fb_error, border_margin=border_margin)
    if len(gt_points) == 0:
        return None
    mean_abs = np.abs(st_points - gt_points).mean(axis=0)
    if (small_h, small_w) != (height, width):
        mean_abs = mean_abs * np.array([width / small_w, height / small_h])
    return float(mean_abs[0]), float(mean_abs[1])


def _feature_displacement_update(
    stabilized: Tensor,
    ground_truth: Tensor,
    max_corners: int = 200,
    quality_level: float = 0.01,
    min_distance: float = 8.0,
    win_size: int = 21,
    max_level: int = 3,
    max_fb_error: float = 1.0,
    border_margin: Optional[float] = None,
    working_size: Optional[int] = None,
) -> Dict[str, Tensor]:
    """Additive statistics of the feature displacement over the frames of a chunk (float64, CPU)."""
    _check_pair(stabilized, ground_truth)
    check_working_size(working_size)
    pairs = [(to_gray_uint8(st_frame), to_gray_uint8(gt_frame))
             for st_frame, gt_frame in zip(stabilized, ground_truth, strict=True)]
    return feature_displacement_statistics(
        [displacement_of_gray_pair(st, gt, working_size, max_corners=max_corners, quality_level=quality_level,
                                   min_distance=min_distance, win_size=win_size, max_level=max_level,
                                   max_fb_error=max_fb_error, border_margin=border_margin) for st, gt in pairs],
        stabilized.shape[-2], stabilized.shape[-1])


def feature_displacement_statistics(
    per_frame: List[Optional[Tuple[float, float]]], height: int, width: int
) -> Dict[str, Tensor]:
    """Additive statistics (the states of :class:`~stn_stab.metrics.FeatureDisplacement`) of the per-frame
    results of :func:`displacement_of_gray_pair` for ``height x width`` frames (``None``: a skipped frame)."""
    sums = np.zeros(4, dtype=np.float64)  # sum over valid frames of dx_px, dy_px, dx_px / W, dy_px / H
    num_valid = 0
    for result in per_frame:
        if result is None:
            continue
        sums += np.array([result[0], result[1], result[0] / width, result[1] / height])
        num_valid += 1
    return {
        "sum_dx_px": torch.tensor(sums[0], dtype=torch.float64),
        "sum_dy_px": torch.tensor(sums[1], dtype=torch.float64),
        "sum_dx": torch.tensor(sums[2], dtype=torch.float64),
        "sum_dy": torch.tensor(sums[3], dtype=torch.float64),
        "num_valid_frames": torch.tensor(num_valid, dtype=torch.int64),
        "num_skipped_frames": torch.tensor(len(per_frame) - num_valid, dtype=torch.int64),
    }


def _feature_displacement_compute(
    sum_dx: Tensor, sum_dy: Tensor, sum_dx_px: Tensor, sum_dy_px: Tensor, num_valid_frames: Tensor,
    num_skipped_frames: Tensor,
) -> Dict[str, Tensor]:
    """Frame averages of the :func:`_feature_displacement_update` statistics (NaN with no valid frame)."""
    count = num_valid_frames.to(sum_dx.dtype)
    return {
        "dx": sum_dx / count,
        "dy": sum_dy / count,
        "dx_px": sum_dx_px / count,
        "dy_px": sum_dy_px / count,
        "num_valid_frames": num_valid_frames,
        "num_skipped_frames": num_skipped_frames,
    }


def feature_displacement(
    stabilized: Tensor,
    ground_truth: Tensor,
    max_corners: int = 200,
    quality_level: float = 0.01,
    min_distance: float = 8.0,
    win_size: int = 21,
    max_level: int = 3,
    max_fb_error: float = 1.0,
    border_margin: Optional[float] = None,
    working_size: Optional[int] = None,
) -> Dict[str, Tensor]:
    """Mean distance between features of ground-truth and stabilised frames, Eq. 3.3 / 3.4.

    In each ground-truth frame ``F_gt_i`` up to ``max_corners`` Shi-Tomasi corners are detected
    (``cv2.goodFeaturesToTrack`` on the grey uint8 frame) and found in ``F_st_i`` with pyramidal
    Lucas-Kanade (window ``win_size``, ``max_level`` extra levels, which reaches displacements of tens of
    pixels). To make the measure robust, a track is dropped unless both the forward and the backward
    (stabilised -> ground truth) pass succeed, the point tracked back lands within ``max_fb_error`` pixels of
    the detected one (forward-backward check: lost or mismatched features fail it), and the feature lies at
    least ``border_margin`` pixels (half the window by default) inside both frames, where the window sees
    only image content (see :func:`~stn_stab.metrics.functional._features.track_features`). A known integer
    shift is then recovered to a small fraction of a pixel. Per frame the mean over tracks of ``|x_st - x_gt|`` and
    ``|y_st - y_gt|`` (pixels) is taken, then the mean over frames. Frames without any valid track are skipped
    and counted.

    Normalisation: ``D_f(x)`` divides the x (horizontal) distance by the frame **width** and ``D_f(y)`` the y
    (vertical) distance by the frame **height**. (The thesis calls the width ``y_fr`` and the height ``x_fr``
    and divides ``x`` by ``x_fr``; we normalise each axis by the frame extent along that same axis.)

    Args:
        stabilized: ``(T, C, H, W)`` float video in ``[0, 1]``.
        ground_truth: ``(T, C, H, W)`` float video in ``[0, 1]`` of the same shape (crop with
            :func:`center_crop_to_match` first when the sizes differ).
        max_corners: ``maxCorners`` of ``cv2.goodFeaturesToTrack``.
        quality_level: ``qualityLevel`` of ``cv2.goodFeaturesToTrack``.
        min_distance: ``minDistance`` of ``cv2.goodFeaturesToTrack`` in pixels.
        win_size: Lucas-Kanade window side in pixels.
        max_level: Lucas-Kanade pyramid levels above full resolution.
        max_fb_error: forward-backward consistency threshold in pixels.
        border_margin: smallest distance in pixels of a kept feature to the frame border, ``None`` for
            ``win_size // 2``.
        working_size: track at a working resolution, the long side at most this many pixels (``None``: full
            resolution); the pixel settings above are then in working pixels and the distances are scaled back
            to full-frame pixels (see :func:`displacement_of_gray_pair`).

    Returns:
        Dict of scalar tensors: ``dx`` = D_f(x) and ``dy`` = D_f(y) (fractions of the width / height),
        ``dx_px`` and ``dy_px`` (the same in pixels), ``num_valid_frames`` and ``num_skipped_frames`` (int64).
        The distances are NaN when no frame has a valid track. Not differentiable (OpenCV).
    """
    stats = _feature_displacement_update(stabilized, ground_truth, max_corners=max_corners,
                                         quality_level=quality_level, min_distance=min_distance,
                                         win_size=win_size, max_level=max_level, max_fb_error=max_fb_error,
                                         border_margin=border_margin, working_size=working_size)
    out = _feature_displacement_compute(**stats)
    return {k: v.to(stabilized.device, stabilized.dtype) if v.is_floating_point() else v.to(stabilized.device)
            for k, v in out.items()}


def _resolution_preservation_update(
    stabilized: Tensor, ground_truth: Tensor, jpeg_quality: int = JPEG_QUALITY
) -> Tuple[Tensor, Tensor]:
    """Sum over frames of the ResPrev ratio and the frame count (float64 / int64, CPU)."""
    _check_pair(stabilized, ground_truth, same_size=False)
    check_jpeg_quality(jpeg_quality)
    st_pixels = stabilized.shape[-2] * stabilized.shape[-1]
    gt_pixels = ground_truth.shape[-2] * ground_truth.shape[-1]
    total = 0.0
    for st_frame, gt_frame in zip(stabilized, ground_truth, strict=True):
        total += ((jpeg_num_bytes(st_frame, jpeg_quality) / st_pixels)
                  / (jpeg_num_bytes(gt_frame, jpeg_quality) / gt_pixels))
    return torch.tensor(total, dtype=torch.float64), torch.tensor(stabilized.shape[0], dtype=torch.int64)


def resolution_preservation(
    stabilized: Tensor, ground_truth: Tensor, jpeg_quality: int = JPEG_QUALITY
) -> Tensor:
    """Resolution preservation, Eq. 3.5: ``R_P = 1/n sum_i (F_st / P_st)_i / (F_gt / P_gt)_i``.

    ``F`` is the size in bytes of a frame and ``P`` its number of pixels. The thesis measured the size of the
    extracted frame files; here each frame is quantised to uint8 and encoded in memory as JPEG at the fixed
    quality ``jpeg_quality`` (``cv2.imencode(".jpg")``, default 90), which makes the value independent of how
    the videos were stored. At a fixed quality a JPEG spends its bytes on detail (high-frequency DCT
    coefficients), so bytes per pixel drop when the output is blurred or upscaled from a crop: values below 1
    flag lost detail, 1 means as much detail per pixel as the ground truth. The two videos may have different
    frame sizes (only the frame count must agree); :func:`stn_stab.metrics.evaluate_video_pair` first
    centre-crops the ground truth to the output size where it is larger, so that both show the same region.

    Args:
        stabilized: ``(T, C, H_st, W_st)`` float video in ``[0, 1]``.
        ground_truth: ``(T, C, H_gt, W_gt)`` float video in ``[0, 1]``.
        jpeg_quality: JPEG quality in ``[1, 100]`` (``cv2.IMWRITE_JPEG_QUALITY``).

    Returns:
        Scalar tensor (dtype/device of ``stabilized``); exactly 1 for identical videos. Not differentiable.

    Raises:
        TypeError: a video is not a float tensor, or ``jpeg_quality`` is not an int.
        ValueError: bad video shapes, different frame counts, or ``jpeg_quality`` outside ``[1, 100]``.
    """
    total, count = _resolution_preservation_update(stabilized, ground_truth, jpeg_quality)
    return (total / count).to(stabilized.device, stabilized.dtype)


def final_resolution(stabilized: Tensor) -> Tensor:
    """Final resolution of the output, Eq. 3.6: ``F_R = width * height`` of the stabilised frames.

    Args:
        stabilized: ``(T, C, H, W)`` float video.

    Returns:
        Scalar int64 tensor ``H * W`` on the device of ``stabilized``.
    """
    check_video(stabilized, "stabilized")
    return torch.tensor(stabilized.shape[-2] * stabilized.shape[-1], dtype=torch.int64,
                        device=stabilized.device)
