"""Whole videos in and out of memory, for Python users: :func:`read_video` and :func:`write_video`.

For long videos use the streaming :class:`stn_stab.io.VideoReader` / :class:`stn_stab.io.VideoWriter` (or
:func:`stn_stab.pipeline.stabilize_file`), whose memory does not grow with the length.
"""

import os
from typing import Optional, Tuple, Union

import torch
from torch import Tensor

from stn_stab.io import VideoReader, VideoWriter
from stn_stab.io.probe import VideoInfo

__all__ = ["read_video", "write_video"]

PathLike = Union[str, os.PathLike]
BATCH = 32


def read_video(path: PathLike, max_frames: Optional[int] = None,
               device: Union[str, torch.device] = "cpu") -> Tuple[Tensor, VideoInfo]:
    """Decode a whole video.

    Args:
        path: the video file.
        max_frames: decode only the first frames (``None``: all).
        device: where the frames go.

    Returns:
        ``(frames, info)``: ``(T, 3, H, W)`` float32 RGB in ``[0, 1]`` (display orientation as stored; the
        rotation tag is in ``info``), and the probed :class:`~stn_stab.io.probe.VideoInfo` (``fps``,
        ``num_frames``, ``width``, ``height``, ``has_audio``...).

    Raises:
        VideoError: not a readable video (:mod:`stn_stab.io.errors`).
        ValueError: no decodable frames.
    """
    reader = VideoReader(path, batch_size=BATCH, max_frames=max_frames, device=device)
    batches = [batch.frames for batch in reader]
    if not batches:
        raise ValueError(f"{os.fspath(path)}: no decodable frames")
    return torch.cat(batches), reader.info


def write_video(path: PathLike, frames: Tensor, fps: float = 30.0, crf: int = 18,
                audio_from: Optional[PathLike] = None) -> None:
    """Encode frames as H.264 (``yuv420p``); the file appears only when complete (an existing one is replaced).

    Args:
        path: the output (``.mp4``, ``.mov``, ``.mkv``, ``.m4v``).
        frames: ``(T, 3, H, W)`` RGB, float in ``[0, 1]`` (clamped) or uint8, any device.
        fps: the frame rate.
        crf: H.264 quality, 0-51, lower is better.
        audio_from: copy the audio track of this file (e.g. the input the frames came from).

    Raises:
        ValueError / TypeError: frames of the wrong shape or type.
        OutputPathError: an unusable output path.
    """
    if not isinstance(frames, Tensor) or frames.ndim != 4 or frames.shape[1] != 3:
        shape = tuple(frames.shape) if isinstance(frames, Tensor) else type(frames).__name__
        raise ValueError(f"frames must be a (T, 3, H, W) tensor, got {shape}")
    with VideoWriter(path, fps=fps, width=frames.shape[-1], height=frames.shape[-2], crf=crf,
                     audio_from=audio_from) as writer:
        for start in range(0, frames.shape[0], BATCH):
            writer.write(frames[start:start + BATCH])
