"""Border crop that hides the black borders left by warping or translating (thesis Ch. 5 and 6)."""

from __future__ import annotations

import math
from typing import Tuple

from torch import Tensor, nn


def _check_ratio(ratio: float) -> None:
    if not (ratio >= 0.0 and ratio < 1.0):  # also rejects NaN
        raise ValueError(f"ratio must be in [0, 1), got {ratio}")


def _crop_window(size: int, ratio: float, even: bool) -> Tuple[int, int]:
    """``(start, length)`` of the kept window along one axis of ``size`` pixels."""
    # ratio * size / 2 is often an integer in exact arithmetic that floats land just below: add some slack
    margin = int(math.floor(ratio * size / 2.0 + 1e-9))
    length = size - 2 * margin
    if even and length % 2 == 1:
        length -= 1  # the extra pixel comes off the bottom / right side
    if length <= 0:
        raise ValueError(f"cropping ratio {ratio} of {size} pixels (even={even}) leaves nothing")
    return margin, length


def crop_size(height: int, width: int, ratio: float = 0.1, even: bool = True) -> Tuple[int, int]:
    """Output ``(height, width)`` of :func:`border_crop` for a ``height x width`` frame.

    Each side loses ``floor(ratio / 2 * size)`` pixels (left and right for the width, top and bottom for
    the height); with ``even=True`` one more row / column is dropped from the bottom / right when the result
    would be odd (H.264 ``yuv420p`` needs even sizes). E.g. ``1280 x 720`` with ``ratio=0.1`` gives
    ``1152 x 648``.

    Raises:
        ValueError: ``ratio`` outside ``[0, 1)``, a non-positive size, or nothing left after cropping.
    """
    _check_ratio(ratio)
    if height <= 0 or width <= 0:
        raise ValueError(f"height and width must be positive, got {height} x {width}")
    out_height = _crop_window(height, ratio, even)[1]
    out_width = _crop_window(width, ratio, even)[1]
    return out_height, out_width


def crop_box(height: int, width: int, ratio: float = 0.1, even: bool = True) -> Tuple[int, int, int, int]:
    """``(top, left, out_height, out_width)`` of the window :func:`border_crop` keeps, in pixels of the frame.

    The window's pixel centres span ``[left, left + out_width - 1] x [top, top + out_height - 1]``; with
    ``even=True`` the right / bottom margin is one pixel wider than the left / top one when the size was odd.

    Raises:
        ValueError: as :func:`crop_size`.
    """
    _check_ratio(ratio)
    if height <= 0 or width <= 0:
        raise ValueError(f"height and width must be positive, got {height} x {width}")
    top, out_height = _crop_window(height, ratio, even)
    left, out_width = _crop_window(width, ratio, even)
    return top, left, out_height, out_width


def border_crop(frames: Tensor, ratio: float = 0.1, even: bool = True) -> Tensor:
    """Crop ``ratio`` of the width and of the height in total, half from each side.

    The default ``ratio=0.1`` removes 5 % at the left, right, top and bottom, as in thesis Ch. 5 and 6. See
    :func:`crop_size` for the rounding of the crop size.

    Args:
        frames: ``(..., H, W)`` tensor of any dtype.
        ratio: fraction of each dimension removed in total, in ``[0, 1)``.
        even: make the output height and width even.

    Returns:
        ``(..., h, w)`` with ``(h, w) = crop_size(H, W, ratio, even)``: a view of ``frames`` (call
        ``.contiguous()`` if you need a compact copy).

    Raises:
        TypeError: ``frames`` is not a tensor.
        ValueError: fewer than two dimensions, ``ratio`` outside ``[0, 1)``, or nothing left after cropping.
    """
    if not isinstance(frames, Tensor):
        raise TypeError(f"frames must be a torch.Tensor, got {type(frames)}")
    if frames.dim() < 2:
        raise ValueError(f"frames must have shape (..., H, W), got {frames.shape}")
    _check_ratio(ratio)
    top, out_height = _crop_window(frames.shape[-2], ratio, even)
    left, out_width = _crop_window(frames.shape[-1], ratio, even)
    return frames[..., top : top + out_height, left : left + out_width]


class BorderCrop(nn.Module):
    """Module form of :func:`border_crop`.

    Args:
        ratio: fraction of each dimension removed in total (half per side), in ``[0, 1)``.
        even: make the output height and width even.

    Shape:
        - frames: ``(..., H, W)``.
        - output: ``(..., h, w)`` with ``(h, w) = crop_size(H, W, ratio, even)``.

    Example:
        >>> import torch
        >>> BorderCrop(0.1)(torch.rand(2, 3, 720, 1280)).shape
        torch.Size([2, 3, 648, 1152])
    """

    def __init__(self, ratio: float = 0.1, even: bool = True) -> None:
        super().__init__()
        _check_ratio(ratio)
        self.ratio = float(ratio)
        self.even = bool(even)

    def forward(self, frames: Tensor) -> Tensor:
        return border_crop(frames, self.ratio, self.even)

    def extra_repr(self) -> str:
        return f"ratio={self.ratio}, even={self.even}"


def crop_offset(height: int, width: int, ratio: float) -> Tuple[int, int, int, int]:
    """``(top, left, out_h, out_w)`` of the centred border crop (same rounding as :func:`crop_size`)."""
    out_h, out_w = crop_size(height, width, ratio, True)
    top = int(ratio / 2.0 * height + 1e-9)
    left = int(ratio / 2.0 * width + 1e-9)
    return top, left, out_h, out_w
