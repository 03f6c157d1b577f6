"""Tiny test videos for the CLI, encoded on the fly with plain PyAV (not with the code under test).

The frames are a procedural scene (:func:`stn_stab.data.procedural.render_scene_video`: textured, panning),
so the motion network has something to track. Every clip is 96x72 (or close), 8-16 frames, and made once per
session. A case this PyAV/FFmpeg build cannot encode is skipped with the reason.
"""

import contextlib
import hashlib
import io
import math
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
from stn_stab.data.synthetic_video import make_unsteady_video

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


def scene_frames(num_frames: int, width: int = WIDTH, height: int = HEIGHT, seed: int = 0,
                 shaky: bool = False) -> np.ndarray:
    """``(T, H, W, 3)`` uint8 frames of a panning procedural scene; ``shaky`` adds a known camera shake.

    The shake alternates +-3 px in x, +-2 px in y and +-0.5 degrees from frame to frame (Algorithm 1's
    warp-and-crop, :func:`stn_stab.data.synthetic_video.make_unsteady_video`), so any stabiliser corrects it.
    """
    if not shaky:
        video = render_scene_video(num_frames, height, width, torch.Generator().manual_seed(seed),
                                   pan_px_per_frame=(1.0, 0.5))
    else:
        # rendered larger, then Algorithm 1 crops 10 %: 107x80 -> 96x72
        big_w, big_h = round(width / 0.9) + 1, round(height / 0.9)
        stable = render_scene_video(num_frames, big_h, big_w, torch.Generator().manual_seed(seed),
                                    pan_px_per_frame=(1.0, 0.5))
        sign = torch.tensor([(-1.0) ** t for t in range(num_frames)])
        shake = torch.stack([torch.zeros(num_frames), sign * math.radians(0.5), sign * 3.0 / big_w,
                             -sign * 2.0 / big_h], dim=1)
        video = make_unsteady_video(stable, shake, crop_ratio=0.1).unstable
        assert video.shape[-2:] == (height, width), video.shape
    return (video.clamp(0, 1) * 255).round().to(torch.uint8).permute(0, 2, 3, 1).contiguous().numpy()


def require_encoder(name: str) -> None:
    if name not in av.codecs_available:
        pytest.skip(f"this FFmpeg build has no {name} encoder")


def encode_clip(path: str, frames: np.ndarray, codec: str = "libx264", pix_fmt: str = "yuv420p",
                fps: Fraction = Fraction(25), pts: Optional[Sequence[int]] = None,
                time_base: Optional[Fraction] = None, rotation: Optional[int] = None,
                audio_seconds: Optional[float] = None, sample_aspect_ratio: Optional[Fraction] = None) -> Clip:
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
            if sample_aspect_ratio is not None:
                stream.codec_context.sample_aspect_ratio = sample_aspect_ratio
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
        return SimpleNamespace(codec=stream.codec_context.name, duration=max(ends))


def temporary_files(folder: str) -> List[str]:
    """Leftover temporary files of the atomic writers (``.name.tmp-XXXX.ext``) in ``folder``."""
    if not os.path.isdir(folder):
        return []
    return sorted(name for name in os.listdir(folder) if ".tmp" in name)


def subprocess_env(**overrides: str) -> dict:
    """This process's environment for a fresh ``python`` that imports stn_stab from this checkout, with
    ``overrides``."""
    repo = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    return dict(os.environ, **overrides,
                PYTHONPATH=os.pathsep.join(filter(None, [repo, os.environ.get("PYTHONPATH")])))


def run_main(argv: Sequence[str]) -> SimpleNamespace:
    """``stn_stab.__main__.main(argv)`` in-process: exit code, stdout, stderr and stderr's lines."""
    from stn_stab.__main__ import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(list(argv))
    return SimpleNamespace(code=code, out=out.getvalue(), err=err.getvalue(),
                           err_lines=err.getvalue().splitlines())


def run_stabilize(input_path: str, output_path: str, *extra: str, quiet: bool = True) -> SimpleNamespace:
    """``stn-stab stabilize INPUT -o OUTPUT --batch-size 4 [--quiet] EXTRA...``, in-process.

    Checks what every run must keep, failed or not: the input is byte-identical afterwards, and no temporary
    file is left next to the output.
    """
    before = sha256(input_path) if os.path.isfile(input_path) else None
    argv = ["stabilize", input_path, "-o", output_path, "--batch-size", "4", *extra]
    result = run_main(argv + (["--quiet"] if quiet else []))
    after = sha256(input_path) if os.path.isfile(input_path) else None
    assert after == before, f"the input {input_path} changed"
    folder = os.path.dirname(os.path.abspath(output_path))
    assert temporary_files(folder) == [], f"temporary files left in {folder}"
    return result


def assert_one_line_error(result: SimpleNamespace, fragment: str, code: int = 2) -> None:
    """Exit ``code`` and exactly one ``stn-stab: error`` line on stderr that contains ``fragment``."""
    assert result.code == code, result.err
    assert len(result.err_lines) == 1, result.err
    line = result.err_lines[0]
    assert line.startswith("stn-stab: error: ") or line.startswith("stn-stab: internal error: "), line
    assert fragment in line, line
    assert "Traceback" not in result.err
    assert result.out == ""


@pytest.fixture(scope="session")
def helpers() -> SimpleNamespace:
    """The helpers above, for the test modules (works with any pytest import mode)."""
    return SimpleNamespace(scene_frames=scene_frames, encode_clip=encode_clip, sha256=sha256,
                           decoded_pts=decoded_pts, audio_facts=audio_facts, vfr_pts=list(VFR_PTS),
                           run_main=run_main, run_stabilize=run_stabilize,
                           assert_one_line_error=assert_one_line_error, temporary_files=temporary_files,
                           subprocess_env=subprocess_env)


@pytest.fixture(scope="session")
def clip_dir(tmp_path_factory) -> str:
    return str(tmp_path_factory.mktemp("cli_clips"))


@pytest.fixture(scope="session")
def plain_mp4(clip_dir) -> Clip:
    """10 frames, 25 fps, 96x72 H.264 in MP4, no audio."""
    return encode_clip(os.path.join(clip_dir, "plain.mp4"), scene_frames(10))


@pytest.fixture(scope="session")
def full_mp4(clip_dir) -> Clip:
    """12 shaky frames at irregular times (VFR, 1/12800 s), 90 degree display rotation, 1 s of stereo AAC,
    8:9 pixels."""
    return encode_clip(os.path.join(clip_dir, "full.mp4"), scene_frames(len(VFR_PTS), seed=1, shaky=True), pts=VFR_PTS,
                       time_base=Fraction(1, 12800), rotation=90, audio_seconds=1.0,
                       sample_aspect_ratio=Fraction(8, 9))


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
def zero_frame_mkv(clip_dir) -> str:
    """A video stream without a single frame (next to 0.2 s of audio)."""
    path = os.path.join(clip_dir, "zero_frames.mkv")
    require_encoder("libx264")
    require_encoder("aac")
    with av.open(path, "w") as out:
        stream = out.add_stream("libx264", rate=25)
        stream.width, stream.height, stream.pix_fmt = WIDTH, HEIGHT, "yuv420p"
        _encode_sine(out, out.add_stream("aac", rate=44100, layout="stereo"), 44100, 0.2)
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
def faststart_mp4(clip_dir) -> Clip:
    """16 frames in an MP4 with its index (moov) first, so that a cut copy still opens."""
    path = os.path.join(clip_dir, "faststart.mp4")
    require_encoder("libx264")
    frames = scene_frames(16, seed=2)
    with av.open(path, "w", options={"movflags": "faststart"}) as out:
        stream = out.add_stream("libx264", rate=25)
        stream.width, stream.height, stream.pix_fmt = WIDTH, HEIGHT, "yuv420p"
        for array in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(array, format="rgb24")):
                out.mux(packet)
        for packet in stream.encode(None):
            out.mux(packet)
    return Clip(path, len(frames), WIDTH, HEIGHT, decoded_pts(path), Fraction(1, 12800))


def _write_prefix(source: str, path: str, size: int) -> str:
    with open(source, "rb") as handle:
        data = handle.read()
    with open(path, "wb") as handle:
        handle.write(data[:size])
    return path


@pytest.fixture(scope="session")
def truncated_mp4(clip_dir, faststart_mp4) -> str:
    """``faststart_mp4`` cut in the middle of a packet: it opens, then fails mid-stream."""
    with av.open(faststart_mp4.path) as container:
        packet = [p for p in container.demux(video=0) if p.size > 0][9]
    return _write_prefix(faststart_mp4.path, os.path.join(clip_dir, "truncated.mp4"), packet.pos + packet.size // 2)


@pytest.fixture(scope="session")
def cut_mp4(clip_dir, faststart_mp4) -> str:
    """``faststart_mp4`` cut right after its 10th packet: no damaged packet, the video just ends early."""
    with av.open(faststart_mp4.path) as container:
        packet = [p for p in container.demux(video=0) if p.size > 0][9]
    return _write_prefix(faststart_mp4.path, os.path.join(clip_dir, "cut.mp4"), packet.pos + packet.size)


@pytest.fixture(scope="session")
def cut_one_frame_mp4(clip_dir, faststart_mp4) -> str:
    """``faststart_mp4`` cut right after its first packet: the header states 16 frames, 1 decodes."""
    with av.open(faststart_mp4.path) as container:
        packet = [p for p in container.demux(video=0) if p.size > 0][0]
    return _write_prefix(faststart_mp4.path, os.path.join(clip_dir, "cut_one.mp4"), packet.pos + packet.size)


@pytest.fixture(scope="session")
def truncated_plain_mp4(clip_dir, plain_mp4) -> str:
    """``plain_mp4`` (index at the end) cut in half: the index is gone, FFmpeg cannot open it."""
    return _write_prefix(plain_mp4.path, os.path.join(clip_dir, "truncated_plain.mp4"),
                         os.path.getsize(plain_mp4.path) // 2)
