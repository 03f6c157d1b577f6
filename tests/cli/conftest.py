"""Tiny test videos for the CLI, encoded on the fly with plain PyAV (not with the code under test).

The frames are a procedural scene (:func:`stn_stab.data.procedural.render_scene_video`: textured, panning),
so the motion network has something to track. Every clip is 96x72 (or close), 8-16 frames, and made once per
session. A case this PyAV/FFmpeg build cannot encode is skipped with the reason.
"""

import hashlib
import os
from dataclasses import dataclass
from fractions import Fraction
from types import SimpleNamespace
from typing import List, Optional, Sequence

import av
import av.error
import numpy as np
import pytest
import torch

from stn_stab.data.procedural import render_scene_video

WIDTH, HEIGHT = 96, 72
VFR_PTS = [0, 512, 1024, 2560, 2600, 4096, 6000, 6144, 9000, 9512, 12000, 12800]  # 1/12800 s units


@dataclass
class Clip:
    """A test video and what was put into it."""

    path: str
    num_frames: int
    width: int
    height: int
    pts: List[int]
    time_base: Fraction


def scene_frames(num_frames: int, width: int = WIDTH, height: int = HEIGHT, seed: int = 0) -> np.ndarray:
    """``(T, H, W, 3)`` uint8 frames of a panning procedural scene."""
    video = render_scene_video(num_frames, height, width, torch.Generator().manual_seed(seed),
                               pan_px_per_frame=(1.0, 0.5))
    return (video * 255).round().to(torch.uint8).permute(0, 2, 3, 1).contiguous().numpy()


def require_encoder(name: str) -> None:
    if name not in av.codecs_available:
        pytest.skip(f"this FFmpeg build has no {name} encoder")


def encode_clip(path: str, frames: np.ndarray, codec: str = "libx264", pix_fmt: str = "yuv420p",
                fps: Fraction = Fraction(25), pts: Optional[Sequence[int]] = None,
                time_base: Optional[Fraction] = None, rotation: Optional[int] = None,
                audio_seconds: Optional[float] = None) -> Clip:
    """Encode ``frames`` ``(T, H, W, 3 or 4)`` with PyAV; ``audio_seconds`` adds a stereo AAC 440 Hz sine."""
    require_encoder(codec)
    time_base = time_base or 1 / fps
    stamps = list(pts) if pts is not None else list(range(len(frames)))
    in_format = "rgba" if frames.shape[-1] == 4 else "rgb24"
    try:
        with av.open(path, "w") as out:
            stream = out.add_stream(codec, rate=fps)
            stream.width, stream.height = frames.shape[2], frames.shape[1]
            stream.pix_fmt = pix_fmt
            stream.codec_context.time_base = time_base
            stream.time_base = time_base
            if rotation is not None:
                if not hasattr(stream, "set_display_rotation"):
                    pytest.skip("this PyAV cannot write a display matrix")
                stream.set_display_rotation(rotation)
            audio = None
            if audio_seconds is not None:
                require_encoder("aac")
                audio = out.add_stream("aac", rate=44100, layout="stereo")
            for array, stamp in zip(frames, stamps, strict=True):
                frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(array), format=in_format)
                frame.pts, frame.time_base = stamp, time_base
                for packet in stream.encode(frame):
                    out.mux(packet)
            for packet in stream.encode(None):
                out.mux(packet)
            if audio is not None:
                _encode_sine(out, audio, 44100, audio_seconds)
    except av.error.FFmpegError as err:
        if os.path.exists(path):
            os.remove(path)
        pytest.skip(f"this FFmpeg build cannot encode {codec}/{pix_fmt} into {os.path.basename(path)}: {err}")
    return Clip(path, len(frames), frames.shape[2], frames.shape[1], stamps, time_base)


def _encode_sine(out, stream, rate: int, seconds: float) -> None:
    total = int(rate * seconds)
    for start in range(0, total, 1024):
        count = min(1024, total - start)
        wave = (0.3 * np.sin(2 * np.pi * 440 * np.arange(start, start + count) / rate)).astype(np.float32)
        frame = av.AudioFrame.from_ndarray(np.repeat(wave[None], 2, axis=0), format="fltp", layout="stereo")
        frame.sample_rate, frame.pts = rate, start
        for packet in stream.encode(frame):
            out.mux(packet)
    for packet in stream.encode(None):
        out.mux(packet)


def sha256(path: str) -> str:
    with open(path, "rb") as handle:
        return hashlib.sha256(handle.read()).hexdigest()


def decoded_pts(path: str) -> List[int]:
    """Reference: pts of every decoded frame, with plain PyAV."""
    with av.open(path) as container:
        return [int(frame.pts) for frame in container.decode(video=0)]


def audio_facts(path: str) -> Optional[SimpleNamespace]:
    """Reference: codec and duration (seconds, from the packets) of the first audio stream, or None."""
    with av.open(path) as container:
        if not container.streams.audio:
            return None
        stream = container.streams.audio[0]
        ends = [float((p.pts + p.duration) * p.time_base) for p in container.demux(stream) if p.pts is not None]
        return SimpleNamespace(codec=stream.codec_context.name, duration=max(ends) - 0.0)


@pytest.fixture(scope="session")
def helpers() -> SimpleNamespace:
    """The helpers above, for the test modules (works with any pytest import mode)."""
    return SimpleNamespace(scene_frames=scene_frames, encode_clip=encode_clip, sha256=sha256,
                           decoded_pts=decoded_pts, audio_facts=audio_facts, vfr_pts=list(VFR_PTS))


@pytest.fixture(scope="session")
def clip_dir(tmp_path_factory) -> str:
    return str(tmp_path_factory.mktemp("cli_clips"))


@pytest.fixture(scope="session")
def plain_mp4(clip_dir) -> Clip:
    """10 frames, 25 fps, 96x72 H.264 in MP4, no audio."""
    return encode_clip(os.path.join(clip_dir, "plain.mp4"), scene_frames(10))


@pytest.fixture(scope="session")
def full_mp4(clip_dir) -> Clip:
    """12 frames at irregular times (VFR, 1/12800 s), 90 degree display rotation, 1 s of stereo AAC."""
    return encode_clip(os.path.join(clip_dir, "full.mp4"), scene_frames(len(VFR_PTS), seed=1), pts=VFR_PTS,
                       time_base=Fraction(1, 12800), rotation=90, audio_seconds=1.0)


@pytest.fixture(scope="session")
def odd_mkv(clip_dir) -> Clip:
    """97x73 (odd) frames, FFV1 bgr0."""
    return encode_clip(os.path.join(clip_dir, "odd.mkv"), scene_frames(8, WIDTH + 1, HEIGHT + 1), "ffv1", "bgr0")


@pytest.fixture(scope="session")
def gray_mkv(clip_dir) -> Clip:
    return encode_clip(os.path.join(clip_dir, "gray.mkv"), scene_frames(8), "ffv1", "gray")


@pytest.fixture(scope="session")
def tenbit_clip(clip_dir) -> Clip:
    """10-bit 4:2:0: libx264 yuv420p10le in MP4 when the build has it, else FFV1 in Matroska."""
    frames = scene_frames(8)
    try:
        return encode_clip(os.path.join(clip_dir, "tenbit.mp4"), frames, "libx264", "yuv420p10le")
    except pytest.skip.Exception:
        return encode_clip(os.path.join(clip_dir, "tenbit.mkv"), frames, "ffv1", "yuv420p10le")


@pytest.fixture(scope="session")
def alpha_mov(clip_dir) -> Clip:
    """PNG rgba in QuickTime, half transparent."""
    frames = scene_frames(8)
    alpha = np.full(frames.shape[:3] + (1,), 128, np.uint8)
    return encode_clip(os.path.join(clip_dir, "alpha.mov"), np.concatenate([frames, alpha], axis=-1), "png", "rgba")


@pytest.fixture(scope="session")
def small_mp4(clip_dir) -> Clip:
    """30x24: smaller than the network accepts."""
    return encode_clip(os.path.join(clip_dir, "small.mp4"), scene_frames(8, 30, 24))


@pytest.fixture(scope="session")
def one_frame_mp4(clip_dir) -> Clip:
    return encode_clip(os.path.join(clip_dir, "one_frame.mp4"), scene_frames(1))


@pytest.fixture(scope="session")
def zero_frame_mp4(clip_dir) -> str:
    """A video stream without a single frame."""
    path = os.path.join(clip_dir, "zero_frames.mp4")
    require_encoder("libx264")
    with av.open(path, "w") as out:
        stream = out.add_stream("libx264", rate=25)
        stream.width, stream.height, stream.pix_fmt = WIDTH, HEIGHT, "yuv420p"
    return path


@pytest.fixture(scope="session")
def audio_only_m4a(clip_dir) -> str:
    path = os.path.join(clip_dir, "audio_only.m4a")
    require_encoder("aac")
    with av.open(path, "w") as out:
        _encode_sine(out, out.add_stream("aac", rate=44100, layout="stereo"), 44100, 0.5)
    return path


@pytest.fixture(scope="session")
def garbage_mp4(clip_dir) -> str:
    path = os.path.join(clip_dir, "garbage.mp4")
    with open(path, "wb") as handle:
        handle.write(np.random.default_rng(7).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    return path


@pytest.fixture(scope="session")
def truncated_mp4(clip_dir) -> str:
    """An MP4 with its index first, cut inside the video data: it opens, then fails mid-stream."""
    path = os.path.join(clip_dir, "full_faststart.mp4")
    require_encoder("libx264")
    noise = np.random.default_rng(3).integers(0, 256, (16, HEIGHT, WIDTH, 3), dtype=np.uint8)
    with av.open(path, "w", options={"movflags": "faststart"}) as out:
        stream = out.add_stream("libx264", rate=25)
        stream.width, stream.height, stream.pix_fmt = WIDTH, HEIGHT, "yuv420p"
        for array in noise:
            for packet in stream.encode(av.VideoFrame.from_ndarray(array, format="rgb24")):
                out.mux(packet)
        for packet in stream.encode(None):
            out.mux(packet)
    cut = os.path.join(clip_dir, "truncated.mp4")
    with open(path, "rb") as handle:
        data = handle.read()
    with open(cut, "wb") as handle:
        handle.write(data[: len(data) // 2])
    return cut
