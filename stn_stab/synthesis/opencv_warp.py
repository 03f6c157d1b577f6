"""The homography warp on uint8 frames with OpenCV: the CLI's fast CPU path for rendering (not differentiable).

:func:`stn_stab.synthesis.homography_warp` samples float frames with torch, which keeps the stabiliser one
differentiable graph. A file-to-file run on the CPU needs none of that; ``cv2.warpPerspective`` on the decoded
uint8 frames gives the same pixels (bilinear, black outside; OpenCV interpolates with 1/32-pixel fixed-point
weights, so values differ by at most a few grey levels) several times faster, without float copies of the frames.
"""

from typing import Tuple

import cv2
import numpy as np
import torch
from torch import Tensor


def warp_perspective_uint8(frames: Tensor, dst_homo_src: Tensor, dsize: Tuple[int, int]) -> Tensor:
    """Warp uint8 frames by pixel homographies, as :func:`~stn_stab.synthesis.homography_warp` (bilinear, zeros).

    Args:
        frames: ``(B, C, H, W)`` uint8 frames on the CPU, ``C`` 1 or 3.
        dst_homo_src: ``(B, 3, 3)`` homographies in pixel coordinates mapping points of the input frame to the
            output frame (``cv2.warpPerspective`` convention, without ``WARP_INVERSE_MAP``).
        dsize: output ``(height, width)``.

    Returns:
        ``(B, C, height, width)`` uint8 frames.

    Raises:
        TypeError: ``frames`` is not a uint8 CPU tensor.
        ValueError: bad shapes or batch sizes, or a non-positive ``dsize``.
    """
    if not isinstance(frames, Tensor) or frames.dtype != torch.uint8 or frames.device.type != "cpu":
        raise TypeError("frames must be a uint8 tensor on the CPU")
    if frames.dim() != 4 or frames.shape[1] not in (1, 3):
        raise ValueError(f"frames must have shape (B, C, H, W) with C in (1, 3), got {list(frames.shape)}")
    if dst_homo_src.shape != (frames.shape[0], 3, 3):
        raise ValueError(f"dst_homo_src must have shape ({frames.shape[0]}, 3, 3), got {list(dst_homo_src.shape)}")
    out_h, out_w = int(dsize[0]), int(dsize[1])
    if out_h < 1 or out_w < 1:
        raise ValueError(f"dsize must be positive, got {dsize}")
    images = frames.permute(0, 2, 3, 1).numpy()  # (B, H, W, C) view; OpenCV reads the strides it needs
    matrices = dst_homo_src.detach().to(device="cpu", dtype=torch.float64).numpy()
    out = np.empty((frames.shape[0], out_h, out_w, frames.shape[1]), dtype=np.uint8)
    for i in range(frames.shape[0]):
        warped = cv2.warpPerspective(np.ascontiguousarray(images[i]), matrices[i], (out_w, out_h),
                                     flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        out[i] = warped.reshape(out_h, out_w, frames.shape[1])
    return torch.from_numpy(out).permute(0, 3, 1, 2)
