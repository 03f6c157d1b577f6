r"""Motion parameterisations, conversions, composition and inversion.

Conventions used everywhere in stn_stab:

* A homography ``dst_homo_src`` is a ``(..., 3, 3)`` tensor mapping homogeneous points of frame ``src`` to
  frame ``dst``: :math:`x_{dst} \sim H \, x_{src}`. It is in **pixel** coordinates (x right, y down, origin at
  the centre of the top-left pixel) unless its name says ``norm``, in which case it acts on Kornia's
  normalised coordinates, where the image spans :math:`[-1, 1]` in x and y (``align_corners=True``).
* ``kornia.geometry.warp_perspective(src_img, dst_homo_src, dsize)`` renders frame ``src`` in frame
  ``dst``'s coordinates, so warping the current frame by ``ref_homo_cur`` aligns it to ``ref``.
* The thesis's 8-parameter vector (Ch. 4) is the homography minus the identity, with :math:`h_{33} = 1`:
  ``[h11 - 1, h12, h13, h21, h22 - 1, h23, h31, h32]``. The network predicts it in normalised
  coordinates, where all eight entries have comparable magnitude.
* The 4-point parameterisation is the displacement ``(..., 4, 2)`` of the image corners
  (top-left, top-right, bottom-right, bottom-left) from ``src`` to ``dst``, in the same coordinates as the
  homography it stands for.
"""

from __future__ import annotations

import math
from typing import Tuple

import torch
from kornia.geometry.conversions import denormalize_homography, normalize_homography
from kornia.geometry.transform import get_perspective_transform
from torch import Tensor

_SINGULAR_EPS = 1e-12


def check_homography(dst_homo_src: Tensor, name: str = "homography") -> None:
    """Raise a typed error unless ``dst_homo_src`` is a finite, non-singular ``(..., 3, 3)`` float tensor.

    Raises:
        TypeError: not a floating-point tensor.
        ValueError: wrong shape, NaN/inf entries, or a (numerically) singular matrix.
    """
    if not isinstance(dst_homo_src, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(dst_homo_src).__name__}")
    if not dst_homo_src.is_floating_point():
        raise TypeError(f"{name} must be a floating-point tensor, got {dst_homo_src.dtype}")
    if dst_homo_src.dim() < 2 or dst_homo_src.shape[-2:] != (3, 3):
        raise ValueError(f"{name} must have shape (..., 3, 3), got {list(dst_homo_src.shape)}")
    if not bool(torch.isfinite(dst_homo_src).all()):
        raise ValueError(f"{name} contains NaN or inf")
    singular_eps = 1e-12  # _SINGULAR_EPS; TorchScript can't read module globals
    det = torch.linalg.det(dst_homo_src.detach().double())
    if bool((det.abs() < singular_eps).any()):
        raise ValueError(f"{name} is singular (|det| < {singular_eps})")


def _check_last_dim(x: Tensor, size: int, name: str) -> None:
    if not isinstance(x, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if not x.is_floating_point():
        raise TypeError(f"{name} must be a floating-point tensor, got {x.dtype}")
    if x.dim() < 1 or x.shape[-1] != size:
        raise ValueError(f"{name} must have shape (..., {size}), got {list(x.shape)}")


def params_to_homography(params: Tensor) -> Tensor:
    """Convert the thesis's 8-parameter vectors to homographies.

    Args:
        params: ``(..., 8)`` homography minus identity, ``h33 = 1``.

    Returns:
        ``(..., 3, 3)`` homographies, in whatever coordinates the parameters were expressed in.
    """
    _check_last_dim(params, 8, "params")
    ones = torch.ones_like(params[..., :1])
    flat = torch.cat([params, ones], dim=-1)
    eye = torch.eye(3, dtype=params.dtype, device=params.device).reshape(9)
    eye[8] = 0.0
    return (flat + eye).reshape(params.shape[:-1] + (3, 3))


def homography_to_params(dst_homo_src: Tensor) -> Tensor:
    """Convert homographies to the thesis's 8-parameter vectors (normalised so that ``h33 = 1``).

    Args:
        dst_homo_src: ``(..., 3, 3)``.

    Returns:
        ``(..., 8)``.
    """
    check_homography(dst_homo_src)
    h = dst_homo_src / dst_homo_src[..., 2:3, 2:3]
    eye = torch.eye(3, dtype=h.dtype, device=h.device)
    return (h - eye).flatten(-2)[..., :8].contiguous()


def image_corners(height: int, width: int, dtype: torch.dtype = torch.float32,
                  device: torch.device = torch.device("cpu")) -> Tensor:
    """Pixel coordinates ``(4, 2)`` of the corner pixel centres: TL, TR, BR, BL."""
    w, h = float(width - 1), float(height - 1)
    return torch.tensor([[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]], dtype=dtype, device=device)


def normalized_corners(dtype: torch.dtype = torch.float32,
                       device: torch.device = torch.device("cpu")) -> Tensor:
    """Normalised coordinates ``(4, 2)`` of the image corners: TL, TR, BR, BL."""
    return torch.tensor([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]], dtype=dtype, device=device)


def transform_points(dst_homo_src: Tensor, points_src: Tensor) -> Tensor:
    """Apply homographies ``(..., 3, 3)`` to points ``(..., N, 2)``; returns ``(..., N, 2)`` in ``dst``."""
    ones = torch.ones_like(points_src[..., :1])
    homog = torch.cat([points_src, ones], dim=-1)
    mapped = homog @ dst_homo_src.transpose(-1, -2)
    return mapped[..., :2] / mapped[..., 2:3]


def corners_to_homography(corner_offsets: Tensor, corners_src: Tensor) -> Tensor:
    """Homographies from 4-point corner displacements.

    Args:
        corner_offsets: ``(B, 4, 2)`` displacement of each corner from ``src`` to ``dst``.
        corners_src: ``(4, 2)`` or ``(B, 4, 2)`` corner coordinates in ``src`` (see :func:`image_corners`
            and :func:`normalized_corners`).

    Returns:
        ``(B, 3, 3)`` ``dst_homo_src`` in the coordinates of ``corners_src``.
    """
    _check_last_dim(corner_offsets, 2, "corner_offsets")
    if corner_offsets.dim() != 3 or corner_offsets.shape[1] != 4:
        raise ValueError(f"corner_offsets must have shape (B, 4, 2), got {list(corner_offsets.shape)}")
    src = corners_src.to(corner_offsets).expand_as(corner_offsets)
    return get_perspective_transform(src, src + corner_offsets)


def homography_to_corners(dst_homo_src: Tensor, corners_src: Tensor) -> Tensor:
    """4-point corner displacements ``(..., 4, 2)`` of homographies ``(..., 3, 3)``."""
    check_homography(dst_homo_src)
    src = corners_src.to(dst_homo_src)
    src = src.expand(dst_homo_src.shape[:-2] + src.shape[-2:])
    return transform_points(dst_homo_src, src) - src


def pixel_to_normalized(dst_homo_src: Tensor, height: int, width: int) -> Tensor:
    """Pixel-coordinate homographies ``(B, 3, 3)`` of an ``height x width`` image to normalised ones."""
    size = torch.tensor([height, width], dtype=dst_homo_src.dtype, device=dst_homo_src.device)
    return normalize_homography(dst_homo_src, size, size)


def normalized_to_pixel(dst_homo_src_norm: Tensor, height: int, width: int) -> Tensor:
    """Normalised homographies ``(B, 3, 3)`` to pixel coordinates of an ``height x width`` image."""
    size = torch.tensor([height, width], dtype=dst_homo_src_norm.dtype, device=dst_homo_src_norm.device)
    return denormalize_homography(dst_homo_src_norm, size, size)


def axis_affine(sx: float, tx: float, sy: float, ty: float, like: Tensor) -> Tensor:
    """``[[sx, 0, tx], [0, sy, ty], [0, 0, 1]]`` in the dtype and on the device of ``like`` (scriptable)."""
    # fill_ keeps the Python float's double precision: under TorchScript, item assignment and
    # torch.tensor(list) go through float32, which would cost float64 paths 1e-9 relative error
    m = torch.eye(3, dtype=like.dtype, device=like.device)
    m[0, 0].fill_(sx)
    m[0, 2].fill_(tx)
    m[1, 1].fill_(sy)
    m[1, 2].fill_(ty)
    return m


def pixel_from_normalized_matrix(height: int, width: int, like: Tensor) -> Tensor:
    """``(3, 3)`` matrix taking normalised coordinates (``align_corners=True``) to pixel coordinates."""
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    return axis_affine(cx, cx, cy, cy, like)


def normalized_from_pixel_matrix(height: int, width: int, like: Tensor) -> Tensor:
    """``(3, 3)`` inverse of :func:`pixel_from_normalized_matrix`."""
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    return axis_affine(1.0 / cx, -1.0, 1.0 / cy, -1.0, like)


def compose(a_homo_b: Tensor, b_homo_c: Tensor) -> Tensor:
    """``a_homo_c = a_homo_b @ b_homo_c`` (broadcasting over leading dimensions)."""
    return a_homo_b @ b_homo_c


def invert(dst_homo_src: Tensor) -> Tensor:
    """``src_homo_dst``: the inverse of a non-singular homography ``(..., 3, 3)``."""
    check_homography(dst_homo_src)
    return torch.linalg.inv(dst_homo_src)


def _center_matrix(cx: float, cy: float, like: Tensor) -> Tuple[Tensor, Tensor]:
    to_center = torch.eye(3, dtype=like.dtype, device=like.device)
    to_center[0, 2] = -cx
    to_center[1, 2] = -cy
    from_center = torch.eye(3, dtype=like.dtype, device=like.device)
    from_center[0, 2] = cx
    from_center[1, 2] = cy
    return to_center, from_center


def homography_to_translation(dst_homo_src: Tensor, height: int, width: int) -> Tensor:
    """Project homographies to translation only: the displacement ``(..., 2)`` (dx, dy) of the image centre.

    Taking the centre (not the origin) keeps a rotation about the centre from showing up as a translation.
    """
    check_homography(dst_homo_src)
    center = torch.tensor([[(width - 1) / 2.0, (height - 1) / 2.0]], dtype=dst_homo_src.dtype,
                          device=dst_homo_src.device)
    center = center.expand(dst_homo_src.shape[:-2] + (1, 2))
    return (transform_points(dst_homo_src, center) - center)[..., 0, :]


def translation_to_homography(translation: Tensor) -> Tensor:
    """Translation vectors ``(..., 2)`` to homographies ``(..., 3, 3)``."""
    _check_last_dim(translation, 2, "translation")
    eye = torch.eye(3, dtype=translation.dtype, device=translation.device)
    out = eye.expand(translation.shape[:-1] + (3, 3)).clone()
    out[..., 0, 2] = translation[..., 0]
    out[..., 1, 2] = translation[..., 1]
    return out


def homography_to_similarity(dst_homo_src: Tensor, height: int, width: int) -> Tensor:
    """Project homographies to similarities about the image centre.

    Returns:
        ``(..., 4)``: ``(log_scale, angle_rad, dx, dy)``, with ``dx, dy`` the displacement of the centre.
        The log of the scale is used so that averaging scales is symmetric (2x and 0.5x cancel).
    """
    check_homography(dst_homo_src)
    to_center, from_center = _center_matrix((width - 1) / 2.0, (height - 1) / 2.0, dst_homo_src)
    h = from_center.inverse() @ dst_homo_src @ to_center.inverse()
    h = h / h[..., 2:3, 2:3]
    a, b = h[..., 0, 0], h[..., 0, 1]
    c, d = h[..., 1, 0], h[..., 1, 1]
    # closest similarity [[s cos, -s sin], [s sin, s cos]] to the affine 2x2 block in the Frobenius sense
    sc = 0.5 * (a + d)
    ss = 0.5 * (c - b)
    scale = torch.sqrt(sc * sc + ss * ss)
    angle = torch.atan2(ss, sc)
    return torch.stack([torch.log(scale), angle, h[..., 0, 2], h[..., 1, 2]], dim=-1)


def similarity_to_homography(similarity: Tensor, height: int, width: int) -> Tensor:
    """Inverse of :func:`homography_to_similarity`: ``(..., 4)`` to pixel homographies ``(..., 3, 3)``."""
    _check_last_dim(similarity, 4, "similarity")
    scale = torch.exp(similarity[..., 0])
    cos = scale * torch.cos(similarity[..., 1])
    sin = scale * torch.sin(similarity[..., 1])
    zeros = torch.zeros_like(cos)
    ones = torch.ones_like(cos)
    rows = [
        torch.stack([cos, -sin, similarity[..., 2]], dim=-1),
        torch.stack([sin, cos, similarity[..., 3]], dim=-1),
        torch.stack([zeros, zeros, ones], dim=-1),
    ]
    centered = torch.stack(rows, dim=-2)
    to_center, from_center = _center_matrix((width - 1) / 2.0, (height - 1) / 2.0, similarity)
    return from_center @ centered @ to_center


def homography_scale(dst_homo_src: Tensor) -> Tensor:
    """Area scale factor ``sqrt(|det A|)`` ``(...)`` of the affine 2x2 block of normalised homographies."""
    h = dst_homo_src / dst_homo_src[..., 2:3, 2:3]
    return torch.sqrt(torch.abs(torch.linalg.det(h[..., :2, :2])))


def degrees_to_radians(deg: float) -> float:
    """Degrees to radians (helper for configuration values)."""
    return deg * math.pi / 180.0
