"""Render frames through pixel homographies (the homography-based synthesis of thesis Ch. 5)."""

from __future__ import annotations

from typing import Optional, Tuple

from kornia.geometry.transform import warp_perspective
from torch import Tensor, nn


def _check_modes(mode: str, padding_mode: str) -> None:
    # literal lists: TorchScript cannot read module-level globals
    modes = ["bilinear", "nearest"]
    padding_modes = ["zeros", "border", "reflection"]
    if mode not in modes:
        raise ValueError(f"mode must be one of {modes}, got {mode}")
    if padding_mode not in padding_modes:
        raise ValueError(f"padding_mode must be one of {padding_modes}, got {padding_mode}")


def homography_warp(
    frames: Tensor,
    dst_homo_src: Tensor,
    dsize: Optional[Tuple[int, int]] = None,
    mode: str = "bilinear",
    padding_mode: str = "zeros",
) -> Tensor:
    r"""Warp frames ``src`` into the coordinates of frame ``dst``.

    Output pixel ``x_dst`` takes the value of ``frames`` at :math:`H^{-1} x_{dst}` (interpolated), so
    warping the current frame by ``ref_homo_cur`` aligns it to ``ref``. It is
    :func:`kornia.geometry.transform.warp_perspective` with ``align_corners=True``, i.e. the convention of
    ``cv2.warpPerspective(frame, H, (W, H))`` (without ``WARP_INVERSE_MAP``). Not to be confused with
    Kornia's own ``homography_warp``, which takes a ``dst -> src`` homography in normalised coordinates.

    Args:
        frames: ``(B, C, H, W)`` floating-point frames ``src``.
        dst_homo_src: ``(B, 3, 3)`` floating-point homographies in **pixel** coordinates mapping points of
            ``src`` (the input frame) to ``dst`` (the output frame). Cast to the dtype of ``frames``.
        dsize: output ``(height, width)``; defaults to the input ``(H, W)``.
        mode: interpolation, ``'bilinear'`` or ``'nearest'``.
        padding_mode: value outside the input frame: ``'zeros'`` (black borders), ``'border'`` (replicate the
            edge pixels) or ``'reflection'``.

    Returns:
        ``(B, C, h, w)`` warped frames, ``(h, w) = dsize``, same dtype and device as ``frames``.

    Raises:
        TypeError: ``frames`` or ``dst_homo_src`` is not a floating-point tensor.
        ValueError: bad shapes, mismatched batch sizes, non-positive ``dsize`` or unknown ``mode`` /
            ``padding_mode``.
    """
    if not isinstance(frames, Tensor):
        raise TypeError(f"frames must be a torch.Tensor, got {type(frames)}")
    if not isinstance(dst_homo_src, Tensor):
        raise TypeError(f"dst_homo_src must be a torch.Tensor, got {type(dst_homo_src)}")
    if not frames.is_floating_point():
        raise TypeError(f"frames must be a floating-point tensor, got {frames.dtype}")
    if not dst_homo_src.is_floating_point():
        raise TypeError(f"dst_homo_src must be a floating-point tensor, got {dst_homo_src.dtype}")
    if frames.dim() != 4:
        raise ValueError(f"frames must have shape (B, C, H, W), got {frames.shape}")
    if dst_homo_src.dim() != 3 or dst_homo_src.shape[1] != 3 or dst_homo_src.shape[2] != 3:
        raise ValueError(f"dst_homo_src must have shape (B, 3, 3), got {dst_homo_src.shape}")
    if dst_homo_src.shape[0] != frames.shape[0]:
        raise ValueError(
            f"batch sizes differ: frames has {frames.shape[0]}, dst_homo_src has {dst_homo_src.shape[0]}"
        )
    _check_modes(mode, padding_mode)
    if dsize is None:
        out_size = (frames.shape[-2], frames.shape[-1])
    else:
        out_size = dsize
    if out_size[0] <= 0 or out_size[1] <= 0:
        raise ValueError(f"dsize must be positive, got {out_size}")
    # Kornia raises on a float64 matrix with float32 frames; the frames' precision is the one that matters.
    homographies = dst_homo_src.to(frames.dtype)
    return warp_perspective(
        frames, homographies, out_size, mode=mode, padding_mode=padding_mode, align_corners=True
    )


class HomographyWarp(nn.Module):
    """Module form of :func:`homography_warp`.

    Args:
        mode: interpolation, ``'bilinear'`` or ``'nearest'``.
        padding_mode: ``'zeros'``, ``'border'`` or ``'reflection'``.

    Shape:
        - frames: ``(B, C, H, W)``; dst_homo_src: ``(B, 3, 3)`` pixel homographies ``src -> dst``.
        - output: ``(B, C, h, w)`` with ``(h, w) = dsize`` (default ``(H, W)``).

    Example:
        >>> import torch
        >>> warp = HomographyWarp(padding_mode="zeros")
        >>> warp(torch.rand(2, 3, 8, 10), torch.eye(3).repeat(2, 1, 1)).shape
        torch.Size([2, 3, 8, 10])
    """

    def __init__(self, mode: str = "bilinear", padding_mode: str = "zeros") -> None:
        super().__init__()
        _check_modes(mode, padding_mode)
        self.mode = mode
        self.padding_mode = padding_mode

    def forward(
        self, frames: Tensor, dst_homo_src: Tensor, dsize: Optional[Tuple[int, int]] = None
    ) -> Tensor:
        return homography_warp(frames, dst_homo_src, dsize, self.mode, self.padding_mode)

    def extra_repr(self) -> str:
        return f"mode={self.mode!r}, padding_mode={self.padding_mode!r}"
