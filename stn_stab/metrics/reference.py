"""Full-reference metrics (thesis Ch. 3.4, Eq. 3.1-3.6) as streaming ``torchmetrics.Metric`` classes.

Each class accumulates additive per-frame statistics with ``add_state(..., dist_reduce_fx="sum")``, so a
video can be fed chunk by chunk (``update(stabilized_chunk, ground_truth_chunk)``, frame ``i`` of one chunk
against frame ``i`` of the other) and ``compute()`` gives the value of the whole video, equal to the
functional twin in :mod:`stn_stab.metrics.functional.reference` on the full video. Statistics of the
OpenCV-based metrics are kept in float64; results are returned in the metric's dtype.
"""

from typing import Any, Dict, Optional, Sequence

import numpy as np
import torch
from torch import Tensor
from torchmetrics import Metric

from stn_stab.metrics._streaming import counts_as_update
from stn_stab.metrics.functional._features import (
    JPEG_QUALITY,
    check_jpeg_quality,
    check_video,
    check_working_size,
)
from stn_stab.metrics.functional.reference import (
    _feature_displacement_compute,
    _feature_displacement_update,
    _resolution_preservation_update,
    mse_of_uint8_pair,
    ssim_of_uint8_pair,
    video_mse_per_frame,
    video_ssim_per_frame,
)


class VideoMSE(Metric):
    """Mean over frames of the per-frame MSE, Eq. 3.1; see :func:`~stn_stab.metrics.functional.video_mse`.

    ``update(stabilized, ground_truth)`` takes ``(T, C, H, W)`` float chunks in ``[0, 1]`` of equal shape.

    Example:
        >>> metric = VideoMSE()
        >>> video = torch.rand(6, 3, 16, 16)
        >>> for chunk in video.split(4):
        ...     metric.update(chunk, chunk)
        >>> metric.compute()
        tensor(0.)
    """

    is_differentiable = True
    higher_is_better = False
    full_state_update = False

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.add_state("sum_mse", default=torch.tensor(0.0), dist_reduce_fx="sum")
        self.add_state("num_frames", default=torch.tensor(0), dist_reduce_fx="sum")

    def update(self, stabilized: Tensor, ground_truth: Tensor) -> None:
        """Add the frames of a chunk."""
        per_frame = video_mse_per_frame(stabilized, ground_truth)
        self.sum_mse = self.sum_mse + per_frame.sum().to(self.sum_mse.dtype)
        self.num_frames = self.num_frames + per_frame.numel()

    @counts_as_update
    def update_decoded(self, stabilized: Sequence[np.ndarray], ground_truth: Sequence[np.ndarray]) -> None:
        """Add frames given as decoded ``(H, W, C)`` uint8 arrays: the MSE of ``frame / 255`` (exact sums of
        squared byte differences, ``cv2.norm``), without float copies of the frames."""
        for st_frame, gt_frame in zip(stabilized, ground_truth, strict=True):
            self.sum_mse = self.sum_mse + mse_of_uint8_pair(st_frame, gt_frame)
            self.num_frames = self.num_frames + 1

    def compute(self) -> Tensor:
        """Mean per-frame MSE of all frames seen."""
        return self.sum_mse / self.num_frames


class VideoSSIM(Metric):
    """Mean over frames of the per-frame SSIM, Eq. 3.2; see :func:`~stn_stab.metrics.functional.video_ssim`.

    Gaussian window ``sigma`` (11x11 for the default 1.5), data range 1.0, all channels.

    Args:
        sigma: standard deviation of the Gaussian window in pixels.
        k1: SSIM luminance stabilising constant.
        k2: SSIM contrast stabilising constant.
        kwargs: forwarded to ``torchmetrics.Metric``.
    """

    is_differentiable = True
    higher_is_better = True
    full_state_update = False

    def __init__(self, sigma: float = 1.5, k1: float = 0.01, k2: float = 0.03, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.sigma = float(sigma)
        self.k1 = float(k1)
        self.k2 = float(k2)
        self.add_state("sum_ssim", default=torch.tensor(0.0), dist_reduce_fx="sum")
        self.add_state("num_frames", default=torch.tensor(0), dist_reduce_fx="sum")

    def update(self, stabilized: Tensor, ground_truth: Tensor) -> None:
        """Add the frames of a chunk."""
        per_frame = video_ssim_per_frame(stabilized, ground_truth, sigma=self.sigma, k1=self.k1, k2=self.k2)
        self.sum_ssim = self.sum_ssim + per_frame.sum().to(self.sum_ssim.dtype)
        self.num_frames = self.num_frames + per_frame.numel()

    @counts_as_update
    def update_decoded(self, stabilized: Sequence[np.ndarray], ground_truth: Sequence[np.ndarray]) -> None:
        """Add frames given as decoded ``(H, W, C)`` uint8 arrays
        (:func:`~stn_stab.metrics.functional.reference.ssim_of_uint8_pair`: the same SSIM, OpenCV's filters)."""
        for st_frame, gt_frame in zip(stabilized, ground_truth, strict=True):
            self.sum_ssim = self.sum_ssim + ssim_of_uint8_pair(st_frame, gt_frame, self.sigma, self.k1, self.k2)
            self.num_frames = self.num_frames + 1

    def compute(self) -> Tensor:
        """Mean per-frame SSIM of all frames seen."""
        return self.sum_ssim / self.num_frames


class FeatureDisplacement(Metric):
    """Mean distance between tracked features, Eq. 3.3 / 3.4: D_f(x) over the width, D_f(y) over the height.

    See :func:`~stn_stab.metrics.functional.feature_displacement` for the detection / tracking settings,
    which the arguments mirror. ``compute()`` returns the same dict (``dx``, ``dy``, ``dx_px``, ``dy_px``,
    ``num_valid_frames``, ``num_skipped_frames``). Not differentiable (OpenCV).

    Args:
        max_corners: ``maxCorners`` of ``cv2.goodFeaturesToTrack``.
        quality_level: ``qualityLevel`` of ``cv2.goodFeaturesToTrack``.
        min_distance: ``minDistance`` of ``cv2.goodFeaturesToTrack`` in pixels.
        win_size: Lucas-Kanade window side in pixels.
        max_level: Lucas-Kanade pyramid levels above full resolution.
        max_fb_error: forward-backward consistency threshold in pixels.
        border_margin: smallest distance in pixels of a kept feature to the frame border, ``None`` for
            ``win_size // 2``.
        working_size: track at a working resolution, the long side at most this many pixels (``None``: full
            resolution); distances are scaled back to full-frame pixels.
        kwargs: forwarded to ``torchmetrics.Metric``.
    """

    is_differentiable = False
    higher_is_better = False
    full_state_update = False

    def __init__(
        self,
        max_corners: int = 200,
        quality_level: float = 0.01,
        min_distance: float = 8.0,
        win_size: int = 21,
        max_level: int = 3,
        max_fb_error: float = 1.0,
        border_margin: Optional[float] = None,
        working_size: Optional[int] = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        check_working_size(working_size)
        self.working_size = working_size
        self.max_corners = int(max_corners)
        self.quality_level = float(quality_level)
        self.min_distance = float(min_distance)
        self.win_size = int(win_size)
        self.max_level = int(max_level)
        self.max_fb_error = float(max_fb_error)
        self.border_margin = None if border_margin is None else float(border_margin)
        for name in ("sum_dx", "sum_dy", "sum_dx_px", "sum_dy_px"):
            self.add_state(name, default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("num_valid_frames", default=torch.tensor(0), dist_reduce_fx="sum")
        self.add_state("num_skipped_frames", default=torch.tensor(0), dist_reduce_fx="sum")

    def update(self, stabilized: Tensor, ground_truth: Tensor) -> None:
        """Track the features of a chunk of frame pairs."""
        stats = _feature_displacement_update(
            stabilized, ground_truth, max_corners=self.max_corners, quality_level=self.quality_level,
            min_distance=self.min_distance, win_size=self.win_size, max_level=self.max_level,
            max_fb_error=self.max_fb_error, border_margin=self.border_margin, working_size=self.working_size)
        self.update_from_statistics(stats)

    @counts_as_update
    def update_from_statistics(self, stats: Dict[str, Tensor]) -> None:
        """Add the statistics of frames tracked already
        (:func:`~stn_stab.metrics.functional.reference.feature_displacement_statistics`)."""
        for name, value in stats.items():
            setattr(self, name, getattr(self, name) + value.to(self.device))

    def compute(self) -> Dict[str, Tensor]:
        """Frame-averaged displacements of all frames seen (NaN when no frame had a valid track)."""
        out = _feature_displacement_compute(self.sum_dx, self.sum_dy, self.sum_dx_px, self.sum_dy_px,
                                            self.num_valid_frames, self.num_skipped_frames)
        return {k: v.to(self.dtype) if v.is_floating_point() else v for k, v in out.items()}


class ResolutionPreservation(Metric):
    """Resolution preservation, Eq. 3.5, from the sizes of JPEG-encoded frames at a fixed quality.

    See :func:`~stn_stab.metrics.functional.resolution_preservation`; the chunks may differ in frame size
    between ``stabilized`` and ``ground_truth``.

    Args:
        jpeg_quality: JPEG quality in ``[1, 100]`` (default 90).
        kwargs: forwarded to ``torchmetrics.Metric``.
    """

    is_differentiable = False
    higher_is_better = True
    full_state_update = False

    def __init__(self, jpeg_quality: int = JPEG_QUALITY, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        check_jpeg_quality(jpeg_quality)
        self.jpeg_quality = int(jpeg_quality)
        self.add_state("sum_ratio", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("num_frames", default=torch.tensor(0), dist_reduce_fx="sum")

    def update(self, stabilized: Tensor, ground_truth: Tensor) -> None:
        """Add the frames of a chunk."""
        total, count = _resolution_preservation_update(stabilized, ground_truth, self.jpeg_quality)
        self.sum_ratio = self.sum_ratio + total.to(self.device)
        self.num_frames = self.num_frames + count.to(self.device)

    @counts_as_update
    def update_from_sizes(self, stabilized_bytes_per_pixel: Tensor, ground_truth_bytes_per_pixel: Tensor) -> None:
        """Add frames from their JPEG sizes (at this metric's quality) over their pixel counts, ``(t,)`` each:
        the ground truth's are the same for every method of a clip, so they can be computed once."""
        ratios = stabilized_bytes_per_pixel.double() / ground_truth_bytes_per_pixel.double()
        self.sum_ratio = self.sum_ratio + ratios.sum().to(self.device)
        self.num_frames = self.num_frames + ratios.numel()

    def compute(self) -> Tensor:
        """Mean per-frame ratio of all frames seen."""
        return (self.sum_ratio / self.num_frames).to(self.dtype)


class FinalResolution(Metric):
    """Final resolution of the output, Eq. 3.6: ``width * height`` of the stabilised frames.

    ``update(stabilized)`` takes ``(T, C, H, W)`` chunks; ``compute()`` gives the mean over frames of
    ``H * W``, which is the frame size of a single video (the mean only matters if several are fed).
    """

    is_differentiable = False
    higher_is_better = True
    full_state_update = False

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.add_state("sum_pixels", default=torch.tensor(0), dist_reduce_fx="sum")
        self.add_state("num_frames", default=torch.tensor(0), dist_reduce_fx="sum")

    def update(self, stabilized: Tensor) -> None:
        """Add the frames of a chunk."""
        check_video(stabilized, "stabilized")
        self.sum_pixels = self.sum_pixels + stabilized.shape[0] * stabilized.shape[-2] * stabilized.shape[-1]
        self.num_frames = self.num_frames + stabilized.shape[0]

    def compute(self) -> Tensor:
        """Mean number of pixels per output frame."""
        return self.sum_pixels.to(self.dtype) / self.num_frames
