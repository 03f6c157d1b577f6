"""The file pipeline keeps the io library's reliability promises (docs/reliability.md): the render pass gives
exactly the motion pass's frames, the overwrite policy, ``strict``, the decode report, the output's pixel format,
the frame cache sized from the input, and the smoothing units."""

import os
from fractions import Fraction

import av
import numpy as np
import pytest
import torch

from stn_stab.io.decoding import FrameDecoder
from stn_stab.io.errors import VideoError
from stn_stab.pipeline import StabilizeOptions
from stn_stab.pipeline.errors import StabilizeError
from stn_stab.pipeline.file import run_stabilize, stabilize_file

FAST = dict(method="translation-filter", frame_cache_mb=0)


def _encode(path, num_frames=24, pix_fmt="yuv420p", width=96, height=64, seed=0):
    """A panning procedural scene, H.264 at 25 fps, a keyframe every 8 frames, index first."""
    from stn_stab.data.procedural import render_scene_video

    video = render_scene_video(num_frames, height, width, torch.Generator().manual_seed(seed),
                               pan_px_per_frame=(1.0, 0.5))
    frames = (video.clamp(0, 1) * 255).round().to(torch.uint8).permute(0, 2, 3, 1).contiguous().numpy()
    with av.open(path, "w", options={"movflags": "faststart"}) as out:
        stream = out.add_stream("libx264", rate=25, options={"g": "8"})
        stream.width, stream.height, stream.pix_fmt = width, height, pix_fmt
        for index, image in enumerate(frames):
            frame = av.VideoFrame.from_ndarray(image, format="rgb24")
            frame.pts = index
            for packet in stream.encode(frame):
                out.mux(packet)
        for packet in stream.encode(None):
            out.mux(packet)
    return path


def _seconds(path):
    """The video's frame timestamps in seconds (Fractions), as FFmpeg decodes them."""
    with av.open(path) as container:
        stream = container.streams.video[0]
        return [Fraction(frame.pts) * stream.time_base for frame in container.decode(stream)]


def _garble(source, path, index):
    """``source`` with the bytes of video packet ``index`` replaced by noise (seeded)."""
    data = bytearray(open(source, "rb").read())
    with av.open(source) as container:
        packets = [(p.pos, p.size) for p in container.demux(container.streams.video[0]) if p.size > 0]
    pos, size = packets[index]
    data[pos:pos + size] = np.random.default_rng(0).integers(0, 256, size, dtype=np.uint8).tobytes()
    open(path, "wb").write(bytes(data))
    return path


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    return _encode(str(tmp_path_factory.mktemp("file") / "scene.mp4"))


@pytest.fixture(scope="module")
def damaged(tmp_path_factory, clip):
    return _garble(clip, str(tmp_path_factory.mktemp("damaged") / "damaged.mp4"), 11)


class TestRenderAlignment:
    """The render pass yields exactly the motion pass's frames, whatever its own decoding gives."""

    def test_a_render_pass_that_decodes_fewer_frames(self, clip, tmp_path, monkeypatch):
        # the render pass's decoder (not the motion pass's luma one) loses frame 5, as frame-threaded decoding
        # of a damaged file can: the output must still have every frame, at the motion pass's timestamps
        real_decode = FrameDecoder.decode

        def lossy_decode(self, cache=None):
            for index, item in enumerate(real_decode(self, cache)):
                if self.config.pixel_format == "luma" or index != 5:
                    yield item

        monkeypatch.setattr(FrameDecoder, "decode", lossy_decode)
        out = str(tmp_path / "out.mp4")
        report = stabilize_file(clip, out, **FAST)
        assert report.frames == 24 and report.frames_realigned == 1
        assert _seconds(out) == _seconds(clip)
        assert any("1 repeated, 0 dropped" in text for text in report.warnings)

    def test_a_damaged_file(self, clip, damaged, tmp_path):
        out = str(tmp_path / "out.mp4")
        with pytest.warns(RuntimeWarning):
            report = stabilize_file(damaged, out, **FAST)
        motion_stamps = [stamp for _, stamp in FrameDecoder(damaged, "luma", decode_threads=1)]
        assert report.skipped_packets >= 1 and report.frames == len(motion_stamps) < 24
        out_seconds = _seconds(out)
        assert len(out_seconds) == report.frames
        assert set(out_seconds) <= set(_seconds(clip))  # the other frames keep their timestamps
        assert any("damaged video packet" in text for text in report.warnings)

    def test_undamaged_file_is_not_realigned(self, clip, tmp_path):
        report = stabilize_file(clip, str(tmp_path / "out.mp4"), **FAST)
        assert report.frames == 24 and report.frames_realigned == 0 and report.skipped_packets == 0
        assert report.missing_frames == 0 and report.expected_frames == 24 and not report.damaged


class TestOverwrite:
    """An existing output is replaced only with ``overwrite=True`` (``-y``)."""

    def test_refused_by_default(self, clip, tmp_path):
        out = tmp_path / "out.mp4"
        out.write_bytes(b"keep me")
        with pytest.raises(StabilizeError, match=r"exists already; use -y/--overwrite to replace it"):
            stabilize_file(clip, str(out), **FAST)
        assert out.read_bytes() == b"keep me"

    def test_replaced_with_overwrite(self, clip, tmp_path):
        out = tmp_path / "out.mp4"
        out.write_bytes(b"old")
        stabilize_file(clip, str(out), overwrite=True, **FAST)
        assert len(_seconds(str(out))) == 24

    def test_side_file_refused(self, clip, tmp_path):
        side = tmp_path / "t.json"
        side.write_text("{}")
        with pytest.raises(StabilizeError, match=r"--transforms .*exists already; use -y/--overwrite"):
            stabilize_file(clip, str(tmp_path / "out.mp4"), transforms=str(side), **FAST)
        assert side.read_text() == "{}" and not (tmp_path / "out.mp4").exists()

    def test_file_appearing_during_the_run_is_not_replaced(self, clip, tmp_path, monkeypatch):
        # the check before any work passed; the file appears while rendering: the commit must not replace it
        import stn_stab.pipeline.file as file_module

        out = tmp_path / "out.mp4"
        real = file_module._plan

        def plan_then_appear(*args, **kwargs):
            result = real(*args, **kwargs)
            out.write_bytes(b"someone else's")
            return result

        monkeypatch.setattr(file_module, "_plan", plan_then_appear)
        with pytest.raises(StabilizeError, match="exists already"):
            stabilize_file(clip, str(out), **FAST)
        assert out.read_bytes() == b"someone else's"


class TestStrict:
    def test_damage_is_an_error(self, damaged, tmp_path):
        out = tmp_path / "out.mp4"
        with pytest.raises(VideoError, match=r"\(strict\)"):
            stabilize_file(damaged, str(out), strict=True, **FAST)
        assert os.listdir(tmp_path) == []

    def test_undamaged_passes(self, clip, tmp_path):
        assert stabilize_file(clip, str(tmp_path / "out.mp4"), strict=True, **FAST).frames == 24


class TestPixelFormat:
    @pytest.mark.parametrize("pix_fmt", ["yuv444p", "yuv420p"])
    def test_output_keeps_the_input_format(self, tmp_path, pix_fmt):
        source = _encode(str(tmp_path / f"{pix_fmt}.mp4"), num_frames=10, pix_fmt=pix_fmt)
        out = str(tmp_path / "out.mp4")
        report = stabilize_file(source, out, method="translation-filter")
        with av.open(out) as container:
            assert container.streams.video[0].codec_context.pix_fmt == pix_fmt
        assert report.pix_fmt == pix_fmt and not any("cannot store" in text for text in report.warnings)


class TestStreams:
    def test_subtitles_without_audio_are_kept(self, clip, tmp_path):
        # made by the ffmpeg command line (PyAV cannot encode subtitles)
        import subprocess

        imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
        srt = tmp_path / "s.srt"
        srt.write_text("1\n00:00:00,000 --> 00:00:00,500\nHello\n")
        source = str(tmp_path / "subs.mkv")
        result = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-v", "error", "-y", "-i", clip, "-i", str(srt),
                                 "-map", "0:v", "-map", "1:s", "-c:v", "copy", "-c:s", "srt", source],
                                capture_output=True, text=True, timeout=60)
        if result.returncode != 0:
            pytest.skip(f"this ffmpeg cannot make the file: {result.stderr[-200:]}")
        out_path = str(tmp_path / "out.mkv")
        report = stabilize_file(source, out_path, **FAST)
        with av.open(out_path) as container:
            assert len(container.streams.subtitles) == 1
        assert len(report.kept_streams) == 1 and report.dropped_streams == [] and not report.audio


class TestFrameCache:
    def test_budget_sized_from_the_input(self, clip):
        from stn_stab.io.frame_cache import frame_cache_budget
        from stn_stab.io.probe import probe_video
        from stn_stab.motion_input import MotionInput, ProcessMotionInput, motion_decoder

        info = probe_video(clip)
        limit = 320 * 2 ** 20
        with MotionInput(motion_decoder(clip, info), cache_bytes=limit) as thread:
            assert thread.cache.max_bytes == frame_cache_budget(info, limit) < limit
        seen = []
        import stn_stab.motion_input as motion_input

        class Recording(motion_input.DecodingProcess):
            def __init__(self, decoder, ahead, tail, cache_bytes):
                seen.append(cache_bytes)
                super().__init__(decoder, ahead, tail, cache_bytes)

        original = motion_input.DecodingProcess
        motion_input.DecodingProcess = Recording
        try:
            with ProcessMotionInput(motion_decoder(clip, info), cache_bytes=limit):
                pass
        except OSError:
            pytest.skip("no decoding process on this platform")
        finally:
            motion_input.DecodingProcess = original
        assert seen == [frame_cache_budget(info, limit, frame_size=info.width * info.height * 3 // 2)]


class TestSmoothingUnits:
    def test_passed_to_the_system(self, clip, tmp_path, monkeypatch):
        import stn_stab.pipeline.file as file_module

        calls = []
        real = file_module.build_stabilizer

        def recording(*args, **kwargs):
            calls.append(kwargs)
            return real(*args, **kwargs)

        monkeypatch.setattr(file_module, "build_stabilizer", recording)
        stabilize_file(clip, str(tmp_path / "a.mp4"), cutoff_hz=2.0, **FAST)
        stabilize_file(clip, str(tmp_path / "b.mp4"), method="translation-filter", filter_name="moving_average",
                       window_s=0.5, frame_cache_mb=0)
        assert (calls[0]["cutoff_hz"], calls[0]["window_s"]) == (2.0, None)
        assert (calls[1]["cutoff_hz"], calls[1]["window_s"]) == (None, 0.5)

    @pytest.mark.parametrize("overrides, match", [
        (dict(level=60.0, cutoff_hz=1.0), "--level and --cutoff-hz"),
        (dict(cutoff_hz=1.0, window_s=1.0), "--cutoff-hz and --window-s"),
        (dict(cutoff_hz=-1.0), "--cutoff-hz must be a positive number"),
        (dict(window_s=float("nan")), "--window-s must be a positive number"),
    ])
    def test_validated(self, overrides, match):
        with pytest.raises(StabilizeError, match=match):
            StabilizeOptions(**overrides).validate()

    def test_run_stabilize_direct(self, clip, tmp_path):
        report = run_stabilize(clip, str(tmp_path / "c.mp4"), StabilizeOptions(cutoff_hz=3.0, **FAST))
        assert report.frames == 24


class TestSummaryTable:
    def test_damage_column(self):
        from stn_stab.pipeline.batch import summary_table
        from stn_stab.pipeline.file import StabilizeReport

        damaged = StabilizeReport(input="a.mp4", output="o/a.mp4", frames=28, skipped_packets=2, missing_frames=1)
        whole = StabilizeReport(input="b.mp4", output="o/b.mp4", frames=30)
        lines = summary_table([damaged, whole]).splitlines()
        assert "damage" in lines[0]
        assert "2 skipped, 1 missing" in lines[1] and damaged.damaged
        assert lines[2].split()[-2] == "-" and not whole.damaged
