"""Whole-pixel frame translation without interpolation (the translation-based synthesis of thesis Ch. 6)."""

from __future__ import annotations

from typing import List

import torch
from torch import Tensor, nn

from stn_stab.checks import check_finite


def integer_translate(frames: Tensor, shift: Tensor) -> Tensor:
    r"""Move each frame by a whole number of pixels, padding with zeros and cropping the opposite side.

    ``output[b, :, y, x] = frames[b, :, y - dy, x - dx]`` where ``(y - dy, x - dx)`` lies inside the frame
    and ``0`` elsewhere, with ``(dx, dy) = round(shift[b])``: positive ``dx`` moves the content right,
    positive ``dy`` down (the pixel-coordinate translation ``dst = src + (dx, dy)``). Output pixels are exact
    copies of input pixels (no interpolation, hence no blur), which is the point of thesis Ch. 6. A shift of
    at least the frame size in either axis gives an all-zero frame.

    Rounding: ``torch.round``, i.e. to the nearest integer with ties to even (``0.5 -> 0``, ``1.5 -> 2``,
    ``-0.5 -> 0``, ``-1.5 -> -2``). Integer shifts are used as they are.

    Gradients: differentiable with respect to ``frames`` (each output pixel is a copy or a zero). The output
    is piecewise constant in ``shift``, so its derivative there is zero almost everywhere; no graph edge is
    built to ``shift`` at all (``shift.grad`` stays ``None``).

    Args:
        frames: ``(B, C, H, W)`` frames of any dtype (``uint8`` included).
        shift: ``(B, 2)`` translations ``(dx, dy)`` in pixels, floating point or integer.

    Returns:
        ``(B, C, H, W)`` translated frames, same dtype and device as ``frames``.

    Raises:
        TypeError: ``frames`` or ``shift`` is not a tensor, or ``shift`` is boolean/complex.
        ValueError: bad shapes, mismatched batch sizes, or NaN/inf in ``shift``.
    """
    if not isinstance(frames, Tensor):
        raise TypeError(f"frames must be a torch.Tensor, got {type(frames)}")
    if not isinstance(shift, Tensor):
        raise TypeError(f"shift must be a torch.Tensor, got {type(shift)}")
    if shift.dtype == torch.bool or shift.is_complex():
        raise TypeError(f"shift must be a real floating-point or integer tensor, got {shift.dtype}")
    if frames.dim() != 4:
        raise ValueError(f"frames must have shape (B, C, H, W), got {frames.shape}")
    if shift.dim() != 2 or shift.shape[1] != 2:
        raise ValueError(f"shift must have shape (B, 2), got {shift.shape}")
    if shift.shape[0] != frames.shape[0]:
        raise ValueError(f"batch sizes differ: frames has {frames.shape[0]}, shift has {shift.shape[0]}")
    if shift.is_floating_point():
        check_finite(shift, "shift contains NaN or inf")
        shift = whole_pixel_shift(shift, frames.shape[-2], frames.shape[-1])
    if not torch.jit.is_scripting():
        if torch.compiler.is_exporting():
            # torch.export cannot slice by values read from a tensor: gather instead (same result)
            return _translate_by_gather(frames, shift.to(torch.int64))
    height, width = frames.shape[-2], frames.shape[-1]
    # One host transfer for the whole batch; each frame is then a single strided slice copy (memory bound).
    shifts: List[List[int]] = shift.detach().to(device=torch.device("cpu"), dtype=torch.int64).tolist()
    out = torch.zeros_like(frames)
    for b in range(len(shifts)):
        dx, dy = shifts[b][0], shifts[b][1]
        # destination window [y0, y1) x [x0, x1) reads source window [y0 - dy, y1 - dy) x [x0 - dx, x1 - dx)
        x0, x1 = max(dx, 0), min(width + dx, width)
        y0, y1 = max(dy, 0), min(height + dy, height)
        if x1 > x0 and y1 > y0:
            out[b, :, y0:y1, x0:x1] = frames[b, :, y0 - dy : y1 - dy, x0 - dx : x1 - dx]
    return out


def whole_pixel_shift(shift: Tensor, height: int, width: int) -> Tensor:
    """Float shifts ``(B, 2)`` rounded as :func:`integer_translate` rounds them (``torch.round``, ties to even).

    Beyond the frame size the output is all zeros anyway; clamping to ``max(height, width)`` keeps huge floats
    within int64.
    """
    bound = max(height, width)
    return torch.clamp(torch.round(shift), -bound, bound)


def _translate_by_gather(frames: Tensor, shift: Tensor) -> Tensor:
    """:func:`integer_translate` by index gathering, ``shift`` ``(B, 2)`` int64: no value-dependent shapes."""
    batch, channels, height, width = frames.shape
    src_y = torch.arange(height, device=frames.device)[None, :] - shift[:, 1:2]  # (B, H)
    src_x = torch.arange(width, device=frames.device)[None, :] - shift[:, 0:1]  # (B, W)
    inside = (((src_y >= 0) & (src_y < height))[:, None, :, None]
              & ((src_x >= 0) & (src_x < width))[:, None, None, :])
    rows = torch.gather(frames, 2, src_y.clamp(0, height - 1)[:, None, :, None].expand(batch, channels, height,
                                                                                        width))
    moved = torch.gather(rows, 3, src_x.clamp(0, width - 1)[:, None, None, :].expand(batch, channels, height,
                                                                                      width))
    return torch.where(inside, moved, torch.zeros_like(moved))


class IntegerTranslate(nn.Module):
    """Module form of :func:`integer_translate` (no configuration).

    Shape:
        - frames: ``(B, C, H, W)`` any dtype.
        - shift: ``(B, 2)`` ``(dx, dy)`` in pixels, rounded with ``torch.round``.
        - output: ``(B, C, H, W)``.

    Example:
        >>> import torch
        >>> frames = torch.arange(6, dtype=torch.uint8).reshape(1, 1, 2, 3)
        >>> IntegerTranslate()(frames, torch.tensor([[1.0, 0.0]]))
        tensor([[[[0, 0, 1],
                  [0, 3, 4]]]], dtype=torch.uint8)
    """

    def forward(self, frames: Tensor, shift: Tensor) -> Tensor:
        return integer_translate(frames, shift)
