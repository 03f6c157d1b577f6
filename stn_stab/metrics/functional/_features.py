"""OpenCV helpers shared by the metrics: frame conversion, feature tracking and homography estimation.

These helpers leave the autograd graph (they go through NumPy/OpenCV) and run on the CPU; callers move the
results back to the device of their inputs. Frames are ``(C, H, W)`` float tensors in ``[0, 1]`` with
``C == 3`` (RGB order) or ``C == 1`` (grey). Point coordinates are in pixels, ``(x, y)`` with the origin at
the centre of the top-left pixel (OpenCV's convention).
"""

from typing import List, Optional, Tuple

import cv2
import numpy as np
import torch
from torch import Tensor

#: Ratio of Lowe's test used when matching descriptors (the value of the DIFRINT / StabNet metric code).
LOWE_RATIO = 0.7
#: A homography is only fitted to more matches than this (as in the reference metric code).
MIN_MATCH_COUNT = 10
#: RANSAC inlier threshold in pixels of ``cv2.findHomography`` (5.0 in the DIFRINT / StabNet metric code).
RANSAC_REPROJ_THRESHOLD = 5.0
#: Seed given to ``cv2.setRNGSeed`` before every ``cv2.findHomography``, so that fits repeat run to run.
RANSAC_SEED = 0
#: JPEG quality of the frames whose encoded size defines the resolution preservation (Eq. 3.5).
JPEG_QUALITY = 90


def check_video(video: Tensor, name: str) -> None:
    """Raise a typed error unless ``video`` is a ``(T, C, H, W)`` float tensor with ``C`` in ``{1, 3}``.

    Args:
        video: the tensor to check.
        name: the argument name used in the messages.

    Raises:
        TypeError: ``video`` is not a floating point tensor.
        ValueError: ``video`` does not have shape ``(T, C, H, W)`` with ``T >= 1`` and ``C`` in ``{1, 3}``.
    """
    if not isinstance(video, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(video).__name__}.")
    if not video.is_floating_point():
        raise TypeError(f"{name} must be a floating point tensor with values in [0, 1], got {video.dtype}.")
    if video.dim() != 4 or video.shape[1] not in (1, 3) or video.shape[0] < 1:
        raise ValueError(f"{name} must have shape (T, C, H, W) with T >= 1 and C in {{1, 3}}, "
                         f"got {tuple(video.shape)}.")


def check_same_length(a: Tensor, b: Tensor, name_a: str, name_b: str) -> None:
    """Raise ``ValueError`` unless the two videos have the same number of frames."""
    if a.shape[0] != b.shape[0]:
        raise ValueError(f"{name_a} and {name_b} must have the same number of frames, "
                         f"got {a.shape[0]} and {b.shape[0]}.")


def to_uint8_image(frame: Tensor) -> np.ndarray:
    """Convert a ``(C, H, W)`` float frame in ``[0, 1]`` to an ``(H, W, C)`` uint8 BGR (or grey) array.

    The channels are swapped RGB -> BGR so that the array is what ``cv2.imread`` would give.
    """
    image = (frame.detach().to("cpu", torch.float32).clamp(0.0, 1.0) * 255.0).round().to(torch.uint8)
    array = image.permute(1, 2, 0).numpy()
    if array.shape[2] == 3:
        array = cv2.cvtColor(array, cv2.COLOR_RGB2BGR)
    return np.ascontiguousarray(array)


def to_gray_uint8(frame: Tensor) -> np.ndarray:
    """Convert a ``(C, H, W)`` float frame in ``[0, 1]`` to an ``(H, W)`` uint8 grey image (BT.601)."""
    image = to_uint8_image(frame)
    if image.shape[2] == 3:
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    return np.ascontiguousarray(image[:, :, 0])


def check_jpeg_quality(quality: int) -> None:
    """Raise a typed error unless ``quality`` is an int JPEG quality in ``[1, 100]``."""
    if isinstance(quality, bool) or not isinstance(quality, int):
        raise TypeError(f"jpeg_quality must be an int, got {type(quality).__name__}.")
    if not 1 <= quality <= 100:
        raise ValueError(f"jpeg_quality must be in [1, 100], got {quality}.")


def jpeg_num_bytes(frame: Tensor, quality: int = JPEG_QUALITY) -> int:
    """Size in bytes of the frame encoded as JPEG at ``quality`` (``cv2.imencode(".jpg")``, in memory).

    The frame is quantised to uint8 first (:func:`to_uint8_image`); OpenCV's encoder (libjpeg, 4:2:0 chroma
    for colour frames, default Huffman tables) is deterministic, so equal frames give equal sizes.
    """
    check_jpeg_quality(quality)
    ok, buffer = cv2.imencode(".jpg", to_uint8_image(frame), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError("cv2.imencode failed to encode the frame as JPEG.")
    return int(buffer.size)


def track_features(
    ref_gray: np.ndarray,
    cur_gray: np.ndarray,
    max_corners: int = 200,
    quality_level: float = 0.01,
    min_distance: float = 8.0,
    win_size: int = 21,
    max_level: int = 3,
    max_fb_error: float = 1.0,
    border_margin: Optional[float] = None,
) -> Tuple[np.ndarray, np.ndarray]:
    """Detect corners in ``ref_gray`` and track them into ``cur_gray`` with pyramidal Lucas-Kanade.

    Corners come from ``cv2.goodFeaturesToTrack`` (Shi-Tomasi). They are tracked forward with
    ``cv2.calcOpticalFlowPyrLK`` and back again, and a track is kept only when

    - both passes report ``status == 1``;
    - the point tracked back lands less than ``max_fb_error`` pixels from where it started
      (forward-backward consistency, which rejects features lost or matched to the wrong place);
    - the feature lies at least ``border_margin`` pixels inside the frame both where it was detected and where
      it was found: nearer the border part of the Lucas-Kanade window falls outside the image and the
      estimate is biased (by a few hundredths of a pixel for a clean shift), or the content has left the frame.

    Args:
        ref_gray: ``(H, W)`` uint8 frame in which features are detected.
        cur_gray: ``(H', W')`` uint8 frame into which they are tracked.
        max_corners: at most this many corners are detected.
        quality_level: minimal accepted corner quality relative to the best corner.
        min_distance: minimal distance in pixels between detected corners.
        win_size: side of the Lucas-Kanade search window in pixels.
        max_level: number of pyramid levels above the full-resolution one (``maxLevel`` in OpenCV).
        max_fb_error: forward-backward error threshold in pixels.
        border_margin: smallest distance in pixels from a kept feature to the frame border; ``None`` for half
            the window, ``win_size // 2``.

    Returns:
        ``(ref_points, cur_points)``, two ``(N, 2)`` float64 arrays of pixel ``(x, y)`` coordinates of the
        kept tracks in ``ref_gray`` and ``cur_gray``; ``N`` may be 0.
    """
    empty = np.zeros((0, 2), dtype=np.float64)
    margin = float(win_size // 2) if border_margin is None else float(border_margin)
    ref_points = cv2.goodFeaturesToTrack(ref_gray, maxCorners=max_corners, qualityLevel=quality_level,
                                         minDistance=min_distance)
    if ref_points is None or len(ref_points) == 0:
        return empty, empty
    ref_points = ref_points.astype(np.float32).reshape(-1, 1, 2)
    lk_params = {
        "winSize": (win_size, win_size),
        "maxLevel": max_level,
        "criteria": (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01),
    }
    cur_points, status, _ = cv2.calcOpticalFlowPyrLK(ref_gray, cur_gray, ref_points, None, **lk_params)
    back_points, back_status, _ = cv2.calcOpticalFlowPyrLK(cur_gray, ref_gray, cur_points, None, **lk_params)
    ref_flat = ref_points.reshape(-1, 2).astype(np.float64)
    cur_flat = cur_points.reshape(-1, 2).astype(np.float64)
    fb_error = np.linalg.norm(back_points.reshape(-1, 2) - ref_flat, axis=1)
    keep = (status.reshape(-1) == 1) & (back_status.reshape(-1) == 1) & (fb_error < max_fb_error)
    keep &= _inside(ref_flat, ref_gray.shape, margin) & _inside(cur_flat, cur_gray.shape, margin)
    if not keep.any():
        return empty, empty
    return ref_flat[keep], cur_flat[keep]


def _inside(points: np.ndarray, shape: Tuple[int, ...], margin: float) -> np.ndarray:
    """``(N,)`` mask of the ``(x, y)`` points at least ``margin`` px inside a frame of ``shape[:2] = (H, W)``."""
    height, width = shape[0], shape[1]
    return ((points[:, 0] >= margin) & (points[:, 0] <= width - 1 - margin)
            & (points[:, 1] >= margin) & (points[:, 1] <= height - 1 - margin))


def resolve_detector(detector: str) -> str:
    """Map ``"auto"`` to ``"sift"`` (as the reference code) when OpenCV has ``SIFT_create``, else ``"orb"``.

    Raises:
        ValueError: ``detector`` is not one of ``"auto"``, ``"sift"``, ``"orb"``.
    """
    if detector not in ("auto", "sift", "orb"):
        raise ValueError(f"detector must be 'auto', 'sift' or 'orb', got {detector!r}.")
    if detector == "auto":
        return "sift" if hasattr(cv2, "SIFT_create") else "orb"
    return detector


#: query descriptors per block of the matrix-product matcher (bounds its distance matrix to block x train floats)
MATCH_BLOCK = 1024


def _whole_numbers(descriptors: np.ndarray) -> bool:
    """Whether float descriptors hold whole numbers in ``[0, 255]`` (OpenCV's SIFT rounds them so)."""
    return bool(descriptors.dtype == np.float32 and descriptors.size
                and descriptors.min() >= 0.0 and descriptors.max() <= 255.0
                and np.array_equal(descriptors, np.round(descriptors)))


def _ratio_test_matches_gemm(query: np.ndarray, train: np.ndarray) -> Tuple[List[int], List[int]]:
    """The matches of ``BFMatcher(NORM_L2).knnMatch(k=2)`` + Lowe's ratio test, from matrix products.

    For descriptors of whole numbers in [0, 255] (SIFT's) every squared distance
    ``|q|^2 + |t|^2 - 2 q.t`` is a whole number below 2^24, so float32 matrix products compute it exactly, as
    the brute-force matcher does; the distances (their float32 square roots) and hence the kept matches are the
    same, found several times faster. An exact tie for the nearest neighbour fails the ratio test either way, so
    the order in which ties are broken does not matter. Queries go in blocks of :data:`MATCH_BLOCK` rows.

    Returns:
        ``(query_index, train_index)`` of the kept matches, in query order.
    """
    query_t, train_t = torch.from_numpy(query), torch.from_numpy(train)
    train_sq = (train_t * train_t).sum(dim=1)
    query_index: List[int] = []
    train_index: List[int] = []
    for start in range(0, query_t.shape[0], MATCH_BLOCK):
        block = query_t[start:start + MATCH_BLOCK]
        squared = (block * block).sum(dim=1, keepdim=True) + train_sq[None, :] - 2.0 * (block @ train_t.T)
        values, indices = torch.topk(squared, k=2, dim=1, largest=False)
        distances = torch.sqrt(values.clamp(min=0.0)).double()  # float32 roots, as the matcher's
        keep = torch.nonzero(distances[:, 0] < LOWE_RATIO * distances[:, 1]).flatten()
        query_index.extend((keep + start).tolist())
        train_index.extend(indices[keep, 0].tolist())
    return query_index, train_index


class HomographyEstimator:
    """Fit homographies between grey frames from matched SIFT or ORB features and RANSAC.

    Features are matched with a brute-force matcher (2 nearest neighbours) and Lowe's ratio test
    (``LOWE_RATIO`` = 0.7); with more than ``MIN_MATCH_COUNT`` good matches ``cv2.findHomography``
    (``cv2.RANSAC``, inlier threshold ``ransac_reproj_threshold``, 5 px by default as in the DIFRINT / StabNet
    metric code) fits ``dst_homo_src``, the 3x3 matrix with ``x_dst ~ dst_homo_src @ x_src`` in pixel
    coordinates. ``cv2.setRNGSeed(ransac_seed)`` runs before every fit, so the result does not depend on
    what used OpenCV's global generator before. (OpenCV's ``cv2.RANSAC`` also draws its samples from a
    generator of its own with a fixed seed; the explicit seed keeps the fits repeatable should that change.)
    Detection (SIFT / ORB) and brute-force matching are deterministic.

    Args:
        detector: ``"sift"``, ``"orb"`` or ``"auto"`` (SIFT when available).
        ransac_reproj_threshold: RANSAC inlier threshold in pixels.
        ransac_seed: seed of OpenCV's generator, set before each ``cv2.findHomography``.
    """

    def __init__(
        self, detector: str = "auto", ransac_reproj_threshold: float = RANSAC_REPROJ_THRESHOLD,
        ransac_seed: int = RANSAC_SEED,
    ) -> None:
        if ransac_reproj_threshold <= 0.0:
            raise ValueError(f"ransac_reproj_threshold must be > 0 pixels, got {ransac_reproj_threshold}.")
        self.detector = resolve_detector(detector)
        self.ransac_reproj_threshold = float(ransac_reproj_threshold)
        self.ransac_seed = int(ransac_seed)
        if self.detector == "sift":
            self._features = cv2.SIFT_create()
            self._matcher = cv2.BFMatcher(cv2.NORM_L2)
        else:
            self._features = cv2.ORB_create(nfeatures=2000)
            self._matcher = cv2.BFMatcher(cv2.NORM_HAMMING)

    def describe(self, gray: np.ndarray) -> Tuple[np.ndarray, Optional[np.ndarray]]:
        """Detect keypoints of an ``(H, W)`` uint8 frame: ``(points (N, 2) float32, descriptors or None)``."""
        keypoints, descriptors = self._features.detectAndCompute(gray, None)
        points = np.array([kp.pt for kp in keypoints], dtype=np.float32).reshape(-1, 2)
        return points, descriptors

    def fit(
        self,
        src: Tuple[np.ndarray, Optional[np.ndarray]],
        dst: Tuple[np.ndarray, Optional[np.ndarray]],
    ) -> Optional[np.ndarray]:
        """Fit ``dst_homo_src`` (3x3 float64, ``[2, 2] == 1``) from two ``describe`` results, or ``None``."""
        src_points, src_descriptors = src
        dst_points, dst_descriptors = dst
        if src_descriptors is None or dst_descriptors is None or len(dst_points) < 2:
            return None
        if self.detector == "sift" and _whole_numbers(src_descriptors) and _whole_numbers(dst_descriptors):
            query_index, train_index = _ratio_test_matches_gemm(src_descriptors, dst_descriptors)
        else:
            good = [pair[0] for pair in self._matcher.knnMatch(src_descriptors, dst_descriptors, k=2)
                    if len(pair) == 2 and pair[0].distance < LOWE_RATIO * pair[1].distance]
            query_index = [m.queryIdx for m in good]
            train_index = [m.trainIdx for m in good]
        if len(query_index) <= MIN_MATCH_COUNT:
            return None
        src_matched = src_points[query_index].reshape(-1, 1, 2)
        dst_matched = dst_points[train_index].reshape(-1, 1, 2)
        cv2.setRNGSeed(self.ransac_seed)
        dst_homo_src, _ = cv2.findHomography(src_matched, dst_matched, cv2.RANSAC,
                                             self.ransac_reproj_threshold)
        if dst_homo_src is None or not np.isfinite(dst_homo_src).all() or abs(dst_homo_src[2, 2]) < 1e-12:
            return None
        return dst_homo_src / dst_homo_src[2, 2]


def check_working_size(working_size: Optional[int]) -> None:
    """Raise a typed error unless ``working_size`` is ``None`` or an int long side of at least 16 pixels."""
    if working_size is None:
        return
    if isinstance(working_size, bool) or not isinstance(working_size, int):
        raise TypeError(f"working_size must be an int or None, got {type(working_size).__name__}.")
    if working_size < 16:
        raise ValueError(f"working_size must be >= 16 pixels (or None for full resolution), got {working_size}.")


def working_shape(height: int, width: int, working_size: Optional[int]) -> Tuple[int, int]:
    """``(h, w)`` of a ``height x width`` frame shrunk so that its long side is at most ``working_size``.

    The aspect ratio is kept (each side rounded to the nearest pixel, at least 1); frames already small enough,
    and every frame when ``working_size`` is ``None``, keep their size (never upscaled).
    """
    check_working_size(working_size)
    if working_size is None or max(height, width) <= working_size:
        return height, width
    scale = working_size / max(height, width)
    return max(1, int(round(height * scale))), max(1, int(round(width * scale)))


def resize_gray(gray: np.ndarray, height: int, width: int) -> np.ndarray:
    """Resize an ``(H, W)`` uint8 frame to ``(height, width)``: ``INTER_AREA`` to shrink, bilinear otherwise.

    Area averaging is the anti-aliased way down (block means); enlarging (an output cropped smaller than the
    input, brought to the input's size as the reference code does) is bilinear, as in that code. The frame
    is returned as it is when it already has the size.
    """
    if gray.shape[:2] == (height, width):
        return gray
    shrinking = height <= gray.shape[0] and width <= gray.shape[1]
    return cv2.resize(gray, (width, height), interpolation=cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR)


def resize_matrix(from_height: int, from_width: int, to_height: int, to_width: int) -> np.ndarray:
    """``to_homo_from``: 3x3 float64 map of pixel coordinates of a frame to those of the frame resized.

    OpenCV's resize puts pixel centres at ``x_to = (x_from + 0.5) * to_width / from_width - 0.5`` (the same
    along y), which this affine matrix encodes. A homography fitted between two resized frames,
    ``b_homo_a_small``, is ``b_homo_a = inv(to_homo_from_b) @ b_homo_a_small @ to_homo_from_a`` in the
    pixels of the full frames.
    """
    scale_x = to_width / from_width
    scale_y = to_height / from_height
    return np.array([[scale_x, 0.0, 0.5 * scale_x - 0.5], [0.0, scale_y, 0.5 * scale_y - 0.5], [0.0, 0.0, 1.0]])


def to_full_resolution(b_homo_a_small: np.ndarray, small_homo_full_a: np.ndarray,
                       small_homo_full_b: np.ndarray) -> np.ndarray:
    """A homography fitted between resized frames, in the full frames' pixels (``[2, 2] == 1``).

    Args:
        b_homo_a_small: 3x3 map from resized frame ``a`` to resized frame ``b``.
        small_homo_full_a: :func:`resize_matrix` of frame ``a`` (full -> resized).
        small_homo_full_b: :func:`resize_matrix` of frame ``b``.
    """
    b_homo_a = np.linalg.inv(small_homo_full_b) @ b_homo_a_small @ small_homo_full_a
    return b_homo_a / b_homo_a[2, 2]


def gray_from_rgb_uint8(rgb: np.ndarray) -> np.ndarray:
    """``(H, W)`` uint8 BT.601 grey of an ``(H, W, 3)`` uint8 RGB frame: what :func:`to_gray_uint8` gives for
    the same frame as floats ``rgb / 255`` (the float -> uint8 quantisation returns the same bytes)."""
    return cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)


def jpeg_num_bytes_rgb_uint8(rgb: np.ndarray, quality: int = JPEG_QUALITY) -> int:
    """:func:`jpeg_num_bytes` of an ``(H, W, 3)`` uint8 RGB frame (the same bytes as for ``rgb / 255``)."""
    check_jpeg_quality(quality)
    ok, buffer = cv2.imencode(".jpg", cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR),
                              [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError("cv2.imencode failed to encode the frame as JPEG.")
    return int(buffer.size)
