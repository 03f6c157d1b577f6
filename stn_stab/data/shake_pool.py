r"""A bank of measured camera-shake transforms, read from a file, as a pool for Algorithm 1.

The thesis draws each frame's shake from the rigid transforms measured between DeepStab's stable and unstable
frames. Such a bank is a list of ``shaky_homo_stable`` matrices in the pixel coordinates of the frames they
were measured on (``W x H``); :func:`load_shake_pool` reads it and turns every matrix into its nearest
similarity shake ``(log_scale, angle_rad, dx_frac, dy_frac)`` (:func:`~stn_stab.data.jitter.homography_to_shake`),
whose shifts are fractions of the frame size, so the bank fits videos of any size.

File formats:

* ``.json``: ``{"width": W, "height": H, "matrices": [M, ...]}`` with each ``M`` a 2x3 ``[[a, b, c], [d, e, f]]``
  or a 3x3 matrix (``width``/``height`` may instead be given as ``size``).
* ``.npy``: an ``(N, 6)``, ``(N, 9)``, ``(N, 2, 3)`` or ``(N, 3, 3)`` array; ``size`` is required.
* ``.csv`` / ``.txt``: ``N`` rows of 6 (2x3, row-major) or 9 (3x3) numbers separated by commas or white space
  (``#`` comments and one header line allowed); ``size`` is required.
"""

import hashlib
import json
import math
import os
from typing import NamedTuple, Optional, Tuple

import numpy as np
import torch
from torch import Tensor

from stn_stab.data.jitter import homography_to_shake

__all__ = ["ShakePool", "load_shake_pool", "matrices_to_shakes", "POOL_EXTENSIONS"]

POOL_EXTENSIONS: Tuple[str, ...] = (".json", ".npy", ".csv", ".txt")


class ShakePool(NamedTuple):
    """A bank of shakes read by :func:`load_shake_pool`.

    Attributes:
        shakes: ``(N, 4)`` float64 ``(log_scale, angle_rad, dx_frac, dy_frac)``, usable as the ``pool`` of
            :func:`~stn_stab.data.jitter.random_shake_path`.
        width: width of the frames the matrices were measured on.
        height: their height.
        path: the file read.
        md5: hex MD5 digest of the file's bytes (recorded in a dataset's manifest).
    """

    shakes: Tensor
    width: int
    height: int
    path: str
    md5: str


def matrices_to_shakes(matrices: Tensor, height: int, width: int) -> Tensor:
    """Nearest similarity shakes of ``shaky_homo_stable`` matrices measured on ``W x H`` frames.

    Args:
        matrices: ``(N, 2, 3)`` affine or ``(N, 3, 3)`` pixel matrices mapping stable-frame to shaky-frame pixels.
        height: frame height ``H`` the matrices were measured on.
        width: frame width ``W``.

    Returns:
        ``(N, 4)`` shakes, in ``matrices``' dtype (see :func:`~stn_stab.data.jitter.homography_to_shake`).

    Raises:
        TypeError: not a floating-point tensor.
        ValueError: wrong shape, no matrix, non-finite entries, a singular or mirroring matrix.
    """
    if not isinstance(matrices, Tensor):
        raise TypeError(f"matrices must be a torch.Tensor, got {type(matrices).__name__}")
    if not matrices.is_floating_point():
        raise TypeError(f"matrices must be a floating-point tensor, got {matrices.dtype}")
    if matrices.dim() != 3 or matrices.shape[0] < 1 or tuple(matrices.shape[1:]) not in ((2, 3), (3, 3)):
        raise ValueError(f"matrices must have shape (N, 2, 3) or (N, 3, 3) with N >= 1, got {list(matrices.shape)}")
    if not bool(torch.isfinite(matrices).all()):
        raise ValueError("matrices contain NaN or inf")
    if matrices.shape[1] == 2:
        bottom = torch.tensor([0.0, 0.0, 1.0], dtype=matrices.dtype, device=matrices.device)
        matrices = torch.cat([matrices, bottom.expand(matrices.shape[0], 1, 3)], dim=1)
    if bool((matrices[:, 2, 2].abs() < 1e-12).any()):
        raise ValueError("a matrix has m33 = 0 (a point at infinity)")
    matrices = matrices / matrices[:, 2:3, 2:3]
    det = torch.linalg.det(matrices[:, :2, :2])
    bad = torch.nonzero(det <= 1e-9).flatten()
    if bad.numel():
        raise ValueError(f"matrix {int(bad[0])} is singular or mirrors the image (2x2 determinant "
                         f"{float(det[bad[0]]):.3g}); shakes must be rotations, scalings and shifts")
    return homography_to_shake(matrices, height, width)


def _parse_size(size: Optional[Tuple[int, int]], where: str) -> Optional[Tuple[int, int]]:
    if size is None:
        return None
    width, height = size
    if isinstance(width, bool) or isinstance(height, bool) or not isinstance(width, int) \
            or not isinstance(height, int) or width < 1 or height < 1:
        raise ValueError(f"{where}: the frame size must be two positive ints (width, height), got {size!r}")
    return width, height


def _read_json(path: str) -> Tuple[np.ndarray, Optional[Tuple[int, int]]]:
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{path}: not valid JSON ({err})") from None
    if not isinstance(data, dict) or "matrices" not in data:
        raise ValueError(f"{path}: expected an object {{\"width\": W, \"height\": H, \"matrices\": [...]}}")
    if "width" in data or "height" in data:
        if "width" not in data or "height" not in data:
            raise ValueError(f"{path}: give both \"width\" and \"height\"")
        size = _parse_size((data["width"], data["height"]), path)
    elif "size" in data:
        raw = data["size"]
        if not isinstance(raw, list) or len(raw) != 2:
            raise ValueError(f"{path}: \"size\" must be [width, height]")
        size = _parse_size((raw[0], raw[1]), path)
    else:
        size = None
    try:
        matrices = np.asarray(data["matrices"], dtype=np.float64)
    except (ValueError, TypeError):
        raise ValueError(f"{path}: \"matrices\" must be a list of 2x3 or 3x3 number arrays of one shape") from None
    return matrices, size


def _read_table(path: str) -> np.ndarray:
    with open(path, encoding="utf-8") as fh:
        lines = [line.split("#", 1)[0].replace(",", " ").split() for line in fh]
    rows = [cells for cells in lines if cells]
    if rows:
        try:
            [float(c) for c in rows[0]]
        except ValueError:  # one header line of column names
            rows = rows[1:]
    try:
        values = [[float(c) for c in cells] for cells in rows]
    except ValueError as err:
        raise ValueError(f"{path}: non-numeric cell ({err})") from None
    widths = {len(row) for row in values}
    if len(widths) > 1:
        raise ValueError(f"{path}: rows have different numbers of values ({sorted(widths)})")
    return np.asarray(values, dtype=np.float64)


def load_shake_pool(path: str, size: Optional[Tuple[int, int]] = None) -> ShakePool:
    """Read a bank of measured shake matrices (``.json``, ``.npy``, ``.csv``, ``.txt``) as a shake pool.

    Args:
        path: the bank file (formats in the module doc).
        size: ``(width, height)`` of the frames the matrices were measured on; required for ``.npy``,
            ``.csv`` and ``.txt``; for ``.json`` it must agree with the file's own size when both are given.

    Returns:
        :class:`ShakePool`.

    Raises:
        FileNotFoundError: no such file.
        ValueError: unknown extension, unreadable or malformed content, no size, bad matrices.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: shake pool file not found")
    ext = os.path.splitext(path)[1].lower()
    if ext not in POOL_EXTENSIONS:
        raise ValueError(f"{path}: unsupported shake pool format ({ext or 'no extension'}); "
                         f"use one of {', '.join(POOL_EXTENSIONS)}")
    given = _parse_size(size, path)
    file_size: Optional[Tuple[int, int]] = None
    try:
        if ext == ".json":
            array, file_size = _read_json(path)
        elif ext == ".npy":
            try:
                array = np.load(path, allow_pickle=False)
            except ValueError as err:
                raise ValueError(f"{path}: not a numeric .npy array ({err})") from None
            if not np.issubdtype(array.dtype, np.number) or np.iscomplexobj(array):
                raise ValueError(f"{path}: not a real numeric array (dtype {array.dtype})")
        else:
            array = _read_table(path)
    except (OSError, UnicodeDecodeError) as err:
        if isinstance(err, FileNotFoundError):
            raise
        raise ValueError(f"{path}: cannot read the shake pool ({type(err).__name__}: {err})") from None
    if given is not None and file_size is not None and given != file_size:
        raise ValueError(f"{path}: the file's size {file_size[0]}x{file_size[1]} disagrees with the given "
                         f"{given[0]}x{given[1]}")
    frame_size = given if given is not None else file_size
    if frame_size is None:
        raise ValueError(f"{path}: the frame size the matrices were measured on is unknown; give it "
                         "(--pool-size WxH, or \"width\"/\"height\" in a .json)")
    array = np.asarray(array, dtype=np.float64)
    if array.ndim == 2 and array.shape[1] in (6, 9):
        array = array.reshape(array.shape[0], -1, 3)
    if array.ndim != 3 or array.shape[0] < 1 or array.shape[1:] not in ((2, 3), (3, 3)):
        raise ValueError(f"{path}: expected N >= 1 matrices of 2x3 or 3x3 (rows of 6 or 9 numbers), "
                         f"got an array of shape {list(array.shape)}")
    try:
        shakes = matrices_to_shakes(torch.from_numpy(array), frame_size[1], frame_size[0])
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from None
    if not bool(torch.isfinite(shakes).all()) or not math.isfinite(float(shakes.abs().max())):
        raise ValueError(f"{path}: a matrix has no usable similarity (degenerate)")
    with open(path, "rb") as fh:
        md5 = hashlib.md5(fh.read()).hexdigest()
    return ShakePool(shakes, frame_size[0], frame_size[1], path, md5)
