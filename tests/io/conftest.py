"""Small test videos, encoded with plain PyAV (not with the code under test) once per session.

Every clip is tiny (64x48, <= 60 frames). A case this PyAV/FFmpeg build cannot encode is skipped with the
reason.
"""

import os
import re
import subprocess
from dataclasses import dataclass
from fractions import Fraction
from types import SimpleNamespace
from typing import List, Optional, Sequence

import av
import av.error
import numpy as np
import pytest

WIDTH, HEIGHT = 64, 48


@dataclass
class Clip:
    """A test video and what was put into it."""

    path: str
    frames: np.ndarray  # (T, H, W, C) uint8, as given to the encoder (C = 3, or 4 with alpha)
    pts: List[int]
    time_base: Fraction
    fps: Fraction


def moving_square(num_frames: int, width: int = WIDTH, height: int = HEIGHT) -> np.ndarray:
    """(T, H, W, 3) uint8: a coloured 12x12 square moving 1 px right and 1 px down per frame on grey."""
    frames = np.full((num_frames, height, width, 3), 60, dtype=np.uint8)
    for t in range(num_frames):
        y, x = (4 + t) % (height - 12), (4 + t) % (width - 12)
        frames[t, y : y + 12, x : x + 12] = (230, 120, 40)
    return frames


def noise_frames(num_frames: int, seed: int, width: int = WIDTH, height: int = HEIGHT, channels: int = 3):
    return np.random.default_rng(seed).integers(0, 256, (num_frames, height, width, channels), dtype=np.uint8)


def ffmpeg_reported_rotation(path: str) -> float:
    """Reference: the rotation the ffmpeg command line tool (shipped by imageio-ffmpeg) prints for a file."""
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    try:
        exe = imageio_ffmpeg.get_ffmpeg_exe()
    except RuntimeError as err:
        pytest.skip(f"no ffmpeg executable: {err}")
    result = subprocess.run([exe, "-hide_banner", "-i", path], capture_output=True, text=True, timeout=30)
    match = re.search(r"rotation of (-?[\d.]+) degrees", result.stderr)
    return float(match.group(1)) if match else 0.0


def require_encoder(name: str) -> None:
    if name not in av.codecs_available:
        pytest.skip(f"this FFmpeg build has no {name} encoder")


def encode_video(
    path: str,
    frames: np.ndarray,
    codec: str = "libx264",
    pix_fmt: str = "yuv420p",
    fps: Fraction = Fraction(25),
    pts: Optional[Sequence[int]] = None,
    time_base: Optional[Fraction] = None,
    options: Optional[dict] = None,
    container_options: Optional[dict] = None,
    rotation: Optional[int] = None,
    audio: Optional[dict] = None,
) -> Clip:
    """Encode ``frames`` with PyAV; ``audio`` = dict(codec, rate, layout, seconds) adds a 440 Hz sine."""
    require_encoder(codec)
    time_base = time_base or 1 / fps
    stamps = list(pts) if pts is not None else list(range(len(frames)))
    in_format = "rgba" if frames.shape[-1] == 4 else "rgb24"
    try:
        out = av.open(path, "w", options=container_options or {})
        stream = out.add_stream(codec, rate=fps, options=options or {})
        stream.width, stream.height = frames.shape[2], frames.shape[1]
        stream.pix_fmt = pix_fmt
        stream.codec_context.time_base = time_base
        stream.time_base = time_base
        if rotation is not None:
            if not hasattr(stream, "set_display_rotation"):
                pytest.skip("this PyAV cannot write a display matrix")
            stream.set_display_rotation(rotation)
        audio_stream = None
        if audio is not None:
            require_encoder(audio["codec"])
            audio_stream = out.add_stream(audio["codec"], rate=audio["rate"], layout=audio["layout"])
        for frame_array, stamp in zip(frames, stamps, strict=True):
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(frame_array), format=in_format)
            frame.pts, frame.time_base = stamp, time_base
            for packet in stream.encode(frame):
                out.mux(packet)
        for packet in stream.encode(None):
            out.mux(packet)
        if audio_stream is not None:
            _encode_sine(out, audio_stream, audio["rate"], audio["seconds"])
        out.close()
    except av.error.FFmpegError as err:
        if os.path.exists(path):
            os.remove(path)
        pytest.skip(f"this FFmpeg build cannot encode {codec}/{pix_fmt} into {os.path.basename(path)}: {err}")
    return Clip(path, frames, stamps, time_base, fps)


def _encode_sine(out, stream, rate: int, seconds: float) -> None:
    total = int(rate * seconds)
    fmt = stream.format.name
    channels = stream.layout.nb_channels
    start = 0
    while start < total:
        count = min(1000, total - start)
        wave = 0.3 * np.sin(2 * np.pi * 440 * np.arange(start, start + count) / rate)
        if fmt == "fltp":
            data = np.repeat(wave.astype(np.float32)[None], channels, axis=0)
        elif fmt == "s16":
            data = np.repeat((wave * 32767).astype(np.int16)[None], channels, axis=1).reshape(1, -1)
        elif fmt == "u8":
            data = np.repeat((wave * 127 + 128).astype(np.uint8)[None], channels, axis=1).reshape(1, -1)
        else:
            pytest.skip(f"no test signal for audio sample format {fmt}")
        frame = av.AudioFrame.from_ndarray(data, format=fmt, layout=stream.layout.name)
        frame.sample_rate, frame.pts = rate, start
        for packet in stream.encode(frame):
            out.mux(packet)
        start += count
    for packet in stream.encode(None):
        out.mux(packet)


def encode_audio_only(path: str) -> str:
    require_encoder("aac")
    out = av.open(path, "w")
    stream = out.add_stream("aac", rate=44100, layout="stereo")
    _encode_sine(out, stream, 44100, 0.5)
    out.close()
    return path


VFR_PTS = [0, 512, 1024, 2560, 2600, 4096, 6000, 6144, 9000, 9512, 12000, 12800]


@pytest.fixture(scope="session")
def helpers() -> SimpleNamespace:
    """The frame makers and references above, for test modules (works with any pytest import mode)."""
    return SimpleNamespace(
        moving_square=moving_square,
        noise_frames=noise_frames,
        ffmpeg_reported_rotation=ffmpeg_reported_rotation,
        vfr_pts=list(VFR_PTS),
        encode_video=encode_video,
        encode_audio_only=encode_audio_only,
    )


@pytest.fixture(scope="session")
def clip_dir(tmp_path_factory) -> str:
    return str(tmp_path_factory.mktemp("clips"))


@pytest.fixture(scope="session")
def square_mp4(clip_dir) -> Clip:
    """30 frames, 25 fps, H.264 yuv420p in MP4 (header states the frame count)."""
    return encode_video(os.path.join(clip_dir, "square.mp4"), moving_square(30))


@pytest.fixture(scope="session")
def square_mkv(clip_dir) -> Clip:
    """30 frames, 25 fps, H.264 in Matroska (no frame count in the header)."""
    return encode_video(os.path.join(clip_dir, "square.mkv"), moving_square(30))


@pytest.fixture(scope="session")
def long_mp4(clip_dir) -> Clip:
    """60 frames, for the streaming / memory tests."""
    return encode_video(os.path.join(clip_dir, "long.mp4"), moving_square(60))


@pytest.fixture(scope="session")
def lossless_mkv(clip_dir) -> Clip:
    """10 noise frames, FFV1 bgr0 (lossless RGB), so decoded pixels equal the encoded ones exactly."""
    return encode_video(os.path.join(clip_dir, "lossless.mkv"), noise_frames(10, seed=1), "ffv1", "bgr0")


@pytest.fixture(scope="session")
def audio_mp4(clip_dir) -> Clip:
    """25 frames (1 s) of H.264 plus 1 s of stereo AAC (a 440 Hz sine)."""
    audio = dict(codec="aac", rate=44100, layout="stereo", seconds=1.0)
    return encode_video(os.path.join(clip_dir, "audio.mp4"), moving_square(25), audio=audio)


@pytest.fixture(scope="session")
def pcm_u8_mkv(clip_dir) -> Clip:
    """25 frames plus 1 s of mono pcm_u8, a codec MP4 cannot hold."""
    audio = dict(codec="pcm_u8", rate=22050, layout="mono", seconds=1.0)
    return encode_video(os.path.join(clip_dir, "pcm_u8.mkv"), moving_square(25), audio=audio)


@pytest.fixture(scope="session")
def flac_mkv(clip_dir) -> Clip:
    """25 frames plus 1 s of stereo FLAC: MP4 and Matroska hold it, MOV lists it but refuses it."""
    audio = dict(codec="flac", rate=44100, layout="stereo", seconds=1.0)
    return encode_video(os.path.join(clip_dir, "flac.mkv"), moving_square(25), audio=audio)


@pytest.fixture(scope="session")
def audio_only_m4a(clip_dir) -> str:
    return encode_audio_only(os.path.join(clip_dir, "audio_only.m4a"))


@pytest.fixture(scope="session")
def garbage_mp4(clip_dir) -> str:
    path = os.path.join(clip_dir, "garbage.mp4")
    with open(path, "wb") as handle:
        handle.write(np.random.default_rng(7).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    return path


@pytest.fixture(scope="session")
def noise_faststart_mp4(clip_dir) -> Clip:
    """40 noise frames (about 1.5 kB each) in an MP4 with its index (moov) first."""
    return encode_video(
        os.path.join(clip_dir, "noise_faststart.mp4"),
        noise_frames(40, seed=3),
        container_options={"movflags": "faststart"},
    )


@pytest.fixture(scope="session")
def corrupt_mp4(clip_dir, noise_faststart_mp4) -> Clip:
    """``noise_faststart_mp4`` cut in half, inside a packet: it opens, then fails mid-stream."""
    full = noise_faststart_mp4
    path = os.path.join(clip_dir, "truncated.mp4")
    with open(full.path, "rb") as handle:
        data = handle.read()
    with open(path, "wb") as handle:
        handle.write(data[: len(data) // 2])
    return Clip(path, full.frames, full.pts, full.time_base, full.fps)


@pytest.fixture(scope="session")
def one_frame_mp4(clip_dir) -> Clip:
    return encode_video(os.path.join(clip_dir, "one_frame.mp4"), moving_square(1))


@pytest.fixture(scope="session")
def odd_size_mkv(clip_dir) -> Clip:
    """65x49 (odd) frames, FFV1 bgr0 (lossless RGB)."""
    frames = moving_square(12, width=WIDTH + 1, height=HEIGHT + 1)
    return encode_video(os.path.join(clip_dir, "odd.mkv"), frames, "ffv1", "bgr0")


@pytest.fixture(scope="session")
def gray_mkv(clip_dir) -> Clip:
    frames = np.repeat(noise_frames(5, seed=4, channels=1), 3, axis=-1)
    return encode_video(os.path.join(clip_dir, "gray.mkv"), frames, "ffv1", "gray")


@pytest.fixture(scope="session")
def tenbit_clip(clip_dir) -> Clip:
    """10-bit 4:2:0: libx264 yuv420p10le in MP4 when the build has it, else FFV1 in Matroska."""
    frames = moving_square(8)
    try:
        return encode_video(os.path.join(clip_dir, "tenbit.mp4"), frames, "libx264", "yuv420p10le")
    except pytest.skip.Exception:
        return encode_video(os.path.join(clip_dir, "tenbit.mkv"), frames, "ffv1", "yuv420p10le")


@pytest.fixture(scope="session")
def alpha_mov(clip_dir) -> Clip:
    """PNG rgba in QuickTime: the alpha channel is half transparent."""
    frames = np.concatenate([moving_square(6), np.full((6, HEIGHT, WIDTH, 1), 128, np.uint8)], axis=-1)
    return encode_video(os.path.join(clip_dir, "alpha.mov"), frames, "png", "rgba")


@pytest.fixture(scope="session")
def vfr_mp4(clip_dir) -> Clip:
    """12 frames with irregular timestamps in a 1/12800 time base."""
    path = os.path.join(clip_dir, "vfr.mp4")
    return encode_video(path, moving_square(len(VFR_PTS)), pts=VFR_PTS, time_base=Fraction(1, 12800))


@pytest.fixture(scope="session")
def rotated_mp4(clip_dir) -> Clip:
    """Display matrix: rotate 90 degrees counter-clockwise."""
    return encode_video(os.path.join(clip_dir, "rotated.mp4"), moving_square(6), rotation=90)


@pytest.fixture(scope="session")
def rotated_minus90_mp4(clip_dir) -> Clip:
    """Display matrix: -90 degrees, what FFmpeg reports for a phone video tagged rotate=90."""
    return encode_video(os.path.join(clip_dir, "rotated_m90.mp4"), moving_square(6), rotation=-90)
