"""Run a StabilizerModule's stages over a stream of frame batches, with memory bounded by one batch.

Pass 1 (:func:`estimate_stream`) keeps only the network inputs (120x160 grey) of the last ``max(lags)``
frames; the plan needs only the small motion array; pass 2 (:func:`render_stream`) renders batch by batch.
"""

from typing import Callable, Iterable, Iterator, List, Optional, Tuple

import torch
from torch import Tensor

from stn_stab.geometry import axis_affine
from stn_stab.io.memory import release_free_memory
from stn_stab.motion.estimator import MotionEstimator, sanitize_homographies, usable_homographies
from stn_stab.motion.keyframes import consecutive_from_keyframes, keyframe_lag
from stn_stab.stabilizer import StabilizerModule
from stn_stab.synthesis.crop import crop_offset
from stn_stab.synthesis.opencv_warp import warp_perspective_uint8
from stn_stab.synthesis.yuv420_render import render_i420

_RELEASE_EVERY = 64  # frames between returns of freed heap memory to the OS


class StreamedMotion:
    """Motion of a whole video: ``past_homo_cur`` ``(T, L, 3, 3)``, ``valid`` ``(T, L)``, and how many
    network estimates were non-finite or degenerate and replaced by the identity (``num_replaced``)."""

    def __init__(self, past_homo_cur: Tensor, valid: Tensor, num_replaced: int) -> None:
        self.past_homo_cur = past_homo_cur
        self.valid = valid
        self.num_replaced = num_replaced


def shrunk_to_frame_pixels(homo: Tensor, factor: int) -> Tensor:
    """Pixel homographies ``(N, ..., 3, 3)`` of shrunk frames to the frames' own pixels.

    Shrunk pixel ``(j, i)`` is the mean of a ``factor x factor`` block centred on frame pixel
    ``(factor * (j + 0.5) - 0.5, factor * (i + 0.5) - 0.5)`` (the ``align_corners=False`` convention).
    """
    if factor == 1:
        return homo
    offset = (factor - 1) / 2.0
    frame_from_shrunk = axis_affine(float(factor), offset, float(factor), offset, homo)
    return frame_from_shrunk @ homo @ torch.linalg.inv(frame_from_shrunk)


@torch.no_grad()
def estimate_stream(batches: Iterable[Tensor], estimator: MotionEstimator, lags: List[int],
                    on_batch: Optional[Callable[[int], None]] = None, shrink: int = 1) -> StreamedMotion:
    """Estimate the lagged motion of a video given as an iterable of frame batches ``(N, C, H, W)``.

    Args:
        batches: consecutive frame batches, float in [0, 1], all of the same size.
        estimator: the motion estimator.
        lags: frame lags to estimate (e.g. ``[1]`` or ``1..20``).
        on_batch: called with the number of frames after each batch (progress bars).
        shrink: the batches are the video's frames shrunk by this integer factor (block means, as
            ``VideoReader(shrink=...)`` reads them); the motion is then given in the full-size frames' pixels.

    Returns:
        The motion, as :meth:`MotionEstimator.lagged` would give on the whole video (on the shrunk frames).
    """
    # lag 1 alone is estimated against keyframes when the estimator says so (stn_stab.motion.keyframes)
    interval = estimator.keyframe_interval if len(lags) == 1 and lags[0] == 1 else 1
    max_lag = max(max(lags), interval)
    history: Optional[Tensor] = None        # prepared frames t - max_lag .. t - 1
    rows: List[Tensor] = []
    valid_rows: List[Tensor] = []
    usable_rows: List[Tensor] = []
    replaced = 0
    seen = 0
    height = width = -1
    for frames in batches:
        if frames.dim() != 4 or frames.shape[0] == 0:
            raise ValueError(f"each batch must be (N, C, H, W) with N > 0, got {tuple(frames.shape)}")
        if height < 0:
            height, width = frames.shape[-2], frames.shape[-1]
        prepared = estimator.prepare(frames)
        window = prepared if history is None else torch.cat([history, prepared], dim=0)
        offset = window.shape[0] - prepared.shape[0]      # index of this batch's first frame in `window`
        num = prepared.shape[0]
        eye = torch.eye(3, dtype=frames.dtype, device=frames.device)
        batch_homo = eye.expand(num, len(lags), 3, 3).clone()
        batch_valid = torch.zeros(num, len(lags), dtype=torch.bool, device=frames.device)
        cur_idx: List[int] = []
        ref_idx: List[int] = []
        slots: List[Tuple[int, int]] = []
        for j in range(num):
            frame_lags = lags if interval == 1 else [keyframe_lag(seen + j, interval)]
            for k, lag in enumerate(frame_lags):
                if lag > 0 and seen + j - lag >= 0:  # frame 0 has no keyframe (lag 0)
                    cur_idx.append(offset + j)
                    ref_idx.append(offset + j - lag)
                    slots.append((j, k))
        if slots:
            homo = estimator.estimate_pairs(window[ref_idx], window[cur_idx])
            homo = shrunk_to_frame_pixels(estimator.to_pixels(homo, height, width), shrink)
            usable = usable_homographies(homo)
            homo, bad = sanitize_homographies(homo)
            replaced += bad
            rows_j = torch.tensor([s[0] for s in slots], device=frames.device)
            cols_k = torch.tensor([s[1] for s in slots], device=frames.device)
            batch_homo[rows_j, cols_k] = homo.to(frames.dtype)
            batch_valid[rows_j, cols_k] = True
            batch_usable = batch_valid.clone()
            batch_usable[rows_j, cols_k] = usable
            usable_rows.append(batch_usable[:, 0])
        else:
            usable_rows.append(batch_valid[:, 0])
        rows.append(batch_homo)
        valid_rows.append(batch_valid)
        history = window[-max_lag:]
        if (seen + num) // _RELEASE_EVERY > seen // _RELEASE_EVERY:
            release_free_memory()  # else the heap grows with the video's length (stn_stab.io.memory)
        seen += num
        if on_batch is not None:
            on_batch(num)
    if not rows:
        raise ValueError("the stream held no frames")
    past_homo_cur = torch.cat(rows, dim=0)
    if interval > 1:
        key_homo_cur = past_homo_cur[:, 0].double()  # composed in double: the path is the product of these
        prev_homo_cur = consecutive_from_keyframes(key_homo_cur, interval, valid=torch.cat(usable_rows, dim=0))
        past_homo_cur = prev_homo_cur.to(past_homo_cur.dtype).unsqueeze(1)
    return StreamedMotion(past_homo_cur, torch.cat(valid_rows, dim=0), replaced)


def _render_warp_uint8(frames: Tensor, stable_homo_cur: Tensor, crop_ratio: float) -> Tensor:
    # StabilizerModule.render's warp into the cropped window, on uint8 frames with OpenCV
    top, left, out_h, out_w = crop_offset(frames.shape[-2], frames.shape[-1], crop_ratio)
    homo = stable_homo_cur.double().cpu()
    return warp_perspective_uint8(frames, axis_affine(1.0, -float(left), 1.0, -float(top), homo) @ homo,
                                  (out_h, out_w))


@torch.no_grad()
def render_stream(batches: Iterable[Tensor], module: StabilizerModule, corrections: Tensor,
                  black_level: int = 16) -> Iterator[Tensor]:
    """Render consecutive frame batches with their planned corrections ``(T, 3, 3)``.

    Float frames go through :meth:`StabilizerModule.render`. uint8 frames stay uint8: whole-pixel shifts for the
    translate systems, ``cv2.warpPerspective`` (:func:`~stn_stab.synthesis.opencv_warp.warp_perspective_uint8`,
    CPU) for the warp systems. Packed I420 batches ``(N, H * 3 // 2, W)`` uint8 (3-D) are rendered plane by
    plane (:func:`~stn_stab.synthesis.yuv420_render.render_i420`, luma ``black_level`` outside the frame) and
    stay packed I420.
    """
    start = 0
    for frames in batches:
        stop = start + frames.shape[0]
        if stop > corrections.shape[0]:
            raise ValueError(f"the stream has more frames than the plan ({corrections.shape[0]})")
        if frames.dtype == torch.uint8 and frames.dim() == 3:
            yield render_i420(frames, corrections[start:stop], module.synthesis, module.crop_ratio, black_level)
        elif frames.dtype == torch.uint8 and module.synthesis == "warp":
            yield _render_warp_uint8(frames, corrections[start:stop], module.crop_ratio)
        else:
            dtype = frames.dtype if frames.is_floating_point() else torch.float32  # uint8: whole-pixel shifts
            yield module.render(frames, corrections[start:stop].to(device=frames.device, dtype=dtype))
        start = stop
