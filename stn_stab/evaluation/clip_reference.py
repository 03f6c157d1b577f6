"""What scoring needs from a dataset clip itself, computed once per clip and cached in the report folder.

Every method of a clip is scored against the same ``GT.mp4`` and ``unstable.mp4``, so their share of the work
is done once (:func:`prepare_clip_reference`) and reused:

* the JPEG size per pixel of every ground-truth frame (the denominator of ResPrev, Eq. 3.5);
* the features (keypoints and descriptors, at the working resolution) of every ``unstable.mp4`` frame, one
  side of each input -> output homography of the cropping ratio and the distortion.

The result is stored under ``<report>/.clip-cache/<key>/``: the key is the SHA-256 of ``GT.mp4``'s and
``unstable.mp4``'s bytes and of every setting that changes the result (:class:`ScoringOptions`, OpenCV's
version, :data:`CACHE_VERSION`), so a changed clip or setting gets a new entry and never a stale one. An entry is
written to a temporary folder and renamed into place when complete. Features are stored per chunk of frames and
read back one chunk at a time, so memory stays bounded however long the clip.
"""

import ctypes
import ctypes.util
import hashlib
import json
import os
import shutil
import tempfile
from dataclasses import asdict, dataclass
from typing import Callable, Dict, Iterator, List, Optional, Tuple

import cv2
import numpy as np

from stn_stab.io import FrameDecoder
from stn_stab.metrics import STAB_ALPHA
from stn_stab.metrics.functional._features import (
    JPEG_QUALITY,
    RANSAC_REPROJ_THRESHOLD,
    check_jpeg_quality,
    check_working_size,
    gray_from_rgb_uint8,
    jpeg_num_bytes_rgb_uint8,
    resolve_detector,
)
from stn_stab.metrics.functional.no_reference import DescribedFrame, WorkingFeatures

__all__ = ["CACHE_FOLDER", "CACHE_VERSION", "WORKING_SIZE", "ClipReference", "ScoringOptions",
           "compute_clip_reference", "file_sha256", "prepare_clip_reference", "release_free_memory",
           "rgb_frames"]

#: bump when what is cached, or how, changes: older entries are then never read
CACHE_VERSION = 1
#: the cache's folder inside the report folder
CACHE_FOLDER = ".clip-cache"
#: default long side (pixels) of the working resolution of the feature-based metrics
WORKING_SIZE = 640


@dataclass(frozen=True)
class ScoringOptions:
    """How a video is scored (:func:`stn_stab.evaluation.scoring.score_files`).

    Attributes:
        detector: feature detector of the homography fits: ``"sift"``, ``"orb"`` or ``"auto"``.
        alpha: Stab's proportionality constant (Eq. 7.1).
        working_size: the feature-based metrics (D_f(x) / D_f(y), cropping ratio, distortion, stability score,
            Stab's path) detect, track and match features with the frames' long side shrunk to at most this
            many pixels (``INTER_AREA``); results are mapped back to full-frame pixels. ``None``: full resolution.
        chunk_frames: frames decoded (as uint8) per chunk of each video.
        jpeg_quality: the JPEG quality of ResPrev.
        ransac_reproj_threshold: RANSAC inlier threshold of the homography fits, in working pixels.
        decode_threads: FFmpeg decoding threads per video (0: FFmpeg's choice; 1 beside parallel jobs).
    """

    detector: str = "auto"
    alpha: float = STAB_ALPHA
    working_size: Optional[int] = WORKING_SIZE
    chunk_frames: int = 8
    jpeg_quality: int = JPEG_QUALITY
    ransac_reproj_threshold: float = RANSAC_REPROJ_THRESHOLD
    decode_threads: int = 0

    def __post_init__(self) -> None:
        check_working_size(self.working_size)
        check_jpeg_quality(self.jpeg_quality)
        resolve_detector(self.detector)
        if self.chunk_frames < 1:
            raise ValueError(f"chunk_frames must be >= 1, got {self.chunk_frames}")

    def features(self) -> WorkingFeatures:
        """The feature detector / matcher of these options."""
        return WorkingFeatures(self.detector, self.ransac_reproj_threshold, self.working_size)

    def cache_settings(self) -> Dict[str, object]:
        """The settings that change a :class:`ClipReference` (its cache key): not alpha, not threads."""
        return {"detector": resolve_detector(self.detector), "working_size": self.working_size,
                "chunk_frames": self.chunk_frames, "jpeg_quality": self.jpeg_quality,
                "ransac_reproj_threshold": self.ransac_reproj_threshold}


def _malloc_trim() -> Callable[[], None]:
    """glibc's ``malloc_trim(0)``, or a no-op where the C library has none (not glibc)."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        trim = libc.malloc_trim
    except (OSError, AttributeError):
        return lambda: None
    trim.argtypes = [ctypes.c_size_t]
    return lambda: None if trim(0) else None


#: hand the free heap memory back to the system. Per-frame arrays of many sizes (frames, SSIM maps, descriptor
#: blocks) fragment glibc's heap, and the resident memory then creeps up chunk after chunk although nothing is
#: kept; trimming after each chunk keeps it flat (measured: a few hundred MB less at 720p)
release_free_memory = _malloc_trim()


def rgb_frames(path: str, options: ScoringOptions, max_frames: Optional[int] = None) -> Iterator[List[np.ndarray]]:
    """The frames of a video as lists of ``options.chunk_frames`` ``(H, W, 3)`` uint8 RGB arrays, decoded lazily
    (:class:`~stn_stab.io.FrameDecoder`: the conversion of :class:`~stn_stab.io.VideoReader`, whose float
    frames are these divided by 255)."""
    chunk: List[np.ndarray] = []
    for image, _ in FrameDecoder(path, "rgb24", 1, options.decode_threads, max_frames):
        chunk.append(image)  # rgb24 images are arrays of their own (only unshrunk luma is a view of FFmpeg's)
        if len(chunk) == options.chunk_frames:
            yield chunk
            chunk = []
    if chunk:
        yield chunk


def file_sha256(path: str, digest: Optional["hashlib._Hash"] = None) -> "hashlib._Hash":
    """SHA-256 of a file's bytes (read in 1 MiB blocks), added to ``digest`` when given."""
    digest = digest if digest is not None else hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest


def cache_key(ground_truth_path: str, unstable_path: str, options: ScoringOptions) -> str:
    """The cache key of a clip: SHA-256 of both videos' bytes and of the settings that change the result."""
    digest = hashlib.sha256()
    settings = {"version": CACHE_VERSION, "opencv": cv2.__version__, **options.cache_settings()}
    digest.update(json.dumps(settings, sort_keys=True).encode())
    for path in (ground_truth_path, unstable_path):
        digest.update(b"\0file\0")
        file_sha256(path, digest)
    return digest.hexdigest()


class ClipReference:
    """The per-clip quantities of scoring, read from a cache entry (see the module docstring).

    Attributes:
        folder: the cache entry.
        num_frames: frames of ``GT.mp4`` (and ``unstable.mp4``) covered.
        ground_truth_size, unstable_size: ``(H, W)`` of the two videos.
        gt_bytes_per_pixel: ``(T,)`` float64 JPEG bytes per pixel of every ground-truth frame.
        chunk_frames: frames per stored feature chunk.
    """

    def __init__(self, folder: str) -> None:
        self.folder = folder
        with open(os.path.join(folder, "meta.json"), encoding="utf-8") as fh:
            meta = json.load(fh)
        self.num_frames = int(meta["num_frames"])
        self.ground_truth_size: Tuple[int, int] = tuple(meta["ground_truth_size"])  # type: ignore[assignment]
        self.unstable_size: Tuple[int, int] = tuple(meta["unstable_size"])  # type: ignore[assignment]
        self.chunk_frames = int(meta["chunk_frames"])
        self.settings = meta["settings"]
        self.gt_bytes_per_pixel = np.load(os.path.join(folder, "gt_bytes_per_pixel.npy"))
        self._chunk_index = -1
        self._chunk: List[DescribedFrame] = []

    def unstable_features(self, index: int) -> DescribedFrame:
        """The features of ``unstable.mp4`` frame ``index`` (its chunk is loaded on demand, one at a time)."""
        chunk = index // self.chunk_frames
        if chunk != self._chunk_index:
            self._chunk = _load_features(os.path.join(self.folder, f"features_{chunk:06d}.npz"))
            self._chunk_index = chunk
        return self._chunk[index - chunk * self.chunk_frames]


def _save_features(path: str, frames: List[DescribedFrame]) -> None:
    counts = np.array([len(f.points) for f in frames], dtype=np.int64)
    points = np.concatenate([f.points for f in frames]) if frames else np.zeros((0, 2), np.float32)
    descriptor_list = [f.descriptors for f in frames if f.descriptors is not None]
    descriptors = np.concatenate(descriptor_list) if descriptor_list else np.zeros((0, 0), np.uint8)
    float_type = descriptors.dtype == np.float32
    # SIFT's float descriptors hold whole numbers in [0, 255] (OpenCV rounds them so): stored as uint8, exactly
    if float_type and descriptors.size and np.array_equal(descriptors, np.clip(descriptors, 0, 255).round()):
        stored = descriptors.astype(np.uint8)
    else:
        stored = descriptors
    has = np.array([f.descriptors is not None for f in frames], dtype=bool)
    maps = np.stack([f.small_homo_full for f in frames]) if frames else np.zeros((0, 3, 3))
    with open(path, "wb") as fh:
        np.savez(fh, counts=counts, points=points, descriptors=stored, float_type=np.array(float_type), has=has,
                 maps=maps)


def _load_features(path: str) -> List[DescribedFrame]:
    with np.load(path) as data:
        counts, points, descriptors = data["counts"], data["points"], data["descriptors"]
        float_type, has, maps = bool(data["float_type"]), data["has"], data["maps"]
    if float_type:
        descriptors = descriptors.astype(np.float32)
    frames: List[DescribedFrame] = []
    start = 0
    d_start = 0
    for count, present, small_homo_full in zip(counts, has, maps, strict=True):
        frame_points = points[start:start + count]
        frame_descriptors = descriptors[d_start:d_start + count] if present else None
        frames.append(DescribedFrame(frame_points, frame_descriptors, small_homo_full))
        start += int(count)
        d_start += int(count) if present else 0
    return frames


def compute_clip_reference(ground_truth_path: str, unstable_path: str, options: ScoringOptions, folder: str,
                           progress: Optional[Callable[[int], None]] = None) -> None:
    """Decode both videos once, chunk by chunk, and write the cache entry into ``folder`` (which exists).

    Args:
        ground_truth_path, unstable_path: the clip's ``GT.mp4`` and ``unstable.mp4``.
        options: the scoring options (working resolution, detector, JPEG quality, chunk size).
        folder: an empty folder for the entry.
        progress: called with the number of frames of each chunk done.

    Raises:
        ValueError: the two videos differ in frame count or have no frames.
    """
    features = options.features()
    gt_bpp: List[float] = []
    num = 0
    gt_size = unstable_size = (0, 0)
    chunk_index = 0
    for gt_chunk, un_chunk in _zip_exact(rgb_frames(ground_truth_path, options), rgb_frames(unstable_path, options),
                                         ground_truth_path, unstable_path):
        gt_size = (int(gt_chunk[0].shape[0]), int(gt_chunk[0].shape[1]))
        unstable_size = (int(un_chunk[0].shape[0]), int(un_chunk[0].shape[1]))
        described: List[DescribedFrame] = []
        for gt_frame, un_frame in zip(gt_chunk, un_chunk, strict=True):
            gt_bpp.append(jpeg_num_bytes_rgb_uint8(gt_frame, options.jpeg_quality) / (gt_size[0] * gt_size[1]))
            described.append(features.describe(gray_from_rgb_uint8(un_frame)))
        _save_features(os.path.join(folder, f"features_{chunk_index:06d}.npz"), described)
        chunk_index += 1
        num += len(gt_chunk)
        release_free_memory()
        if progress is not None:
            progress(len(gt_chunk))
    if num == 0:
        raise ValueError(f"{ground_truth_path}: no decodable frames")
    np.save(os.path.join(folder, "gt_bytes_per_pixel.npy"), np.array(gt_bpp, dtype=np.float64))
    meta = {"num_frames": num, "ground_truth_size": gt_size, "unstable_size": unstable_size,
            "chunk_frames": options.chunk_frames, "settings": options.cache_settings(),
            "ground_truth": os.path.abspath(ground_truth_path), "unstable": os.path.abspath(unstable_path)}
    with open(os.path.join(folder, "meta.json"), "w", encoding="utf-8") as fh:
        json.dump(meta, fh)


def _zip_exact(a: Iterator[List[np.ndarray]], b: Iterator[List[np.ndarray]], name_a: str,
               name_b: str) -> Iterator[Tuple[List[np.ndarray], List[np.ndarray]]]:
    """Pairs of equally long chunks of two videos that must have as many frames."""
    for chunk_a in a:
        chunk_b = next(b, None)
        if chunk_b is None or len(chunk_b) != len(chunk_a):
            raise ValueError(f"{name_a} and {name_b} differ in frame count")
        yield chunk_a, chunk_b
    if next(b, None) is not None:
        raise ValueError(f"{name_a} and {name_b} differ in frame count")


def prepare_clip_reference(ground_truth_path: str, unstable_path: str, options: ScoringOptions,
                           cache_dir: str, progress: Optional[Callable[[int], None]] = None) -> ClipReference:
    """The clip's :class:`ClipReference`, from the cache under ``cache_dir`` or computed and cached there.

    Args:
        ground_truth_path, unstable_path: the clip's ``GT.mp4`` and ``unstable.mp4``.
        options: the scoring options.
        cache_dir: the cache folder (``<report>/.clip-cache``), created if needed.
        progress: see :func:`compute_clip_reference` (not called on a cache hit).
    """
    key = cache_key(ground_truth_path, unstable_path, options)
    folder = os.path.join(cache_dir, key)
    if os.path.isfile(os.path.join(folder, "meta.json")):
        return ClipReference(folder)
    os.makedirs(cache_dir, exist_ok=True)
    scratch = tempfile.mkdtemp(prefix=f".{key[:16]}-", dir=cache_dir)
    try:
        compute_clip_reference(ground_truth_path, unstable_path, options, scratch, progress)
        try:
            os.replace(scratch, folder)
        except OSError:  # another job completed the same entry first: keep theirs
            if not os.path.isfile(os.path.join(folder, "meta.json")):
                raise
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return ClipReference(folder)


def describe_options(options: ScoringOptions) -> Dict[str, object]:
    """The options as a plain dict (for results.json)."""
    return asdict(options)
