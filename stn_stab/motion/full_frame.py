"""The whole frame as the refinement sees it: size, preparation, packing and coordinate conversions.

The localisation network sees the centred 4:3 crop (thesis Fig. 4.3). On wide frames a large object moving
through the centre can fill that crop, and the network and a refinement on the same crop follow the object
instead of the camera. The direct refinement (:func:`stn_stab.motion.refine.dominant_motion_refine`) can
instead run on the *whole* frame, scaled like the network's crop (the crop becomes a centred 160x120 window
of it), so that the static background outside the crop takes part.

Both images of a frame travel as one tensor (:func:`pack_prepared`), so that callers which prepare frames
once and pair them later (streaming, online) keep slicing a single tensor along its first dimension:

* wide frames (``W / H >= 4 / 3``): ``[network input | whole frame]`` side by side, ``(B, 1, 120, 160 + Wf)``;
* tall frames: stacked, ``(B, 1, 120 + Hf, 160)``.

The layout follows from the shape alone (width > 160: side by side; else stacked; ``Hf >= 120``).
"""

from typing import Tuple

import torch
import torch.nn.functional as F
from torch import Tensor

from stn_stab.geometry import axis_affine, normalized_from_pixel_matrix, pixel_from_normalized_matrix
from stn_stab.motion.localization import prepare_frames


def full_frame_size(height: int, width: int) -> Tuple[int, int]:
    """``(Hf, Wf)``: the whole ``height x width`` frame at the network's scale (its 4:3 crop -> 160x120)."""
    if width * 3 >= height * 4:
        return 120, max(int(round(width * 120.0 / height)), 160)
    return max(int(round(height * 160.0 / width)), 120), 160


def local_contrast_normalize(images: Tensor, window: int = 9, eps: float = 0.1) -> Tensor:
    """Subtract the local mean and divide by the local standard deviation (``window`` px box).

    Faint but textured background (a road, a wall) then weighs as much in the photometric error as the
    high-contrast edges of a foreground object, which is what lets the refinement follow the background.
    ``eps`` (in units of the input's values) keeps flat regions from amplifying noise.

    Args:
        images: ``(B, 1, H, W)``.
        window: odd box size in pixels.
        eps: added to the local standard deviation.

    Returns:
        ``(B, 1, H, W)``.
    """
    pad = window // 2
    padded = F.pad(images, [pad, pad, pad, pad], mode="replicate")
    # the image and its square in one pass (the square of the padded image is the padded square)
    moments = _box_mean(torch.cat([padded, padded * padded], dim=1), window)
    channels = images.shape[1]
    mean, mean_sq = moments[:, :channels], moments[:, channels:]
    std = (mean_sq - mean * mean).clamp_min(0.0).add(1e-12).sqrt()
    return (images - mean) / (std + eps)


def _box_mean(images: Tensor, window: int) -> Tensor:
    """Mean over ``window x window`` boxes (no padding), per channel, from running sums.

    Separable and O(1) per pixel: a row of box sums is the difference of two running sums, and so is a
    column. On the CPU this is much faster than ``avg_pool2d`` with a 9x9 kernel (which dominated the
    whole-frame preparation) and than two grouped 1-D convolutions. The running sums run
    over at most a row or column of the small whole-frame image, so float32 keeps ~1e-7 of the values.
    """
    sums = F.pad(images, [1, 0, 0, 0]).cumsum(dim=-1)
    rows = sums[..., window:] - sums[..., :-window]
    sums = F.pad(rows, [0, 0, 1, 0]).cumsum(dim=-2)
    return (sums[..., window:, :] - sums[..., :-window, :]) / float(window * window)


def prepare_full_frames(frames: Tensor, window: int = 9, eps: float = 0.1) -> Tensor:
    """The refinement's whole-frame input ``(B, 1, Hf, Wf)`` (:func:`full_frame_size`) for ``(B, C, H, W)``.

    Grey, area-resized keeping the aspect ratio, standardised, then :func:`local_contrast_normalize`.
    """
    if frames.dim() != 4:
        raise ValueError(f"frames must have shape (B, C, H, W), got {frames.shape}")
    x = frames
    if x.shape[1] == 3:
        weights = torch.tensor([0.299, 0.587, 0.114], dtype=x.dtype, device=x.device)
        x = (x * weights.view(1, 3, 1, 1)).sum(dim=1, keepdim=True)
    elif x.shape[1] != 1:
        raise ValueError(f"frames must have 1 or 3 channels, got {x.shape[1]}")
    full_h, full_w = full_frame_size(x.shape[-2], x.shape[-1])
    if full_h != x.shape[-2] or full_w != x.shape[-1]:
        x = F.interpolate(x, size=[full_h, full_w], mode="bilinear", align_corners=False,
                          antialias=full_h < x.shape[-2])
    x = (x - x.mean(dim=(2, 3), keepdim=True)) / (x.std(dim=(2, 3), keepdim=True) + 1e-3)
    return local_contrast_normalize(x, window, eps)


def pack_prepared(net_prepared: Tensor, full_prepared: Tensor) -> Tensor:
    """One tensor holding the network input ``(B, 1, 120, 160)`` and the whole frame ``(B, 1, Hf, Wf)``."""
    if full_prepared.shape[-2] == 120 and full_prepared.shape[-1] > 160:
        return torch.cat([net_prepared, full_prepared], dim=3)
    return torch.cat([net_prepared, full_prepared], dim=2)


def unpack_prepared(packed: Tensor) -> Tuple[Tensor, Tensor]:
    """Inverse of :func:`pack_prepared`: ``(network input (B, 1, 120, 160), whole frame (B, 1, Hf, Wf))``."""
    if packed.shape[-1] > 160:
        return packed[:, :, :, :160], packed[:, :, :, 160:]
    if packed.shape[-2] < 240:
        raise ValueError(f"not a packed network + whole-frame input: {packed.shape}")
    return packed[:, :, :120, :], packed[:, :, 120:, :]


def crop_to_full_normalized(ref_homo_cur_norm: Tensor, full_height: int, full_width: int) -> Tensor:
    """Homographies ``(B, 3, 3)`` in the network crop's normalised coordinates to the whole frame's.

    The crop is taken as the centred 160x120 window of the ``full_height x full_width`` image; that is exact up
    to the rounding of the crop box (below 0.2 % in scale), which only affects the refinement's start.
    """
    like = ref_homo_cur_norm
    offset = axis_affine(1.0, (full_width - 160) / 2.0, 1.0, (full_height - 120) / 2.0, like)
    full_from_crop = normalized_from_pixel_matrix(full_height, full_width, like) @ offset @ \
        pixel_from_normalized_matrix(120, 160, like)
    return full_from_crop @ ref_homo_cur_norm @ torch.linalg.inv(full_from_crop)


def full_normalized_to_frame_pixels(ref_homo_cur_norm: Tensor, height: int, width: int) -> Tensor:
    """Homographies ``(B, 3, 3)`` in the whole-frame image's normalised coordinates to frame pixels (exact).

    Args:
        ref_homo_cur_norm: ``(B, 3, 3)`` acting on normalised coordinates of the :func:`full_frame_size` image.
        height: frame height in pixels.
        width: frame width in pixels.
    """
    full_h, full_w = full_frame_size(height, width)
    # resize with align_corners=False: frame pixel = s * (small pixel + 0.5) - 0.5
    sx = width / float(full_w)
    sy = height / float(full_h)
    pix_from_norm = axis_affine(sx * (full_w - 1) / 2.0, sx * full_w / 2.0 - 0.5,
                                sy * (full_h - 1) / 2.0, sy * full_h / 2.0 - 0.5, ref_homo_cur_norm)
    return pix_from_norm @ ref_homo_cur_norm @ torch.linalg.inv(pix_from_norm)


def prepare_packed(frames: Tensor) -> Tensor:
    """Network input and whole frame of ``(B, C, H, W)`` frames, packed (:func:`pack_prepared`)."""
    return pack_prepared(prepare_frames(frames), prepare_full_frames(frames))
