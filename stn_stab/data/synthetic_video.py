r"""Algorithm 1, "Unsteady Video Production": stable clips shaken with known motion, plus the oracle undo.

Every stable frame :math:`t` is warped by its shake ``shaky_homo_stable[t]`` (:mod:`stn_stab.data.jitter`):
bilinear, with zeros outside the frame, which leaves black borders. Both the unstable frames and the stable
("ground-truth") frames are then centre-cropped by ``crop_ratio`` ("to maintain resolution consistency between
GT and unstable videos, we also crop the GT frames"). The homographies are returned in the full frame's
pixel coordinates and in the cropped frame's, where
``unstable[t] = warp(ground_truth[t], shaky_homo_stable_cropped[t])`` holds wherever the full frame had
content.

:func:`shake_frames` does the same on a stream of frames, so a long video never has to sit in memory, and
:func:`undo_shake` restores the stable frames from the unstable ones with the true motion: the upper bound of
any stabiliser's full-reference quality.
"""

from typing import Iterable, Iterator, NamedTuple, Optional, Tuple, Union

import torch
from kornia.geometry.transform import warp_perspective
from torch import Tensor, nn

from stn_stab.data.jitter import random_shake_path, shake_to_homography
from stn_stab.geometry import axis_affine, check_homography

__all__ = ["SyntheticPair", "crop_window", "make_unsteady_video", "shake_frames", "undo_shake",
           "UnsteadyVideo", "UndoShake"]


class SyntheticPair(NamedTuple):
    """A synthetic stable/unstable clip pair with its motion parameters (the dataset's GT and PR data).

    Attributes:
        unstable: ``(T, C, H', W')`` the shaken frames, cropped.
        ground_truth: ``(T, C, H', W')`` the stable frames, cropped the same way.
        shaky_homo_stable: ``(T, 3, 3)`` maps stable-frame pixels to shaky-frame pixels, in full-frame
            coordinates.
        shaky_homo_stable_cropped: ``(T, 3, 3)`` the same in the cropped frames' pixel coordinates.
        shake: ``(T, 4)`` the shake ``(log_scale, angle_rad, dx_frac, dy_frac)`` it was made from.
    """

    unstable: Tensor
    ground_truth: Tensor
    shaky_homo_stable: Tensor
    shaky_homo_stable_cropped: Tensor
    shake: Tensor


def crop_window(height: int, width: int, crop_ratio: float) -> Tuple[int, int, int, int]:
    """The centred crop that removes ``crop_ratio`` of each dimension (half on each side).

    The cropped size is rounded down to even numbers (video encoders need them), so a little more than
    ``crop_ratio`` may go. ``crop_ratio=0`` keeps the whole frame, whatever its size.

    Returns:
        ``(top, left, cropped_height, cropped_width)`` in pixels.
    """
    if not 0.0 <= crop_ratio < 1.0:
        raise ValueError(f"crop_ratio must be in [0, 1), got {crop_ratio}")
    if crop_ratio == 0.0:
        return 0, 0, height, width
    out_h = 2 * int((height * (1.0 - crop_ratio)) // 2)
    out_w = 2 * int((width * (1.0 - crop_ratio)) // 2)
    if out_h < 2 or out_w < 2:
        raise ValueError(f"crop_ratio {crop_ratio} leaves nothing of a {height}x{width} frame")
    return (height - out_h) // 2, (width - out_w) // 2, out_h, out_w


def _check_frames(frames: Tensor, name: str) -> None:
    if not isinstance(frames, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(frames).__name__}")
    if not frames.is_floating_point():
        raise TypeError(f"{name} must be a floating-point tensor, got {frames.dtype}")
    if frames.dim() != 4:
        raise ValueError(f"{name} must have shape (T, C, H, W), got {list(frames.shape)}")


def _to_cropped(dst_homo_src: Tensor, top: int, left: int) -> Tensor:
    # the motion in the coordinates of a crop with origin (left, top): C H C^-1, C = translate(-left, -top)
    crop_homo_full = axis_affine(1.0, -float(left), 1.0, -float(top), dst_homo_src)
    full_homo_crop = axis_affine(1.0, float(left), 1.0, float(top), dst_homo_src)
    return crop_homo_full @ dst_homo_src @ full_homo_crop


def _shake_batch(stable_frames: Tensor, shake: Tensor, crop_ratio: float,
                 intended: Optional[Tensor] = None) -> SyntheticPair:
    _check_frames(stable_frames, "stable_frames")
    if not isinstance(shake, Tensor):
        raise TypeError(f"shake must be a torch.Tensor, got {type(shake).__name__}")
    if not shake.is_floating_point():
        raise TypeError(f"shake must be a floating-point tensor, got {shake.dtype}")
    if shake.dim() != 2 or shake.shape[1] != 4 or shake.shape[0] != stable_frames.shape[0]:
        raise ValueError(f"shake must have shape (T, 4) with T = {stable_frames.shape[0]} frames, "
                         f"got {list(shake.shape)}")
    height, width = stable_frames.shape[-2], stable_frames.shape[-1]
    top, left, out_h, out_w = crop_window(height, width, crop_ratio)
    shake = shake.to(stable_frames)
    shaky_homo_stable = shake_to_homography(shake, height, width)
    ground_truth = stable_frames
    source_homo = shaky_homo_stable
    if intended is not None:
        # the intended camera motion is part of the ground truth; the shake comes on top of it
        if intended.shape != shake.shape:
            raise ValueError(f"intended must have the shake's shape {list(shake.shape)}, got {list(intended.shape)}")
        intended_homo = shake_to_homography(intended.to(stable_frames), height, width)
        ground_truth = warp_perspective(stable_frames, intended_homo, (height, width), mode="bilinear",
                                        padding_mode="zeros", align_corners=True)
        source_homo = shaky_homo_stable @ intended_homo
    unstable = warp_perspective(stable_frames, source_homo, (height, width), mode="bilinear",
                                padding_mode="zeros", align_corners=True)
    return SyntheticPair(
        unstable[..., top:top + out_h, left:left + out_w],
        ground_truth[..., top:top + out_h, left:left + out_w],
        shaky_homo_stable,
        _to_cropped(shaky_homo_stable, top, left),
        shake,
    )


def make_unsteady_video(stable_frames: Tensor, shake: Union[Tensor, torch.Generator],
                        crop_ratio: float = 0.1) -> SyntheticPair:
    """Shake a stable clip with known motion and crop both clips the same way (Algorithm 1).

    Args:
        stable_frames: ``(T, C, H, W)`` stable frames (any float dtype; values are not assumed in ``[0, 1]``).
        shake: ``(T, 4)`` shake path ``(log_scale, angle_rad, dx_frac, dy_frac)`` (see
            :func:`stn_stab.data.jitter.random_shake_path`), or a ``torch.Generator`` to draw one with that
            function's defaults.
        crop_ratio: fraction of each dimension cropped away, half on each side (see :func:`crop_window`);
            0 keeps the full frames and their black borders.

    Returns:
        :class:`SyntheticPair`. Differentiable with respect to ``stable_frames`` and a tensor ``shake``.
    """
    if isinstance(shake, Tensor):
        path = shake
    else:
        _check_frames(stable_frames, "stable_frames")
        path = random_shake_path(stable_frames.shape[0], shake, dtype=stable_frames.dtype)
    return _shake_batch(stable_frames, path, crop_ratio)


def shake_frames(frames: Iterable[Tensor], shake: Tensor, crop_ratio: float = 0.1,
                 intended: Optional[Tensor] = None) -> Iterator[SyntheticPair]:
    """Streaming :func:`make_unsteady_video`: shake frames as they come, so a long video need not fit in RAM.

    Args:
        frames: an iterable of ``(C, H, W)`` frames or ``(B, C, H, W)`` batches of consecutive frames (a video
            reader, say), of one frame size.
        shake: ``(T, 4)`` shake path with at least as many frames as the stream has.
        crop_ratio: as in :func:`make_unsteady_video`.
        intended: optional ``(T, 4)`` intended camera motion (the ``pan`` profile of
            :mod:`stn_stab.data.shake_profiles`), in the same units as ``shake``: the ground truth is the source
            warped by it, the unstable frames by the shake on top (``shake_to_homography(shake) @
            shake_to_homography(intended)``), so ``unstable = warp(ground_truth, shaky_homo_stable)`` still holds.

    Yields:
        One :class:`SyntheticPair` per item of ``frames``, always batched ``(B, ...)`` (B = 1 for a single
        frame), equal to the matching frames of :func:`make_unsteady_video` on the whole clip.

    Raises:
        ValueError: the stream has more frames than ``shake``, or changes frame size.
    """
    if not isinstance(shake, Tensor):
        raise TypeError(f"shake must be a torch.Tensor, got {type(shake).__name__}")
    if shake.dim() != 2 or shake.shape[1] != 4:
        raise ValueError(f"shake must have shape (T, 4), got {list(shake.shape)}")
    start = 0
    size = None
    for item in frames:
        if isinstance(item, Tensor) and item.dim() == 3:
            item = item[None]
        _check_frames(item, "each item of frames")
        if size is None:
            size = item.shape[-2:]
        elif item.shape[-2:] != size:
            raise ValueError(
                f"frame size changed from {list(size)} to {list(item.shape[-2:])} at frame {start}")
        stop = start + item.shape[0]
        if stop > shake.shape[0]:
            raise ValueError(f"the stream has more frames ({stop}+) than the shake path ({shake.shape[0]})")
        part = None if intended is None else intended[start:stop]
        yield _shake_batch(item, shake[start:stop], crop_ratio, part)
        start = stop


def undo_shake(unstable: Tensor, shaky_homo_stable: Tensor) -> Tensor:
    """Restore stable frames from shaken ones with the true motion (the oracle stabiliser).

    Warps each frame by ``stable_homo_shaky = inverse(shaky_homo_stable)``: bilinear, zeros where the unstable
    frame has no content. Pass ``SyntheticPair.shaky_homo_stable_cropped`` with cropped frames (or the
    full-frame homographies with ``crop_ratio=0`` frames).

    Args:
        unstable: ``(T, C, H, W)`` unstable frames.
        shaky_homo_stable: ``(T, 3, 3)`` pixel homographies mapping stable to shaky coordinates of these
            frames.

    Returns:
        ``(T, C, H, W)`` the restored stable frames; equal to the ground truth up to interpolation, except
        where the shake moved content out of the frame. Differentiable in both inputs.
    """
    _check_frames(unstable, "unstable")
    check_homography(shaky_homo_stable, "shaky_homo_stable")
    if shaky_homo_stable.dim() != 3 or shaky_homo_stable.shape[0] != unstable.shape[0]:
        raise ValueError(f"shaky_homo_stable must have shape (T, 3, 3) with T = {unstable.shape[0]}, "
                         f"got {list(shaky_homo_stable.shape)}")
    stable_homo_shaky = torch.linalg.inv(shaky_homo_stable.to(unstable))
    return warp_perspective(unstable, stable_homo_shaky, (unstable.shape[-2], unstable.shape[-1]),
                            mode="bilinear", padding_mode="zeros", align_corners=True)


class UnsteadyVideo(nn.Module):
    """Module form of :func:`make_unsteady_video`: stores the crop ratio.

    Example:
        >>> from stn_stab.data.jitter import random_shake_path
        >>> frames = torch.rand(8, 3, 60, 80)
        >>> shake = random_shake_path(8, torch.Generator().manual_seed(0))
        >>> pair = UnsteadyVideo(crop_ratio=0.1)(frames, shake)
        >>> pair.unstable.shape, pair.ground_truth.shape
        (torch.Size([8, 3, 54, 72]), torch.Size([8, 3, 54, 72]))
    """

    def __init__(self, crop_ratio: float = 0.1) -> None:
        super().__init__()
        if not 0.0 <= crop_ratio < 1.0:
            raise ValueError(f"crop_ratio must be in [0, 1), got {crop_ratio}")
        self.crop_ratio = float(crop_ratio)

    def forward(self, stable_frames: Tensor, shake: Union[Tensor, torch.Generator]) -> SyntheticPair:
        return make_unsteady_video(stable_frames, shake, self.crop_ratio)


class UndoShake(nn.Module):
    """Module form of :func:`undo_shake` (no settings)."""

    def forward(self, unstable: Tensor, shaky_homo_stable: Tensor) -> Tensor:
        return undo_shake(unstable, shaky_homo_stable)
