r"""A stable/unstable video dataset on disk (Algorithm 1 at file scale): writing it and reading it back.

Layout of a dataset folder ``DIR`` (the thesis's DeepStab-style pairs, plus the true motion):

.. code-block:: text

    DIR/manifest.json      format, version, seed, settings, params.csv column doc, categories, one entry per video
    DIR/00000/GT.mp4       the stable frames, cropped
    DIR/00000/unstable.mp4 the same frames shaken by a random EWMA-smoothed similarity each, same crop
    DIR/00000/params.csv   one row per frame: the shake, its homography, the true inter-frame motion

Conventions (all homographies are row-major 3x3 matrices in the pixel coordinates of the *cropped* frames of
``GT.mp4`` / ``unstable.mp4``, pixel centres at integers, ``x`` right and ``y`` down):

* ``shaky_homo_stable[t]`` maps pixels of ``GT[t]`` to pixels of ``unstable[t]``:
  ``unstable[t] = warp_perspective(GT[t], shaky_homo_stable[t])`` wherever both have content (everywhere, since
  the crop is border-free).
* ``prev_homo_cur[t]`` maps pixels of ``unstable[t + 1]`` to pixels of ``unstable[t]`` (the
  :class:`~stn_stab.motion.estimator.MotionEstimator` convention). It is
  ``S_t G_t S_{t+1}^{-1}`` with ``S = shaky_homo_stable`` and ``G_t`` the stable video's own camera motion
  (identity for a still camera, the procedural camera's motion for procedural pans); it is unknown, and
  ``None``, for real videos. Independently moving objects of a procedural scene are not part of it.
* ``shake[t]`` is ``(log_scale, angle_rad, dx_frac, dy_frac)`` as drawn (:mod:`stn_stab.data.jitter`), a
  similarity about the centre of the *source* frame with shifts in fractions of the *source* frame size; the
  homography columns are the authoritative cropped-frame form of it.

:func:`make_dataset` writes a dataset (the ``make-dataset`` command calls it), streaming each video through
:class:`~stn_stab.io.video.VideoReader` / :class:`~stn_stab.io.video.VideoWriter` in batches;
:func:`load_dataset` and :func:`read_params` read one.
"""

import csv
import json
import math
import os
import shutil
import sys
from fractions import Fraction
from typing import Callable, Dict, Iterator, List, NamedTuple, Optional, Sequence, Tuple, Union

import numpy as np
import torch
from torch import Tensor
from tqdm import tqdm

from stn_stab.data.jitter import random_shake_path, shake_to_homography
from stn_stab.data.procedural import render_scene_video_stream
from stn_stab.data.shake_pool import ShakePool, load_shake_pool
from stn_stab.data.shake_profiles import PROFILE_PARAMETERS, SHAKE_PROFILES, profile_shake
from stn_stab.data.synthetic_video import _to_cropped, crop_window, shake_frames
from stn_stab.io.atomic import write_json_atomically
from stn_stab.io.probe import probe_video
from stn_stab.io.video import VideoReader, VideoWriter

__all__ = [
    "DatasetVideo",
    "VideoParams",
    "load_dataset",
    "read_params",
    "DATASET_FORMAT",
    "DATASET_VERSION",
    "PARAMS_COLUMNS",
]

DATASET_FORMAT = "stn_stab-dataset"
DATASET_VERSION = 1
MANIFEST_NAME = "manifest.json"
GT_NAME = "GT.mp4"
UNSTABLE_NAME = "unstable.mp4"
PARAMS_NAME = "params.csv"

_SHAKE_COLUMNS = ("log_scale", "angle_rad", "dx_frac", "dy_frac")
_H_COLUMNS = tuple(f"h{i}{j}" for i in range(1, 4) for j in range(1, 4))
_M_COLUMNS = tuple(f"m{i}{j}" for i in range(1, 4) for j in range(1, 4))
PARAMS_COLUMNS: Tuple[str, ...] = ("frame",) + _SHAKE_COLUMNS + _H_COLUMNS + _M_COLUMNS

COLUMN_DOCS: Dict[str, str] = {
    "frame": "frame index t, 0-based, one row per frame of GT.mp4 and unstable.mp4",
    "log_scale": "shake of frame t: natural log of the scale factor about the source frame's centre",
    "angle_rad": "shake of frame t: rotation in radians about the source frame's centre (x right, y down)",
    "dx_frac": "shake of frame t: displacement of the centre along x, as a fraction of the source frame width",
    "dy_frac": "shake of frame t: displacement of the centre along y, as a fraction of the source frame height",
    "h11..h33": "shaky_homo_stable[t], row-major 3x3, cropped-frame pixels: maps GT.mp4 frame t to unstable.mp4 "
                "frame t (unstable[t] = warp(GT[t], H))",
    "m11..m33": "prev_homo_cur, row-major 3x3, cropped-frame pixels: maps unstable.mp4 frame t to frame t-1 "
                "(true global motion); empty on frame 0 and when the stable video's own motion is unknown",
}


class DatasetVideo(NamedTuple):
    """One stable/unstable pair of a dataset (an entry of ``manifest.json``).

    Attributes:
        id: the folder name, five digits: ``"00000"``, ``"00001"``, ...
        directory: absolute path of ``DIR/<id>``.
        ground_truth_path: ``DIR/<id>/GT.mp4``, the stable frames, cropped.
        unstable_path: ``DIR/<id>/unstable.mp4``, the shaken frames, same crop and size as GT.
        params_path: ``DIR/<id>/params.csv``, the per-frame parameters.
        category: e.g. ``"procedural-pan"``, ``"procedural-static"``, ``"real"``, or a user-given one.
        source: where the stable frames came from (a file path, or ``"procedural:..."``).
        num_frames: frames in each of the two videos.
        fps: frame rate of both videos.
        width: frame width of both videos (after the border-free crop).
        height: frame height of both videos.
    """

    id: str
    directory: str
    ground_truth_path: str
    unstable_path: str
    params_path: str
    category: str
    source: str
    num_frames: int
    fps: float
    width: int
    height: int


class VideoParams(NamedTuple):
    """The per-frame parameters of a :class:`DatasetVideo` (its ``params.csv``), as float64 tensors.

    Attributes:
        shake: ``(T, 4)`` ``(log_scale, angle_rad, dx_frac, dy_frac)`` as :mod:`stn_stab.data.jitter`, relative
            to the source frame (see the module doc).
        shaky_homo_stable: ``(T, 3, 3)`` cropped-frame pixel homographies:
            ``unstable[t] = warp(GT[t], shaky_homo_stable[t])``.
        prev_homo_cur: ``(T - 1, 3, 3)`` true inter-frame motion of ``unstable.mp4`` in cropped-frame pixels,
            element ``t`` mapping frame ``t + 1`` to frame ``t``; ``None`` when the stable video's own motion
            is unknown (real clips).
    """

    shake: Tensor
    shaky_homo_stable: Tensor
    prev_homo_cur: Optional[Tensor]


# --------------------------------------------------------------------------------------------------- reading


def _require(entry: dict, key: str, kind: Union[type, Tuple[type, ...]], where: str):
    if key not in entry:
        raise ValueError(f"{where}: missing field {key!r}")
    value = entry[key]
    if isinstance(value, bool) and bool not in (kind if isinstance(kind, tuple) else (kind,)):
        raise ValueError(f"{where}: field {key!r} must be {_kind_name(kind)}, got {value!r}")
    if not isinstance(value, kind):
        raise ValueError(f"{where}: field {key!r} must be {_kind_name(kind)}, got {value!r}")
    return value


def _kind_name(kind: Union[type, Tuple[type, ...]]) -> str:
    kinds = kind if isinstance(kind, tuple) else (kind,)
    return " or ".join(k.__name__ for k in kinds)


def read_manifest(directory: str) -> dict:
    """The parsed and checked ``manifest.json`` of a dataset folder.

    Raises:
        FileNotFoundError: the folder or its manifest is missing.
        ValueError: the manifest is not valid JSON, not a stn_stab dataset manifest, of another version, or
            lacks a field.
    """
    folder = os.fspath(directory)
    if not os.path.isdir(folder):
        raise FileNotFoundError(f"{folder}: dataset folder not found")
    path = os.path.join(folder, MANIFEST_NAME)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: no dataset manifest (make one with `python -m stn_stab make-dataset`)")
    try:
        with open(path, encoding="utf-8") as fh:
            manifest = json.load(fh)
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{path}: not valid JSON ({err})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != DATASET_FORMAT:
        raise ValueError(f"{path}: not a {DATASET_FORMAT} manifest (no \"format\": \"{DATASET_FORMAT}\")")
    version = manifest.get("version")
    if version != DATASET_VERSION:
        raise ValueError(f"{path}: unsupported dataset version {version!r} (this code reads {DATASET_VERSION})")
    videos = manifest.get("videos")
    if not isinstance(videos, list):
        raise ValueError(f"{path}: field 'videos' must be a list")
    return manifest


def load_dataset(directory: str) -> List[DatasetVideo]:
    """The videos of a dataset folder, in manifest order.

    Args:
        directory: a folder written by :func:`make_dataset` (``python -m stn_stab make-dataset``).

    Returns:
        One :class:`DatasetVideo` per pair, with absolute paths.

    Raises:
        FileNotFoundError: the folder, its ``manifest.json`` or a video's files are missing.
        ValueError: the manifest is invalid (not JSON, wrong format or version, missing or mistyped fields).
    """
    manifest = read_manifest(directory)
    root = os.path.abspath(os.fspath(directory))
    where_manifest = os.path.join(root, MANIFEST_NAME)
    out: List[DatasetVideo] = []
    seen = set()
    for k, entry in enumerate(manifest["videos"]):
        where = f"{where_manifest}: videos[{k}]"
        if not isinstance(entry, dict):
            raise ValueError(f"{where}: must be an object")
        video_id = _require(entry, "id", str, where)
        if not (len(video_id) == 5 and video_id.isdigit()):
            raise ValueError(f"{where}: id must be five digits, got {video_id!r}")
        if video_id in seen:
            raise ValueError(f"{where}: duplicate id {video_id!r}")
        seen.add(video_id)
        num_frames = _require(entry, "num_frames", int, where)
        width = _require(entry, "width", int, where)
        height = _require(entry, "height", int, where)
        fps = float(_require(entry, "fps", (int, float), where))
        if num_frames < 1 or width < 1 or height < 1 or not (math.isfinite(fps) and fps > 0):
            raise ValueError(f"{where}: num_frames, width, height and fps must be positive")
        folder = os.path.join(root, video_id)
        paths = [os.path.join(folder, name) for name in (GT_NAME, UNSTABLE_NAME, PARAMS_NAME)]
        for path in paths:
            if not os.path.isfile(path):
                raise FileNotFoundError(f"{path}: missing file of dataset video {video_id}")
        out.append(DatasetVideo(
            id=video_id, directory=folder, ground_truth_path=paths[0], unstable_path=paths[1],
            params_path=paths[2], category=_require(entry, "category", str, where),
            source=_require(entry, "source", str, where), num_frames=num_frames, fps=fps, width=width,
            height=height,
        ))
    return out


def _parse_cells(row: List[str], start: int, count: int, path: str, line: int) -> Optional[List[float]]:
    cells = row[start:start + count]
    if all(cell.strip() == "" for cell in cells):
        return None
    try:
        values = [float(cell) for cell in cells]
    except ValueError:
        raise ValueError(f"{path}: line {line}: non-numeric or partly empty cells in {cells}") from None
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"{path}: line {line}: non-finite value in {cells}")
    return values


def read_params(video: DatasetVideo) -> VideoParams:
    """The per-frame parameters of a dataset video (its ``params.csv``).

    Args:
        video: an entry of :func:`load_dataset`.

    Returns:
        :class:`VideoParams` with ``T = video.num_frames`` rows; ``prev_homo_cur`` is ``None`` when the
        ``m11..m33`` cells are empty (unknown stable motion).

    Raises:
        FileNotFoundError: ``params.csv`` is missing.
        ValueError: wrong header, row count, frame numbers, or non-numeric / partly empty cells.
    """
    path = video.params_path
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: params file not found")
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    if not rows or tuple(cell.strip() for cell in rows[0]) != PARAMS_COLUMNS:
        raise ValueError(f"{path}: header must be {','.join(PARAMS_COLUMNS)}")
    body = [row for row in rows[1:] if row]
    if len(body) != video.num_frames:
        raise ValueError(f"{path}: {len(body)} rows, but the manifest states {video.num_frames} frames")
    shakes: List[List[float]] = []
    homos: List[List[float]] = []
    motions: List[Optional[List[float]]] = []
    n_shake, n_h = len(_SHAKE_COLUMNS), len(_H_COLUMNS)
    for t, row in enumerate(body):
        line = t + 2
        if len(row) != len(PARAMS_COLUMNS):
            raise ValueError(f"{path}: line {line}: {len(row)} cells, expected {len(PARAMS_COLUMNS)}")
        if row[0].strip() != str(t):
            raise ValueError(f"{path}: line {line}: frame must be {t}, got {row[0]!r}")
        shake = _parse_cells(row, 1, n_shake, path, line)
        homo = _parse_cells(row, 1 + n_shake, n_h, path, line)
        if shake is None or homo is None:
            raise ValueError(f"{path}: line {line}: empty shake or h cells")
        shakes.append(shake)
        homos.append(homo)
        motions.append(_parse_cells(row, 1 + n_shake + n_h, len(_M_COLUMNS), path, line))
    if motions[0] is not None:
        raise ValueError(f"{path}: line 2: the m cells of frame 0 must be empty (no previous frame)")
    known = [m is not None for m in motions[1:]]
    if any(known) and not all(known):
        raise ValueError(f"{path}: the m cells must be filled on every frame after the first, or on none")
    prev_homo_cur: Optional[Tensor] = None
    if known and all(known):
        prev_homo_cur = torch.tensor(motions[1:], dtype=torch.float64).reshape(-1, 3, 3)
    elif not known:  # a one-frame video has no inter-frame motion to know
        prev_homo_cur = None
    return VideoParams(
        shake=torch.tensor(shakes, dtype=torch.float64).reshape(-1, 4),
        shaky_homo_stable=torch.tensor(homos, dtype=torch.float64).reshape(-1, 3, 3),
        prev_homo_cur=prev_homo_cur,
    )


# --------------------------------------------------------------------------------------------------- writing


class DatasetError(ValueError):
    """A user-facing problem with :func:`make_dataset`'s arguments or output folder (one-line message)."""


MIN_SOURCE_SIZE = 16  # smaller frames leave next to nothing after the border-free crop
DEFAULT_CROP_MARGIN_PX = 1.0
MAX_CROP_RATIO = 0.9
FALLBACK_FPS = Fraction(30)
PROCEDURAL_PATTERN = ("pan", "pan", "static")  # --procedural N cycles through it


def _crop_corners(height: int, width: int, crop_ratio: float) -> Tensor:
    top, left, out_h, out_w = crop_window(height, width, crop_ratio)
    right, bottom = left + out_w - 1, top + out_h - 1
    return torch.tensor([[left, top, 1.0], [right, top, 1.0], [right, bottom, 1.0], [left, bottom, 1.0]],
                        dtype=torch.float64)


def crop_is_border_free(shaky_homo_stable: Tensor, height: int, width: int, crop_ratio: float,
                        margin_px: float = DEFAULT_CROP_MARGIN_PX) -> bool:
    """Whether the centred crop :func:`~stn_stab.data.synthetic_video.crop_window` ``(H, W, crop_ratio)`` of
    every shaken frame holds only content of the stable frame (no black border).

    The crop rectangle's corner pixels, mapped back by each ``stable_homo_shaky = inverse(shaky_homo_stable)``,
    must lie at least ``margin_px`` inside the stable frame's outer pixel centres; the crop and the frame
    being convex, the whole crop then samples the frame only.

    Args:
        shaky_homo_stable: ``(T, 3, 3)`` full-frame pixel homographies of the shake.
        height: frame height ``H``.
        width: frame width ``W``.
        crop_ratio: the crop ratio to check.
        margin_px: safety distance in pixels (bilinear taps, rounding, chroma subsampling).
    """
    corners = _crop_corners(height, width, crop_ratio)
    stable_homo_shaky = torch.linalg.inv(shaky_homo_stable.double())
    mapped = torch.einsum("tij,kj->tki", stable_homo_shaky, corners)
    xy = mapped[..., :2] / mapped[..., 2:3]
    inside_x = (xy[..., 0] >= margin_px) & (xy[..., 0] <= width - 1 - margin_px)
    inside_y = (xy[..., 1] >= margin_px) & (xy[..., 1] <= height - 1 - margin_px)
    return bool((inside_x & inside_y).all())


def border_free_crop_ratio(shaky_homo_stable: Tensor, height: int, width: int,
                           margin_px: float = DEFAULT_CROP_MARGIN_PX, max_ratio: float = MAX_CROP_RATIO) -> float:
    """The smallest crop ratio whose centred crop has no black border in any shaken frame.

    Found by bisection (a smaller crop ratio gives a larger, nesting window, so the test is monotone) on the
    windows of :func:`~stn_stab.data.synthetic_video.crop_window` (same ratio on both axes, even sizes), so the
    result can be passed straight to :func:`~stn_stab.data.synthetic_video.shake_frames`. Computed from the
    whole shake path before any frame is rendered.

    Args:
        shaky_homo_stable: ``(T, 3, 3)`` full-frame pixel homographies of the shake.
        height: frame height ``H``.
        width: frame width ``W``.
        margin_px: see :func:`crop_is_border_free`.
        max_ratio: largest acceptable ratio.

    Returns:
        The crop ratio in ``[0, max_ratio]``.

    Raises:
        ValueError: even ``max_ratio`` leaves a border (the shake is too strong for the frame).
    """
    if crop_is_border_free(shaky_homo_stable, height, width, 0.0, margin_px):
        return 0.0
    if not crop_is_border_free(shaky_homo_stable, height, width, max_ratio, margin_px):
        raise ValueError(f"the shake is too strong for a border-free crop of a {width}x{height} frame "
                         f"(needs a crop ratio above {max_ratio})")
    low, high = 0.0, max_ratio
    while high - low > 1e-6:
        mid = 0.5 * (low + high)
        if crop_is_border_free(shaky_homo_stable, height, width, mid, margin_px):
            high = mid
        else:
            low = mid
    tidy = math.ceil(high * 1e6) / 1e6  # a shorter number for the manifest, when it gives the same window
    return tidy if crop_window(height, width, tidy) == crop_window(height, width, high) else high


def derive_generator(seed: int, index: int, stream: int) -> torch.Generator:
    """A CPU generator for video ``index``'s random ``stream`` (0: shake, 1: procedural scene, 2: its camera),
    independent of the other videos and streams (NumPy ``SeedSequence([seed, index, stream])``)."""
    state = np.random.SeedSequence([int(seed), int(index), int(stream)]).generate_state(2, np.uint32)
    return torch.Generator().manual_seed((int(state[0]) << 31) ^ int(state[1]))


def _number(value: float) -> str:
    return repr(float(value))  # shortest text that reads back to the same float64


def write_params(path: str, shake: Tensor, shaky_homo_stable: Tensor, prev_homo_cur: Optional[Tensor]) -> None:
    """Write ``params.csv`` (columns :data:`PARAMS_COLUMNS`, documented in :data:`COLUMN_DOCS`).

    Args:
        path: the file to write.
        shake: ``(T, 4)`` shakes.
        shaky_homo_stable: ``(T, 3, 3)`` cropped-frame homographies.
        prev_homo_cur: ``(T - 1, 3, 3)`` inter-frame motion (frame ``t + 1`` -> ``t``), or ``None``.
    """
    num_frames = shake.shape[0]
    if shaky_homo_stable.shape != (num_frames, 3, 3):
        raise ValueError(f"shaky_homo_stable must have shape ({num_frames}, 3, 3), got {list(shaky_homo_stable.shape)}")
    if prev_homo_cur is not None and prev_homo_cur.shape != (num_frames - 1, 3, 3):
        raise ValueError(f"prev_homo_cur must have shape ({num_frames - 1}, 3, 3), got {list(prev_homo_cur.shape)}")
    shake_rows = shake.double().tolist()
    h_rows = shaky_homo_stable.double().reshape(num_frames, 9).tolist()
    m_rows = prev_homo_cur.double().reshape(-1, 9).tolist() if prev_homo_cur is not None else None
    with open(path, "w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(PARAMS_COLUMNS)
        for t in range(num_frames):
            motion = [""] * 9 if (t == 0 or m_rows is None) else [_number(v) for v in m_rows[t - 1]]
            writer.writerow([str(t)] + [_number(v) for v in shake_rows[t]] + [_number(v) for v in h_rows[t]]
                            + motion)


def unstable_motion(shaky_homo_stable: Tensor, stable_prev_homo_cur: Tensor) -> Tensor:
    """True inter-frame motion of the unstable video, ``S_t G_t S_{t+1}^{-1}``.

    Args:
        shaky_homo_stable: ``(T, 3, 3)`` ``S``, maps stable frame ``t`` to unstable frame ``t``.
        stable_prev_homo_cur: ``(T - 1, 3, 3)`` ``G``, maps stable frame ``t + 1`` to stable frame ``t``
            (identity for a still camera), in the same pixel coordinates.

    Returns:
        ``(T - 1, 3, 3)`` ``prev_homo_cur`` of the unstable video: maps unstable frame ``t + 1`` to ``t``.
    """
    if stable_prev_homo_cur.shape[0] != shaky_homo_stable.shape[0] - 1:
        raise ValueError(f"stable_prev_homo_cur must have {shaky_homo_stable.shape[0] - 1} matrices, "
                         f"got {stable_prev_homo_cur.shape[0]}")
    out = shaky_homo_stable[:-1] @ stable_prev_homo_cur @ torch.linalg.inv(shaky_homo_stable[1:])
    return out / out[:, 2:3, 2:3]


class _Plan(NamedTuple):
    """Everything about one video decided before rendering (so errors come before any file is written)."""

    index: int
    seed: int
    category: str
    source: str
    path: Optional[str]  # the stable file, None for procedural
    scene: Optional[dict]  # render_scene_video_stream keyword arguments, None for files
    static: bool  # the stable camera does not move (its own motion is the identity)
    num_frames: int
    height: int
    width: int
    fps: Fraction
    shake: Tensor  # (T, 4) float64
    crop_ratio: float
    min_crop_ratio: float
    intended: Optional[Tensor] = None  # (T, 4) float64 intended camera motion in the GT (the pan profile)
    profile_details: Optional[dict] = None  # what the shake profile drew for this video


def _usable_fps(fps: Optional[Fraction]) -> Fraction:
    if fps is not None and 0 < fps <= 1000:
        return Fraction(fps)
    return FALLBACK_FPS


def _procedural_scene(kind: str, index: int, seed: int, num_frames: int, height: int, width: int) -> dict:
    if kind == "static":
        return {"pan_px_per_frame": [0.0, 0.0], "zoom_amplitude": 0.0}
    camera = derive_generator(seed, index, 2)
    draws = torch.rand(3, generator=camera, dtype=torch.float64).tolist()
    speed = (0.001 + 0.003 * draws[0]) * width  # 0.1 % to 0.4 % of the width per frame
    direction = 2.0 * math.pi * draws[1]
    return {"pan_px_per_frame": [round(speed * math.cos(direction), 6), round(speed * math.sin(direction), 6)],
            "zoom_amplitude": round(0.01 + 0.03 * draws[2], 6)}


def _expand(values, count: int, name: str, kind: type) -> list:
    if values is None or isinstance(values, (str, bool)):
        return [values] * count
    values = list(values)
    if len(values) == 1:
        return values * count
    if len(values) != count:
        raise DatasetError(f"give one {name} for all stable videos or one per video ({count}), got {len(values)}")
    if not all(isinstance(v, kind) for v in values):
        raise DatasetError(f"each {name} must be a {kind.__name__}")
    return values


def _check_out_dir(out_dir: str) -> None:
    if os.path.exists(out_dir):
        if not os.path.isdir(out_dir):
            raise DatasetError(f"{out_dir}: exists and is not a folder")
        if os.listdir(out_dir):
            raise DatasetError(f"{out_dir}: folder exists and is not empty; choose a new or empty folder")
        if not os.access(out_dir, os.W_OK | os.X_OK):
            raise DatasetError(f"{out_dir}: folder is not writable")
        return
    parent = os.path.dirname(os.path.abspath(out_dir))
    if not os.path.isdir(parent):
        raise DatasetError(f"{out_dir}: parent folder {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise DatasetError(f"{out_dir}: parent folder {parent} is not writable")


def _draw_shake(num_frames: int, index: int, seed: int, shake_pool: Optional[Tensor], max_angle_deg: float,
                max_shift_frac: float, max_log_scale: float, ewma_alpha: float, profile: str = "thesis",
                fps: float = 30.0) -> Tuple[Tensor, Optional[Tensor], dict]:
    """``(shake, intended or None, details)`` of one video: Algorithm 1 with the given ranges / pool for the
    ``thesis`` profile, else :func:`~stn_stab.data.shake_profiles.profile_shake` (same random stream)."""
    generator = derive_generator(seed, index, 0)
    if profile == "thesis":
        return random_shake_path(num_frames, generator, max_angle_deg, max_shift_frac, max_log_scale, ewma_alpha,
                                 shake_pool, dtype=torch.float64), None, {}
    drawn = profile_shake(profile, num_frames, generator, fps)
    return drawn.shake, drawn.intended, drawn.details


def _frame_homographies(shake: Tensor, intended: Optional[Tensor], height: int, width: int) -> Tensor:
    """Every warp a source frame goes through: the shake's, or the intended motion's and the composite's."""
    homographies = shake_to_homography(shake, height, width)
    if intended is None:
        return homographies
    intended_homo = shake_to_homography(intended, height, width)
    return torch.cat([intended_homo, homographies @ intended_homo], dim=0)


def _choose_crop(plan_name: str, shake: Tensor, height: int, width: int, crop_ratio: Optional[float],
                 margin_px: float, intended: Optional[Tensor] = None) -> Tuple[float, float]:
    homographies = _frame_homographies(shake, intended, height, width)
    try:
        minimum = border_free_crop_ratio(homographies, height, width, margin_px)
    except ValueError as err:
        raise DatasetError(f"{plan_name}: {err}; use smaller shake ranges or a milder pool") from None
    if crop_ratio is None:
        return minimum, minimum
    if not crop_is_border_free(homographies, height, width, crop_ratio, margin_px):
        raise DatasetError(f"{plan_name}: --crop {crop_ratio:g} leaves black borders in the shaken frames; "
                           f"this shake needs at least {math.ceil(minimum * 1e4) / 1e4:g}")
    return crop_ratio, minimum


def _progress(total: int, desc: str, show: bool):
    return tqdm(total=total, desc=desc, unit="frame", disable=not show, leave=False, file=sys.stderr,
                dynamic_ncols=True)


def _file_frames(path: str, num_frames: int, batch_size: int) -> Iterator[Tensor]:
    for batch in VideoReader(path, batch_size=batch_size, max_frames=num_frames):
        yield batch.frames


def _render(plan: _Plan, folder: str, crf: int, preset: str, batch_size: int,
            show: bool) -> Tuple[int, Optional[Tensor], Tuple[int, int, int, int]]:
    """Write GT.mp4, unstable.mp4 and params.csv of one plan into ``folder``; returns frames, motion, window."""
    top, left, out_h, out_w = crop_window(plan.height, plan.width, plan.crop_ratio)
    stable_motion: Optional[Tensor] = None
    if plan.scene is not None:
        scene = render_scene_video_stream(plan.num_frames, plan.height, plan.width,
                                          derive_generator(plan.seed, plan.index, 1),
                                          pan_px_per_frame=tuple(plan.scene["pan_px_per_frame"]),
                                          zoom_amplitude=plan.scene["zoom_amplitude"],
                                          num_objects=plan.scene["num_objects"], chunk_size=batch_size)
        frames: Iterator[Tensor] = scene.frames
        if not plan.static:
            stable_motion = scene.prev_homo_cur
    else:
        frames = _file_frames(plan.path, plan.num_frames, batch_size)
    if plan.static:
        stable_motion = torch.eye(3, dtype=torch.float64).repeat(plan.num_frames - 1, 1, 1)
    if plan.intended is not None and stable_motion is not None:
        # the GT is the source moved by the intended motion I: its motion is I_{t-1} G_{t-1} I_t^-1
        intended_homo = shake_to_homography(plan.intended, plan.height, plan.width)
        stable_motion = intended_homo[:-1] @ stable_motion @ torch.linalg.inv(intended_homo[1:])
        stable_motion = stable_motion / stable_motion[:, 2:3, 2:3]

    writer_args = dict(fps=plan.fps, width=out_w, height=out_h, codec="libx264", crf=crf, preset=preset,
                       pix_fmt="yuv420p")
    count = 0
    desc = f"{_video_id(plan.index)} {plan.category}"
    with _progress(plan.num_frames, desc, show) as bar, \
            VideoWriter(os.path.join(folder, GT_NAME), **writer_args) as gt_writer, \
            VideoWriter(os.path.join(folder, UNSTABLE_NAME), **writer_args) as unstable_writer:
        for pair in shake_frames(frames, plan.shake, plan.crop_ratio, plan.intended):
            gt_writer.write(pair.ground_truth)
            unstable_writer.write(pair.unstable)
            count += pair.unstable.shape[0]
            bar.update(pair.unstable.shape[0])
    if count < 2:
        raise DatasetError(f"{plan.source}: only {count} decodable frame(s); need at least 2")
    shake = plan.shake[:count]
    shaky_homo_stable = _to_cropped(shake_to_homography(shake, plan.height, plan.width), top, left)
    motion: Optional[Tensor] = None
    if stable_motion is not None:
        motion = unstable_motion(shaky_homo_stable, _to_cropped(stable_motion[:count - 1], top, left))
    write_params(os.path.join(folder, PARAMS_NAME), shake, shaky_homo_stable, motion)
    return count, motion, (top, left, out_h, out_w)


def _video_id(index: int) -> str:
    return f"{index:05d}"


def _shake_settings(pool, pool_size, max_angle_deg, max_shift_frac, max_log_scale, ewma_alpha):
    if pool is None:
        for name, value in (("max_angle_deg", max_angle_deg), ("max_shift_frac", max_shift_frac),
                            ("max_log_scale", max_log_scale)):
            if not (math.isfinite(value) and value >= 0.0):
                raise DatasetError(f"{name} must be a finite number >= 0, got {value}")
        settings = {"source": "parametric", "max_angle_deg": float(max_angle_deg),
                    "max_shift_frac": float(max_shift_frac), "max_log_scale": float(max_log_scale),
                    "distribution": "uniform in [-max, max], independent per frame and parameter"}
        return None, settings
    bank = pool if isinstance(pool, ShakePool) else load_shake_pool(os.fspath(pool), pool_size)
    settings = {"source": "pool", "file": os.path.abspath(bank.path), "md5": bank.md5,
                "count": int(bank.shakes.shape[0]), "measured_size": [bank.width, bank.height],
                "distribution": "a row of the pool per frame, uniformly with replacement (nearest similarity "
                                "of each matrix)"}
    return bank.shakes.double(), settings


def make_dataset(out_dir: str, stable: Sequence[str] = (), categories: Optional[Sequence[str]] = None,
                 static: Union[bool, Sequence[bool]] = False, procedural: Optional[int] = None,
                 procedural_frames: int = 90, procedural_size: Tuple[int, int] = (320, 240),
                 procedural_objects: Optional[int] = None, seed: int = 0,
                 pool: Union[None, str, ShakePool] = None, pool_size: Optional[Tuple[int, int]] = None,
                 max_angle_deg: float = 1.0, max_shift_frac: float = 0.03, max_log_scale: float = 0.02,
                 ewma_alpha: float = 0.5,
                 crop_ratio: Optional[float] = None, crop_margin_px: float = DEFAULT_CROP_MARGIN_PX, crf: int = 0,
                 preset: str = "veryfast", max_frames: Optional[int] = None, batch_size: int = 8,
                 progress: bool = False,
                 on_video: Optional[Callable[[DatasetVideo], None]] = None,
                 shake_profile: str = "thesis") -> List[DatasetVideo]:
    """Write a stable/unstable dataset (Algorithm 1): shake every stable video with known motion.

    Each stable video (the files of ``stable`` in order, then ``procedural`` built-in clips) gets its own shake
    path (:func:`~stn_stab.data.jitter.random_shake_path`: a similarity per frame, from ``pool`` or uniform
    within the ``max_*`` ranges, EWMA-smoothed with ``ewma_alpha``) from a generator derived from
    ``(seed, index)``. The smallest centred crop without black borders in any shaken frame is computed from
    the whole path first (:func:`border_free_crop_ratio`), then the frames are streamed in batches: warped,
    cropped (GT and unstable alike) and encoded with libx264 at ``crf``. Each video's folder is written under
    a temporary name and renamed when complete; ``manifest.json`` comes last. On any error everything this
    call created is removed.

    Args:
        out_dir: the dataset folder; created, or an existing empty folder. Its parent must exist.
        stable: stable video files (never modified).
        categories: the category of every file (one for all, or one per file); default ``"real"``.
        static: the stable file shows a still camera (one for all, or one per file): its motion is then the
            identity and ``prev_homo_cur`` is known.
        procedural: number of built-in procedural clips, cycling ``pan, pan, static``; ``None``: 3 when
            ``stable`` is empty, else 0.
        procedural_frames: frames per procedural clip.
        procedural_size: ``(width, height)`` of the procedural clips.
        procedural_objects: independently moving objects per procedural clip; ``None`` draws 1 or 2. With 0
            the known camera motion is the motion of every pixel.
        seed: the seed of everything random.
        pool: a shake bank file (or a loaded :class:`~stn_stab.data.shake_pool.ShakePool`); ``None`` draws the
            shakes from the ``max_*`` ranges.
        pool_size: ``(width, height)`` the pool's matrices were measured on (see
            :func:`~stn_stab.data.shake_pool.load_shake_pool`).
        max_angle_deg: largest rotation, degrees.
        max_shift_frac: largest shift, fraction of the frame size.
        max_log_scale: largest absolute log scale.
        ewma_alpha: EWMA weight of the new frame, in ``(0, 1]`` (1: no smoothing).
        crop_ratio: ``None`` picks each video's smallest border-free crop; a number forces that crop (it
            must be border-free for every video).
        crop_margin_px: safety distance of the crop from the black border, in pixels.
        crf: libx264 constant rate factor (0: lossless in YUV 4:2:0).
        preset: libx264 speed preset.
        max_frames: use at most this many frames of each stable file.
        batch_size: frames in memory per step.
        progress: show a tqdm bar per video on stderr.
        on_video: called with each video once it is complete.
        shake_profile: one of :data:`~stn_stab.data.shake_profiles.SHAKE_PROFILES` (docs/dataset.md): ``"thesis"``
            (Algorithm 1 with the ``max_*`` ranges / ``ewma_alpha`` / ``pool`` above), or a profile with its own
            parameters (``drift``, ``walking``, ``vehicle``, ``pan``; the ``max_*`` ranges, ``ewma_alpha`` and
            ``pool`` are then unused, and a ``pool`` is an error). ``pan``'s intended motion is in the GT too.
            Recorded in the manifest (``settings.shake.profile``, and each video's ``shake_profile``).

    Returns:
        The dataset's videos, as :func:`load_dataset` reads them.

    Raises:
        DatasetError: bad arguments, a non-empty output folder, a shake too strong for a border-free crop.
        stn_stab.io.VideoError: a missing, unreadable or too short stable file.
        FileNotFoundError, ValueError: a bad pool file.
    """
    out_dir = os.fspath(out_dir)
    stable = [os.fspath(p) for p in stable]
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise DatasetError(f"seed must be an int >= 0, got {seed!r}")
    if not (isinstance(ewma_alpha, (int, float)) and 0.0 < ewma_alpha <= 1.0):
        raise DatasetError(f"ewma_alpha must be in (0, 1], got {ewma_alpha}")
    if crop_ratio is not None and not (0.0 <= crop_ratio <= MAX_CROP_RATIO):
        raise DatasetError(f"crop ratio must be in [0, {MAX_CROP_RATIO}], got {crop_ratio}")
    if not (math.isfinite(crop_margin_px) and crop_margin_px >= 0.0):
        raise DatasetError(f"crop margin must be >= 0 pixels, got {crop_margin_px}")
    if not 0 <= crf <= 51:
        raise DatasetError(f"crf must be in [0, 51], got {crf}")
    if max_frames is not None and max_frames < 2:
        raise DatasetError(f"max_frames must be >= 2, got {max_frames}")
    if batch_size < 1:
        raise DatasetError(f"batch_size must be >= 1, got {batch_size}")
    if procedural is None:
        procedural = 0 if stable else len(PROCEDURAL_PATTERN)
    if procedural < 0:
        raise DatasetError(f"the number of procedural clips must be >= 0, got {procedural}")
    if procedural_objects is not None and procedural_objects < 0:
        raise DatasetError(f"the number of procedural objects must be >= 0, got {procedural_objects}")
    if procedural and procedural_frames < 2:
        raise DatasetError(f"procedural clips need at least 2 frames, got {procedural_frames}")
    proc_w, proc_h = procedural_size
    if procedural and (proc_w < MIN_SOURCE_SIZE or proc_h < MIN_SOURCE_SIZE):
        raise DatasetError(f"procedural size must be at least {MIN_SOURCE_SIZE}x{MIN_SOURCE_SIZE}, "
                           f"got {proc_w}x{proc_h}")
    if not stable and not procedural:
        raise DatasetError("nothing to do: give stable videos or a number of procedural clips")
    file_categories = _expand(categories if categories is not None else "real", len(stable), "category", str)
    file_static = _expand(static, len(stable), "static flag", bool)
    for category in file_categories:
        if not category or any(c in category for c in "\n\r\t") or category != category.strip():
            raise DatasetError(f"bad category {category!r}")
    if shake_profile not in SHAKE_PROFILES:
        raise DatasetError(f"unknown shake profile {shake_profile!r}; choose one of {', '.join(SHAKE_PROFILES)}")
    if shake_profile != "thesis" and pool is not None:
        raise DatasetError(f"a shake pool applies to the thesis profile only, not {shake_profile!r}")
    _check_out_dir(out_dir)
    shake_pool, shake_settings = _shake_settings(pool, pool_size, max_angle_deg, max_shift_frac, max_log_scale,
                                                 ewma_alpha)

    # plan every video first: probing, shakes and crops, so bad inputs fail before anything is written
    plans: List[_Plan] = []
    for index, path in enumerate(stable):
        info = probe_video(path, min_frames=2)
        if info.width < MIN_SOURCE_SIZE or info.height < MIN_SOURCE_SIZE:
            raise DatasetError(f"{path}: frames too small ({info.width}x{info.height}); need at least "
                               f"{MIN_SOURCE_SIZE}x{MIN_SOURCE_SIZE}")
        num_frames = info.num_frames if max_frames is None else min(info.num_frames, max_frames)
        fps = _usable_fps(info.fps_fraction)
        shake, intended, details = _draw_shake(num_frames, index, seed, shake_pool, max_angle_deg, max_shift_frac,
                                               max_log_scale, ewma_alpha, shake_profile, float(fps))
        chosen, minimum = _choose_crop(path, shake, info.height, info.width, crop_ratio, crop_margin_px, intended)
        plans.append(_Plan(index, seed, file_categories[index], os.path.abspath(path), path, None,
                           bool(file_static[index]), num_frames, info.height, info.width,
                           fps, shake, chosen, minimum, intended, details))
    for k in range(procedural):
        index = len(stable) + k
        kind = PROCEDURAL_PATTERN[k % len(PROCEDURAL_PATTERN)]
        scene = _procedural_scene(kind, index, seed, procedural_frames, proc_h, proc_w)
        scene["num_objects"] = procedural_objects
        source = f"procedural:{kind}:seed={seed}:index={index}:{proc_w}x{proc_h}x{procedural_frames}"
        shake, intended, details = _draw_shake(procedural_frames, index, seed, shake_pool, max_angle_deg,
                                               max_shift_frac, max_log_scale, ewma_alpha, shake_profile, 30.0)
        chosen, minimum = _choose_crop(source, shake, proc_h, proc_w, crop_ratio, crop_margin_px, intended)
        plans.append(_Plan(index, seed, f"procedural-{kind}", source, None, scene, kind == "static",
                           procedural_frames, proc_h, proc_w, Fraction(30), shake, chosen, minimum, intended,
                           details))

    created_root = not os.path.exists(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    root = os.path.abspath(out_dir)
    done: List[str] = []
    entries: List[dict] = []
    try:
        for plan in plans:
            video_id = _video_id(plan.index)
            final = os.path.join(root, video_id)
            temp = os.path.join(root, f".{video_id}.tmp-{os.getpid()}")
            os.makedirs(temp)
            try:
                count, motion, window = _render(plan, temp, crf, preset, batch_size, progress)
                os.replace(temp, final)
            except BaseException:
                shutil.rmtree(temp, ignore_errors=True)
                raise
            done.append(final)
            top, left, out_h, out_w = window
            entry = {
                "id": video_id, "category": plan.category, "source": plan.source, "num_frames": count,
                "fps": float(plan.fps), "fps_fraction": str(plan.fps), "width": out_w, "height": out_h,
                "crop": [top, left, out_h, out_w], "crop_ratio": plan.crop_ratio,
                "min_crop_ratio": plan.min_crop_ratio, "source_width": plan.width, "source_height": plan.height,
                "stable_motion_known": motion is not None, "static_camera": plan.static,
            }
            if plan.scene is not None:
                entry["scene"] = plan.scene
            entry["shake_profile"] = {"name": shake_profile, **(plan.profile_details or {})}
            entries.append(entry)
            if on_video is not None:
                on_video(_entry_to_video(root, entry))
        shake_settings = _with_profile(shake_settings, shake_profile)
        manifest = _manifest(seed, shake_settings, ewma_alpha, crop_ratio, crop_margin_px, crf, preset, max_frames,
                             procedural, procedural_frames, procedural_objects, procedural_size, entries)
        write_json_atomically(os.path.join(root, MANIFEST_NAME), manifest)
    except BaseException:
        for folder in done:
            shutil.rmtree(folder, ignore_errors=True)
        if created_root:
            shutil.rmtree(root, ignore_errors=True)
        raise
    return load_dataset(root)


def _with_profile(shake_settings: dict, profile: str) -> dict:
    """The manifest's shake settings with the profile: the thesis's keep the ranges / pool actually used."""
    if profile == "thesis":
        return {"profile": profile, **shake_settings}
    return {"profile": profile, "source": "profile", "parameters": PROFILE_PARAMETERS[profile],
            "description": "stn_stab.data.shake_profiles (docs/dataset.md, Shake profiles)"}


def _entry_to_video(root: str, entry: dict) -> DatasetVideo:
    folder = os.path.join(root, entry["id"])
    return DatasetVideo(entry["id"], folder, os.path.join(folder, GT_NAME), os.path.join(folder, UNSTABLE_NAME),
                        os.path.join(folder, PARAMS_NAME), entry["category"], entry["source"],
                        entry["num_frames"], entry["fps"], entry["width"], entry["height"])


def _manifest(seed, shake_settings, ewma_alpha, crop_ratio, crop_margin_px, crf, preset, max_frames, procedural,
              procedural_frames, procedural_objects, procedural_size, entries) -> dict:
    categories: Dict[str, int] = {}
    for entry in entries:
        categories[entry["category"]] = categories.get(entry["category"], 0) + 1
    crop_rule = ("smallest centred crop (same ratio on both axes, even sizes) whose corners, mapped back by "
                 "every frame's inverse shake, lie at least margin_px inside the source frame"
                 if crop_ratio is None else "the given ratio, checked to be border-free in every frame")
    return {
        "format": DATASET_FORMAT,
        "version": DATASET_VERSION,
        "seed": seed,
        "settings": {
            "shake": shake_settings,
            "ewma_alpha": float(ewma_alpha),
            "crop": {"rule": "auto" if crop_ratio is None else "fixed", "ratio": crop_ratio,
                     "margin_px": float(crop_margin_px), "description": crop_rule},
            "warp": "bilinear, zeros outside, align_corners=True (kornia warp_perspective)",
            "codec": {"encoder": "libx264", "crf": crf, "preset": preset, "pix_fmt": "yuv420p"},
            "max_frames": max_frames,
            "procedural": {"count": procedural, "frames": procedural_frames, "objects": procedural_objects,
                           "width": procedural_size[0], "height": procedural_size[1],
                           "pattern": list(PROCEDURAL_PATTERN), "fps": 30},
            "random_streams": "per video: SeedSequence([seed, index, stream]), stream 0 shake, 1 scene, 2 camera",
        },
        "categories": categories,
        "columns": dict(COLUMN_DOCS),
        "conventions": {
            "homographies": "row-major 3x3, pixel coordinates of the cropped frames, pixel centres at integers",
            "shaky_homo_stable": "unstable[t] = warp(GT[t], H_t)",
            "prev_homo_cur": "maps unstable frame t to frame t-1 (S_{t-1} G_{t-1} S_t^-1, G the stable motion)",
            "shake": "similarity about the source frame's centre, shifts in fractions of the source frame size",
        },
        "videos": entries,
    }
