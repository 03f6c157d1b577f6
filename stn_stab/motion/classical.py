"""A classical feature-track motion estimator: GFTT corners, pyramidal Lucas-Kanade, RANSAC (OpenCV, CPU).

Not differentiable and not scriptable: a peer of :class:`stn_stab.motion.estimator.MotionEstimator` with the
same call (``estimator(frames) -> prev_homo_cur``) and the same confidence method, and a fallback for frame
pairs where the network's confidence is low. RANSAC keeps the motion of the largest consistent set of tracks,
so small objects moving on their own do not pull the estimate (their tracks are outliers).

Per pair ``(prev, cur)``: up to ``max_corners`` Shi-Tomasi corners of ``prev`` (at most ``max_side`` pixels on
the long side), tracked into ``cur`` and back (tracks that do not come back within ``fb_px`` are dropped),
then ``cv2.estimateAffinePartial2D`` (a similarity) or ``cv2.findHomography`` with RANSAC on ``cur -> prev``.
The confidence of a pair is its RANSAC inlier count over the corners asked for (0 where it failed).
"""

from typing import List, Literal, Tuple

import numpy as np
import torch
from torch import Tensor

__all__ = ["FeatureTrackMotionEstimator", "track_pair"]

Model = Literal["similarity", "homography"]


def _grey_uint8(frames: Tensor) -> np.ndarray:
    """``(T, C, H, W)`` float in ``[0, 1]`` to ``(T, H, W)`` uint8 luma (ITU-R 601)."""
    x = frames.detach().to("cpu", torch.float32)
    if x.shape[1] == 3:
        weights = torch.tensor([0.299, 0.587, 0.114]).view(1, 3, 1, 1)
        x = (x * weights).sum(dim=1)
    else:
        x = x[:, 0]
    return (x.clamp(0.0, 1.0) * 255.0).round().to(torch.uint8).numpy()


def track_pair(prev: np.ndarray, cur: np.ndarray, max_corners: int = 300, quality: float = 0.01,
               min_distance: float = 0.0, model: Model = "similarity", ransac_px: float = 1.0,
               fb_px: float = 1.0) -> Tuple[np.ndarray, int]:
    """``prev_homo_cur`` ``(3, 3)`` float64 of two grey uint8 images, and its RANSAC inlier count.

    ``min_distance`` 0 picks ``max(H, W) / 40``. Identity and 0 inliers where too few tracks survive.
    """
    import cv2

    height, width = prev.shape
    eye = np.eye(3)
    distance = min_distance if min_distance > 0 else max(height, width) / 40.0
    p0 = cv2.goodFeaturesToTrack(prev, maxCorners=max_corners, qualityLevel=quality, minDistance=distance,
                                 blockSize=3)
    if p0 is None or len(p0) < 6:
        return eye, 0
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(prev, cur, p0, None, winSize=(21, 21), maxLevel=3)
    back, st2, _ = cv2.calcOpticalFlowPyrLK(cur, prev, p1, None, winSize=(21, 21), maxLevel=3)
    good = (st1[:, 0] == 1) & (st2[:, 0] == 1) & (np.linalg.norm((back - p0)[:, 0], axis=1) < fb_px)
    if good.sum() < 6:
        return eye, 0
    src, dst = p1[good], p0[good]
    if model == "similarity":
        affine, inliers = cv2.estimateAffinePartial2D(src, dst, method=cv2.RANSAC, ransacReprojThreshold=ransac_px,
                                                      maxIters=2000, confidence=0.999, refineIters=10)
        if affine is None:
            return eye, 0
        homo = np.vstack([affine, [0.0, 0.0, 1.0]])
    else:
        homo, inliers = cv2.findHomography(src, dst, cv2.RANSAC, ransac_px, maxIters=2000, confidence=0.999)
        if homo is None:
            return eye, 0
    if not np.isfinite(homo).all():
        return eye, 0
    return homo / homo[2, 2], int(inliers.sum()) if inliers is not None else 0


class FeatureTrackMotionEstimator:
    """Frame-to-frame motion ``prev_homo_cur`` by GFTT + pyramidal LK + RANSAC (see the module's docstring).

    Args:
        max_side: frames are shrunk (area) so their long side is at most this many pixels; the result is in the
            frames' own pixels. 0: full size.
        max_corners: corners per pair.
        model: ``"similarity"`` (4 parameters, steadier) or ``"homography"``.
        ransac_px: RANSAC inlier threshold, pixels at the working size.
    """

    def __init__(self, max_side: int = 640, max_corners: int = 300, model: Model = "similarity",
                 ransac_px: float = 1.0) -> None:
        if max_side < 0 or max_corners < 6:
            raise ValueError(f"max_side must be >= 0 and max_corners >= 6, got {max_side}, {max_corners}")
        if model not in ("similarity", "homography"):
            raise ValueError(f"model must be 'similarity' or 'homography', got {model!r}")
        if ransac_px <= 0.0:
            raise ValueError(f"ransac_px must be > 0, got {ransac_px}")
        self.max_side = max_side
        self.max_corners = max_corners
        self.model = model
        self.ransac_px = ransac_px

    def _estimate(self, frames: Tensor) -> Tuple[Tensor, Tensor]:
        import cv2

        if not isinstance(frames, Tensor) or not frames.is_floating_point() or frames.dim() != 4 \
                or frames.shape[1] not in (1, 3):
            raise ValueError("frames must be a float tensor (T, C, H, W) with C in (1, 3)")
        if frames.shape[0] < 2:
            raise ValueError(f"need at least 2 frames to estimate motion, got {frames.shape[0]}")
        grey = _grey_uint8(frames)
        height, width = grey.shape[1:]
        scale = 1.0
        if self.max_side > 0 and max(height, width) > self.max_side:
            scale = self.max_side / float(max(height, width))
            size = (max(int(round(width * scale)), 16), max(int(round(height * scale)), 16))
            grey = np.stack([cv2.resize(g, size, interpolation=cv2.INTER_AREA) for g in grey])
        small_h, small_w = grey.shape[1:]
        # frame pixel = s * (small pixel + 0.5) - 0.5 per axis (area resize, pixel edges aligned)
        sx, sy = width / float(small_w), height / float(small_h)
        frame_from_small = np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])
        small_from_frame = np.linalg.inv(frame_from_small)
        homos: List[np.ndarray] = []
        confidence: List[float] = []
        for t in range(grey.shape[0] - 1):
            homo, inliers = track_pair(grey[t], grey[t + 1], self.max_corners, model=self.model,
                                       ransac_px=self.ransac_px)
            homos.append(frame_from_small @ homo @ small_from_frame)
            confidence.append(min(inliers / float(self.max_corners), 1.0))
        return (torch.from_numpy(np.stack(homos)).to(frames.dtype),
                torch.tensor(confidence, dtype=frames.dtype))

    def __call__(self, frames: Tensor) -> Tensor:
        """``prev_homo_cur`` ``(T - 1, 3, 3)`` of frames ``(T, C, H, W)`` float in ``[0, 1]``, pixel coordinates."""
        return self._estimate(frames)[0]

    def forward_with_confidence(self, frames: Tensor) -> Tuple[Tensor, Tensor]:
        """``(prev_homo_cur (T - 1, 3, 3), confidence (T - 1,))``; the confidence is the inlier share, in [0, 1]."""
        return self._estimate(frames)
