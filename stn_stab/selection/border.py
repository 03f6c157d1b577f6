"""How far a correction pulls the output window outside the input frame (black borders), in pixels."""

import torch
from torch import Tensor

from stn_stab.stabilizer import crop_offset


def border_excess(stable_homo_cur: Tensor, height: int, width: int, crop_ratio: float) -> Tensor:
    """Per frame, the largest distance (px) by which a corner of the output crop lands outside the input frame.

    The renderer shows output pixel ``p`` (full-frame coordinates, inside the centred crop window of
    :func:`~stn_stab.stabilizer.crop_offset`) from input pixel ``stable_homo_cur^-1 p``. Where the four corners of
    the window map inside ``[0, W - 1] x [0, H - 1]`` the (convex) window has no black border; otherwise the
    excess is how far the worst corner falls outside. 0 means no border.

    Args:
        stable_homo_cur: ``(T, 3, 3)`` pixel corrections, input frame ``t`` -> output frame ``t``.
        height: input frame height in pixels.
        width: input frame width in pixels.
        crop_ratio: the border crop of the stabiliser (both sides together).

    Returns:
        ``(T,)`` non-negative excess in pixels, dtype of ``stable_homo_cur``.

    Raises:
        ValueError: ``stable_homo_cur`` is not ``(T, 3, 3)``.
    """
    if stable_homo_cur.dim() != 3 or stable_homo_cur.shape[-2:] != (3, 3):
        raise ValueError(f"stable_homo_cur must be (T, 3, 3), got {list(stable_homo_cur.shape)}")
    top, left, out_h, out_w = crop_offset(height, width, crop_ratio)
    right, bottom = float(left + out_w - 1), float(top + out_h - 1)
    corners = torch.tensor([[left, top, 1.0], [right, top, 1.0], [right, bottom, 1.0], [left, bottom, 1.0]],
                           dtype=stable_homo_cur.dtype, device=stable_homo_cur.device)
    source = torch.einsum("tij,kj->tki", stable_homo_cur.inverse(), corners)
    xy = source[..., :2] / source[..., 2:3]
    low = torch.clamp(-xy, min=0.0)
    high = torch.clamp(xy - torch.tensor([width - 1.0, height - 1.0], dtype=xy.dtype, device=xy.device), min=0.0)
    return torch.maximum(low, high).amax(dim=(1, 2))
