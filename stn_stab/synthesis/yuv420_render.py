"""Render the planned corrections on planar YUV 4:2:0 frames: the CLI's CPU path (not differentiable).

An H.264 file decodes to 4:2:0 YUV, and the encoder takes 4:2:0 YUV. Rendering in RGB costs two colour
conversions per frame and twice the pixels (RGB is 3 bytes per pixel, 4:2:0 is 1.5), which on a 720p clip is
about as much CPU as the stabilisation itself. Here each plane is moved on its own:

* luma at full resolution, exactly as :meth:`StabilizerModule.render` moves an RGB frame: whole-pixel copies
  for ``translate``, ``cv2.warpPerspective`` (bilinear) for ``warp``;
* chroma, stored at half resolution, by the same motion on its own sample grid (:func:`chroma_homography`).
  A whole-pixel luma shift is a half-pixel chroma shift when it is odd: there chroma is interpolated
  bilinearly (the rounded mean of two samples, or of four when both are odd), which the eye cannot see; luma
  stays an exact copy.

Outside the frame the output is black: luma ``black_level`` (16 in the usual limited range, 0 in full range)
and neutral chroma (128), which is what black RGB becomes after the encoder's conversion.

The frames travel as one packed I420 tensor ``(N, H * 3 // 2, W)`` (FFmpeg's ``yuv420p`` layout, as PyAV's
``VideoFrame.to_ndarray()`` gives it): ``H`` rows of luma, then the ``H/2 x W/2`` U plane and the V plane, each
stored as ``H/4`` rows of ``W``. ``H`` and ``W`` must be even.
"""

from typing import Tuple

import cv2
import numpy as np
import torch
from torch import Tensor

from stn_stab.geometry import axis_affine
from stn_stab.synthesis.crop import crop_offset
from stn_stab.synthesis.integer_translate import whole_pixel_shift

#: x offset of chroma sample ``(0, 0)`` in luma pixels: 0 is H.264 / MPEG-2's default ("left") siting; the
#: vertical offset is 0.5 (between the two luma rows) for both common sitings.
CHROMA_SITING_X = 0.0
NEUTRAL_CHROMA = 128


def split_i420(packed: Tensor) -> Tuple[Tensor, Tensor, Tensor]:
    """Views ``(Y (N, H, W), U (N, H/2, W/2), V (N, H/2, W/2))`` of packed I420 frames ``(N, H * 3 // 2, W)``.

    Raises:
        ValueError: not a 3-D tensor, or a height / width that 4:2:0 does not allow.
    """
    if packed.dim() != 3 or packed.shape[1] % 3 != 0 or packed.shape[2] % 2 != 0 or packed.shape[1] == 0:
        raise ValueError(f"packed I420 frames must be (N, H * 3 / 2, W) with H and W even, got {list(packed.shape)}")
    num, rows, width = packed.shape
    height = rows * 2 // 3
    size = (height // 2) * (width // 2)
    flat = packed.reshape(num, -1)  # the chroma planes need not start on a row boundary (H / 2 odd)
    y = packed[:, :height]
    u = flat[:, height * width:height * width + size].reshape(num, height // 2, width // 2)
    v = flat[:, height * width + size:].reshape(num, height // 2, width // 2)
    return y, u, v


def chroma_homography(dst_homo_src: Tensor, siting_x: float = CHROMA_SITING_X) -> Tensor:
    """The same motion on the 4:2:0 chroma grids: ``A^-1 @ dst_homo_src @ A``, ``A`` chroma -> luma pixels.

    Chroma sample ``(i, j)`` sits at luma pixel ``(2 i + siting_x, 2 j + 0.5)`` in both frames.

    Args:
        dst_homo_src: ``(N, 3, 3)`` pixel homographies mapping input luma pixels to output luma pixels.
        siting_x: horizontal chroma siting in luma pixels (0: left, H.264's default; 0.5: centre).

    Returns:
        ``(N, 3, 3)`` homographies mapping input chroma samples to output chroma samples.
    """
    luma_from_chroma = axis_affine(2.0, siting_x, 2.0, 0.5, dst_homo_src)
    return torch.linalg.inv(luma_from_chroma) @ dst_homo_src @ luma_from_chroma


def _warp_plane(plane: np.ndarray, matrix: np.ndarray, out: np.ndarray, fill: int) -> None:
    # into `out` (a view of the packed output frame): no copy afterwards
    cv2.warpPerspective(plane, matrix, (out.shape[1], out.shape[0]), dst=out, flags=cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_CONSTANT, borderValue=fill)


def _shift_plane(plane: np.ndarray, dx: int, dy: int, top: int, left: int, out: np.ndarray, fill: int) -> None:
    # out[y, x] = plane[y + top - dy, x + left - dx] where inside, else fill (integer_translate, then the crop)
    out_h, out_w = out.shape
    height, width = plane.shape
    src_y, src_x = top - dy, left - dx
    y0, y1 = max(0, -src_y), min(out_h, height - src_y)
    x0, x1 = max(0, -src_x), min(out_w, width - src_x)
    if y1 <= y0 or x1 <= x0:
        out.fill(fill)
        return
    out[y0:y1, x0:x1] = plane[y0 + src_y:y1 + src_y, x0 + src_x:x1 + src_x]
    out[:y0].fill(fill)
    out[y1:].fill(fill)
    out[y0:y1, :x0].fill(fill)
    out[y0:y1, x1:].fill(fill)


def _half_shift_plane(plane: np.ndarray, dx2: int, dy2: int, out: np.ndarray, fill: int) -> None:
    # out[y, x] = plane[y - dy2 / 2, x - dx2 / 2], bilinear, fill outside: a shift by half samples (a whole-pixel
    # luma shift on the chroma grid). An odd half is the rounded mean of the two neighbouring samples (of four
    # when both are odd); cv2.warpPerspective gives the same up to 1 (its coordinates carry float noise), in
    # several times the time
    odd_x, odd_y = dx2 % 2, dy2 % 2
    if not (odd_x or odd_y):
        _shift_plane(plane, dx2 // 2, dy2 // 2, 0, 0, out, fill)
        return
    out_h, out_w = out.shape
    # one whole-sample copy, a sample larger where a half is odd; the taps are its shifted views
    taps = np.empty((out_h + odd_y, out_w + odd_x), dtype=np.uint8)
    _shift_plane(plane, dx2 // 2 + odd_x, dy2 // 2 + odd_y, 0, 0, taps, fill)
    if odd_x and odd_y:
        total = taps[:-1, :-1].astype(np.uint16)
        total += taps[:-1, 1:]
        total += taps[1:, :-1]
        total += taps[1:, 1:]
        total += 2
        np.right_shift(total, 2, out=total)
        out[...] = total
        return
    a, b = (taps[:, :-1], taps[:, 1:]) if odd_x else (taps[:-1], taps[1:])
    # (a + b + 1) >> 1 without widening: a | b is a + b - (a & b), and (a ^ b) >> 1 rounds the difference down
    np.bitwise_or(a, b, out=out)
    np.subtract(out, np.right_shift(np.bitwise_xor(a, b), 1), out=out)


def render_i420(packed: Tensor, stable_homo_cur: Tensor, synthesis: str, crop_ratio: float,
                black_level: int = 16) -> Tensor:
    """Move packed I420 frames by their corrections and crop the border, as :meth:`StabilizerModule.render`.

    Args:
        packed: ``(N, H * 3 // 2, W)`` uint8 packed I420 frames on the CPU (see the module docstring).
        stable_homo_cur: ``(N, 3, 3)`` pixel homographies mapping input frame ``t`` to output frame ``t``
            (before the crop), as :meth:`StabilizerModule.plan` returns them.
        synthesis: ``"translate"`` (whole-pixel shifts of luma by the rounded translation) or ``"warp"``.
        crop_ratio: border crop ratio, as the module's ``crop_ratio``; the output size is
            :func:`~stn_stab.synthesis.crop.crop_offset`'s, which is even.
        black_level: luma outside the frame (16: limited range; 0: full range).

    Returns:
        ``(N, H' * 3 // 2, W')`` uint8 packed I420 frames of the cropped size.

    Raises:
        TypeError: ``packed`` is not a uint8 CPU tensor.
        ValueError: bad shapes, an unknown ``synthesis``, or an odd output size.
    """
    if not isinstance(packed, Tensor) or packed.dtype != torch.uint8 or packed.device.type != "cpu":
        raise TypeError("packed must be a uint8 tensor on the CPU")
    y, u, v = split_i420(packed)
    num, height, width = y.shape
    if stable_homo_cur.shape != (num, 3, 3):
        raise ValueError(f"stable_homo_cur must have shape ({num}, 3, 3), got {list(stable_homo_cur.shape)}")
    if synthesis not in ("translate", "warp"):
        raise ValueError(f"synthesis must be 'translate' or 'warp', got {synthesis!r}")
    top, left, out_h, out_w = crop_offset(height, width, crop_ratio)
    if out_h % 2 or out_w % 2:
        raise ValueError(f"the cropped size {out_w}x{out_h} must be even for 4:2:0")
    if synthesis == "translate":
        # the shift as StabilizerModule.render computes it for uint8 frames (float32) and integer_translate
        # rounds it, so that both pick the same whole pixels
        homo32 = stable_homo_cur.detach().to(device="cpu", dtype=torch.float32)
        shift = whole_pixel_shift(homo32[:, :2, 2] / homo32[:, 2:3, 2], height, width)
        # the chroma moves by exactly the luma's whole-pixel shift, cropped: half of it on its grid (the siting
        # cancels out of a translation, chroma_homography)
        shifts = shift.to(torch.int64).tolist()
    else:
        homo = stable_homo_cur.detach().to(device="cpu", dtype=torch.float64)
        cropped = axis_affine(1.0, -float(left), 1.0, -float(top), homo) @ homo
        luma = cropped.numpy()
        chroma = chroma_homography(cropped).numpy()
    y_np, u_np, v_np = y.numpy(), u.numpy(), v.numpy()
    out = torch.empty((num, out_h * 3 // 2, out_w), dtype=torch.uint8)
    out_y, out_u, out_v = (plane.numpy() for plane in split_i420(out))  # views: each plane is written in place
    for i in range(num):
        if synthesis == "translate":
            dx, dy = shifts[i]
            _shift_plane(y_np[i], dx, dy, top, left, out_y[i], black_level)
            _half_shift_plane(u_np[i], dx - left, dy - top, out_u[i], NEUTRAL_CHROMA)
            _half_shift_plane(v_np[i], dx - left, dy - top, out_v[i], NEUTRAL_CHROMA)
        else:
            _warp_plane(y_np[i], luma[i], out_y[i], black_level)
            _warp_plane(u_np[i], chroma[i], out_u[i], NEUTRAL_CHROMA)
            _warp_plane(v_np[i], chroma[i], out_v[i], NEUTRAL_CHROMA)
    return out
