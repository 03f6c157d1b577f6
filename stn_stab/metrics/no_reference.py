"""No-reference metrics (cropping ratio, distortion, stability score, ITF) as streaming torchmetrics classes.

``compute()`` equals the functional twin of :mod:`stn_stab.metrics.functional.no_reference` on the whole
video. :class:`StabilityScore` and :class:`InterframeTransformationFidelity` look at consecutive frames, so
they keep the last frame of the previous chunk and pair it with the first frame of the next one: feed the
chunks of one video in order, on one process, and call ``reset()`` before the next video. (Under DDP the
states still reduce, but a pair split across ranks is not seen.)
"""

import math
from typing import Any, Dict, Optional, Sequence

import numpy as np
import torch
from torch import Tensor
from torchmetrics import Metric
from torchmetrics.utilities import dim_zero_cat

from stn_stab.metrics._streaming import counts_as_update
from stn_stab.metrics.functional._features import (
    RANSAC_REPROJ_THRESHOLD,
    check_video,
    check_working_size,
    resolve_detector,
    to_gray_uint8,
)
from stn_stab.metrics.functional.no_reference import (
    DescribedFrame,
    WorkingFeatures,
    camera_path_from_homographies,
    cropping_ratio_from_homographies,
    distortion_from_homographies,
    estimate_homographies,
    interframe_psnr,
    stability_score_from_path,
)
from stn_stab.metrics.functional.reference import mse_of_uint8_pair


class _PerFrameHomographyMetric(Metric):
    """Shared states of the metrics that reduce a per-frame value of ``out_homo_in`` to its mean and min."""

    is_differentiable = False
    full_state_update = False

    def __init__(
        self, detector: str = "auto", ransac_reproj_threshold: float = RANSAC_REPROJ_THRESHOLD,
        working_size: Optional[int] = None, **kwargs: Any
    ) -> None:
        super().__init__(**kwargs)
        check_working_size(working_size)
        self.detector = resolve_detector(detector)
        self.ransac_reproj_threshold = float(ransac_reproj_threshold)
        self.working_size = working_size
        self.add_state("sum_value", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("min_value", default=torch.tensor(float("inf"), dtype=torch.float64),
                       dist_reduce_fx="min")
        self.add_state("num_valid", default=torch.tensor(0), dist_reduce_fx="sum")
        self.add_state("num_failed", default=torch.tensor(0), dist_reduce_fx="sum")

    def _per_frame(self, out_homo_in: Tensor) -> Tensor:
        raise NotImplementedError

    def update(self, stabilized: Tensor, unstable: Tensor) -> None:
        """Fit ``out_homo_in`` for the frame pairs of a chunk of the output and input videos."""
        out_homo_in, valid = estimate_homographies(unstable, stabilized, self.detector,
                                                   self.ransac_reproj_threshold, self.working_size)
        self.update_from_homographies(out_homo_in, valid)

    @counts_as_update
    def update_from_homographies(self, out_homo_in: Tensor, valid: Tensor) -> None:
        """Add frames whose ``(t, 3, 3)`` ``out_homo_in`` was fitted already (``valid``: ``(t,)`` bool of the
        successful fits), e.g. once for both :class:`CroppingRatio` and :class:`DistortionValue`."""
        values = self._per_frame(out_homo_in)[valid].to(self.device)
        if values.numel() > 0:
            self.sum_value = self.sum_value + values.sum()
            self.min_value = torch.minimum(self.min_value, values.min())
        self.num_valid = self.num_valid + int(valid.sum())
        self.num_failed = self.num_failed + int((~valid).sum())

    def _mean_min(self) -> Tensor:
        if int(self.num_valid) == 0:
            nan = torch.tensor(float("nan"), dtype=self.dtype, device=self.device)
            return torch.stack([nan, nan])
        return torch.stack([self.sum_value / self.num_valid, self.min_value]).to(self.dtype)


class CroppingRatio(_PerFrameHomographyMetric):
    """Cropping ratio (Liu et al. 2013); see :func:`~stn_stab.metrics.functional.cropping_ratio`.

    ``update(stabilized, unstable)`` takes chunks of the output and of the input (same frame count; output
    frames are resized to the input size before matching). ``compute()`` returns ``cropping_ratio`` (mean of
    the per-frame ``min(1, 1 / scale)``), ``cropping_ratio_min`` and ``num_failed``.

    Args:
        detector: ``"sift"``, ``"orb"`` or ``"auto"`` (SIFT when OpenCV has it).
        ransac_reproj_threshold: RANSAC inlier threshold in pixels (5 by default).
        working_size: fit at a working resolution, the long side at most this many pixels (``None``: full
            resolution); the homographies are mapped back to full-frame pixels
            (:class:`~stn_stab.metrics.functional.no_reference.WorkingFeatures`).
        kwargs: forwarded to ``torchmetrics.Metric``.
    """

    higher_is_better = True

    def _per_frame(self, out_homo_in: Tensor) -> Tensor:
        return cropping_ratio_from_homographies(out_homo_in)

    def compute(self) -> Dict[str, Tensor]:
        """Mean and min per-frame cropping ratio of all frames seen (NaN if no fit succeeded)."""
        mean_min = self._mean_min()
        return {"cropping_ratio": mean_min[0], "cropping_ratio_min": mean_min[1],
                "num_failed": self.num_failed}


class DistortionValue(_PerFrameHomographyMetric):
    """Distortion value (Liu et al. 2013); see :func:`~stn_stab.metrics.functional.distortion_value`.

    ``update(stabilized, unstable)`` as for :class:`CroppingRatio`. ``compute()`` returns ``distortion`` (min
    over frames of the singular-value ratio of the affine part), ``distortion_mean`` and ``num_failed``.

    Args:
        detector: ``"sift"``, ``"orb"`` or ``"auto"`` (SIFT when OpenCV has it).
        ransac_reproj_threshold: RANSAC inlier threshold in pixels (5 by default).
        working_size: fit at a working resolution, the long side at most this many pixels (``None``: full
            resolution); the homographies are mapped back to full-frame pixels
            (:class:`~stn_stab.metrics.functional.no_reference.WorkingFeatures`).
        kwargs: forwarded to ``torchmetrics.Metric``.
    """

    higher_is_better = True

    def _per_frame(self, out_homo_in: Tensor) -> Tensor:
        return distortion_from_homographies(out_homo_in)

    def compute(self) -> Dict[str, Tensor]:
        """Min and mean per-frame distortion of all frames seen (NaN if no fit succeeded)."""
        mean_min = self._mean_min()
        return {"distortion": mean_min[1], "distortion_mean": mean_min[0], "num_failed": self.num_failed}


class StabilityScore(Metric):
    """Stability score (Liu et al. 2013) of an output video, see :func:`.functional.stability_score`.

    ``update(stabilized)`` takes consecutive ``(T, C, H, W)`` chunks of one video, in order. The
    consecutive-frame homographies are kept (``dist_reduce_fx="cat"``) and ``compute()`` accumulates them into
    the camera path and returns the dict of the functional (``stability`` (min of translation and rotation),
    ``stability_mean``, ``translation``, ``rotation``, ``translation_x``, ``translation_y``, ``num_failed``).
    Needs at least 3 frames in total.

    Args:
        num_low: number of low frequencies (1..num_low, DC excluded).
        eps: energy regulariser in px^2 / deg^2.
        detector: ``"sift"``, ``"orb"`` or ``"auto"`` (SIFT when OpenCV has it).
        ransac_reproj_threshold: RANSAC inlier threshold in pixels (5 by default).
        working_size: fit at a working resolution, the long side at most this many pixels (``None``: full
            resolution); the homographies, hence the path, are in full-frame pixels.
        kwargs: forwarded to ``torchmetrics.Metric``.
    """

    is_differentiable = False
    higher_is_better = True
    # forward() must run update on the accumulated state first so that the frame kept from the previous
    # chunk is paired correctly.
    full_state_update = True

    def __init__(
        self,
        num_low: int = 5,
        eps: float = 1e-6,
        detector: str = "auto",
        ransac_reproj_threshold: float = RANSAC_REPROJ_THRESHOLD,
        working_size: Optional[int] = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        self.num_low = int(num_low)
        self.eps = float(eps)
        self.detector = resolve_detector(detector)
        self.ransac_reproj_threshold = float(ransac_reproj_threshold)
        self.working_size = working_size
        self._features = WorkingFeatures(self.detector, self.ransac_reproj_threshold, working_size)
        self.add_state("next_homo_cur", default=[], dist_reduce_fx="cat")
        self.add_state("num_failed", default=torch.tensor(0), dist_reduce_fx="sum")
        # the features of the previous chunk's last frame (not the frame): paired with the next chunk's first
        self._last: Optional[DescribedFrame] = None

    def update(self, stabilized: Tensor) -> None:
        """Fit the homographies between consecutive frames of the chunk (and the previous last frame)."""
        check_video(stabilized, "stabilized")
        for frame in stabilized.detach():
            self.update_from_features(self._features.describe(to_gray_uint8(frame)))

    @counts_as_update
    def update_from_features(self, described: DescribedFrame) -> None:
        """Add the next frame, already described by a
        :class:`~stn_stab.metrics.functional.no_reference.WorkingFeatures` with this metric's settings (the
        streaming scorer describes each output frame once for several metrics)."""
        previous, self._last = self._last, described
        if previous is None:
            return
        next_homo_cur = self._features.fit(previous, described)
        valid = next_homo_cur is not None
        step = torch.from_numpy(next_homo_cur if valid else np.eye(3)).reshape(1, 3, 3)
        self.update_from_homographies(step, torch.tensor([valid]))

    @counts_as_update
    def update_from_homographies(self, next_homo_cur: Tensor, valid: Tensor) -> None:
        """Add the next ``(t, 3, 3)`` consecutive-frame homographies (identity where ``valid`` is False)."""
        self.next_homo_cur.append(next_homo_cur.to(self.device, torch.float64))
        self.num_failed = self.num_failed + int((~valid).sum())

    def compute(self) -> Dict[str, Tensor]:
        """Stability scores of the path of all frames seen."""
        if len(self.next_homo_cur) == 0:
            raise ValueError("StabilityScore needs at least 3 frames, got fewer.")
        next_homo_cur = dim_zero_cat(self.next_homo_cur)
        if next_homo_cur.shape[0] < 2:
            raise ValueError(f"StabilityScore needs at least 3 frames, got {next_homo_cur.shape[0] + 1}.")
        scores = stability_score_from_path(camera_path_from_homographies(next_homo_cur), num_low=self.num_low,
                                           eps=self.eps)
        out = {key: value.to(self.dtype) for key, value in scores.items()}
        out["num_failed"] = self.num_failed
        return out

    def reset(self) -> None:
        """Reset the states and forget the last frame."""
        super().reset()
        self._last = None


class InterframeTransformationFidelity(Metric):
    """ITF: mean PSNR between consecutive output frames.

    See :func:`~stn_stab.metrics.functional.interframe_transformation_fidelity`.

    ``update(stabilized)`` takes consecutive ``(T, C, H, W)`` chunks of one video, in order. ``compute()``
    gives the mean PSNR in dB over all consecutive pairs (``+inf`` if two consecutive frames are identical).
    """

    is_differentiable = True
    higher_is_better = True
    full_state_update = True

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.add_state("sum_psnr", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("num_pairs", default=torch.tensor(0), dist_reduce_fx="sum")
        self._last_frame: Optional[Tensor] = None
        self._last_decoded: Optional[np.ndarray] = None

    def update(self, stabilized: Tensor) -> None:
        """Add the PSNR of the consecutive pairs of the chunk (and of the previous chunk's last frame)."""
        check_video(stabilized, "stabilized")
        frames = stabilized
        if self._last_frame is not None:
            frames = torch.cat([self._last_frame.to(frames.device, frames.dtype), frames])
        self._last_frame = stabilized[-1:].detach().clone()
        psnr = interframe_psnr(frames)
        self.sum_psnr = self.sum_psnr + psnr.sum().to(self.sum_psnr.dtype)
        self.num_pairs = self.num_pairs + psnr.numel()

    @counts_as_update
    def update_decoded(self, stabilized: Sequence[np.ndarray]) -> None:
        """Add consecutive frames given as decoded ``(H, W, C)`` uint8 arrays: the PSNR of ``frame / 255``,
        ``10 log10(1 / MSE)`` with the exact MSE of :func:`~stn_stab.metrics.functional.reference.mse_of_uint8_pair`
        (``+inf`` for identical frames). Do not mix with :meth:`update` within one video."""
        for frame in stabilized:
            if self._last_decoded is not None:
                mse = mse_of_uint8_pair(frame, self._last_decoded)
                psnr = math.inf if mse == 0.0 else -10.0 * math.log10(mse)
                self.sum_psnr = self.sum_psnr + psnr
                self.num_pairs = self.num_pairs + 1
            self._last_decoded = frame

    def compute(self) -> Tensor:
        """Mean PSNR of all consecutive pairs seen."""
        if int(self.num_pairs) == 0:
            raise ValueError("InterframeTransformationFidelity needs at least 2 frames.")
        return (self.sum_psnr / self.num_pairs).to(self.dtype)

    def reset(self) -> None:
        """Reset the states and forget the last frame."""
        super().reset()
        self._last_frame = None
        self._last_decoded = None
