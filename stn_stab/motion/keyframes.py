"""Keyframe-anchored motion: estimate each frame against a recent keyframe instead of the previous frame.

Chaining frame-to-frame estimates adds their errors up: the accumulated camera path drifts like a random walk
(plus any bias), and a low-pass filter keeps that drift, which shows as a slowly wandering frame. Estimating
frame ``t`` against keyframe ``r(t)`` makes the path's error within a segment that of a single pair; the
errors add up over keyframes only, ``interval`` times fewer links.

With ``interval = K`` the keyframes are frames ``0, K, 2K, ...``, and frame ``t >= 1`` is estimated against
``r(t) = K * floor((t - 1) / K)``, at lag ``(t - 1) mod K + 1`` (``1 .. K``): keyframe ``K`` against
keyframe ``0``, frames ``K + 1 .. 2K`` against keyframe ``K``, and so on. ``K = 1`` is frame-to-frame.

The estimates are turned back into frame-to-frame motion, ``prev_homo_cur[t] = key_homo_cur[t - 1]^-1
key_homo_cur[t]`` (both map into the same keyframe), so everything downstream (the planners, the exports,
the transforms files) is unchanged; its accumulated path is the keyframe chain's.
"""

from typing import List, Optional

import torch
from torch import Tensor

__all__ = ["consecutive_from_keyframes", "keyframe_lag", "keyframe_lags"]


def _check_interval(interval: int) -> None:
    if interval < 1:
        raise ValueError(f"interval must be >= 1, got {interval}")


def keyframe_lag(frame: int, interval: int) -> int:
    """The lag of frame ``frame``'s reference keyframe: ``(frame - 1) % interval + 1``, 0 for frame 0."""
    return (frame - 1) % interval + 1 if frame > 0 else 0


def keyframe_lags(num_frames: int, interval: int) -> List[int]:
    """The lag of each frame's reference keyframe.

    Args:
        num_frames: frames ``T`` of the video.
        interval: ``K``, frames between keyframes (1: every frame against the previous one).

    Returns:
        ``T`` lags: 0 for frame 0 (no reference), ``(t - 1) % K + 1`` for frame ``t``, whose reference is
        frame ``t - lag``.

    Raises:
        ValueError: ``num_frames < 0`` or ``interval < 1``.
    """
    _check_interval(interval)
    if num_frames < 0:
        raise ValueError(f"num_frames must be >= 0, got {num_frames}")
    return [keyframe_lag(t, interval) for t in range(num_frames)]


def consecutive_from_keyframes(key_homo_cur: Tensor, interval: int, valid: Optional[Tensor] = None) -> Tensor:
    """Frame-to-frame motion from keyframe-anchored motion.

    Args:
        key_homo_cur: ``(T, 3, 3)`` pixel homographies; element ``t >= 1`` maps frame ``t`` to its keyframe
            (frame ``t - keyframe_lags(T, interval)[t]``); element 0 is not read.
        interval: ``K``, as in :func:`keyframe_lags`.
        valid: optional ``(T,)`` bool; where False (an estimate that was unusable), frame ``t`` is taken as
            not moving from frame ``t - 1``, and later frames of the segment are chained through it.

    Returns:
        ``prev_homo_cur`` ``(T, 3, 3)``: element ``t`` maps frame ``t`` to frame ``t - 1``; element 0 is
        the identity. Differentiable.

    Raises:
        ValueError: bad shapes or ``interval < 1``.
    """
    _check_interval(interval)
    if key_homo_cur.dim() != 3 or key_homo_cur.shape[1] != 3 or key_homo_cur.shape[2] != 3:
        raise ValueError(f"key_homo_cur must be (T, 3, 3), got {key_homo_cur.shape}")
    num = key_homo_cur.shape[0]
    eye = torch.eye(3, dtype=key_homo_cur.dtype, device=key_homo_cur.device)
    if num == 0:
        return key_homo_cur
    index = torch.arange(num, device=key_homo_cur.device)
    # frame t - 1 is itself t's keyframe: frame 0 and the frame after each keyframe
    segment_start = (index == 0) | ((index - 1) % interval == 0)
    if valid is not None:
        if valid.dim() != 1 or valid.shape[0] != num:
            raise ValueError(f"valid must be ({num},), got {valid.shape}")
        filled: List[Tensor] = []
        for t in range(num):  # the same motion as frame t - 1 within the segment, no motion at its start
            if t == 0 or bool(valid[t]):
                filled.append(key_homo_cur[t])
            elif bool(segment_start[t]):
                filled.append(eye)
            else:
                filled.append(filled[t - 1])
        key_homo_cur = torch.stack(filled, 0)
    previous = torch.cat([eye.unsqueeze(0), key_homo_cur[:-1]], 0)
    previous = torch.where(segment_start[:, None, None], eye.expand(num, 3, 3), previous)
    current = torch.where((index == 0)[:, None, None], eye.expand(num, 3, 3), key_homo_cur)
    prev_homo_cur = torch.linalg.solve(previous, current)
    return prev_homo_cur / prev_homo_cur[:, 2:3, 2:3]
