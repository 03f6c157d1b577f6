"""What the motion pass reads, and reading it ahead before torch loads."""

import dataclasses
import os
import subprocess
import sys
from fractions import Fraction

import av
import numpy as np
import pytest

from stn_stab.io.decode_process import fork_available
from stn_stab.io.decoding import FrameDecoder
from stn_stab.motion_input import (
    MotionInput,
    ProcessMotionInput,
    motion_decoder,
    motion_shrink_factor,
    render_decoder,
)


@pytest.fixture(scope="module")
def clip_720p(tmp_path_factory) -> str:
    """12 frames of 1280x720 noise, H.264."""
    path = os.path.join(str(tmp_path_factory.mktemp("motion_input")), "clip.mp4")
    rng = np.random.default_rng(0)
    with av.open(path, "w") as out:
        stream = out.add_stream("libx264", rate=Fraction(25))
        stream.width, stream.height, stream.pix_fmt = 1280, 720, "yuv420p"
        for _ in range(12):
            frame = av.VideoFrame.from_ndarray(rng.integers(0, 256, (720, 1280, 3), dtype=np.uint8), format="rgb24")
            out.mux(stream.encode(frame))
        out.mux(stream.encode(None))
    return path


class TestMotionShrinkFactor:
    def test_factor(self):
        assert motion_shrink_factor(720, 1280) == 3
        assert motion_shrink_factor(1080, 1920) == 4
        assert motion_shrink_factor(2160, 3840) == 9
        assert motion_shrink_factor(200, 640) == 1  # already near the estimator's 120 px
        assert motion_shrink_factor(1280, 720) == 2  # portrait: the width limits it


class TestMotionDecoder:
    def test_config(self, clip_720p):
        decoder = motion_decoder(clip_720p)
        assert (decoder.config.pixel_format, decoder.config.shrink, decoder.config.decode_threads) == ("luma", 3, 1)
        assert decoder.output_size == (426, 240)


class TestMotionInput:
    def test_frames_equal_the_decoders(self, clip_720p):
        with MotionInput(motion_decoder(clip_720p), ahead=4) as ahead:
            got = [(image.copy(), stamp) for image, stamp in ahead.frames]
            assert ahead.decoded_all
        expected = list(FrameDecoder(clip_720p, "luma", shrink=3))
        assert len(got) == len(expected) == 12
        assert all(np.array_equal(a, b) and s == t for (a, s), (b, t) in zip(got, expected, strict=True))

    def test_decodes_before_anyone_asks(self, clip_720p):
        ahead = MotionInput(motion_decoder(clip_720p), ahead=64)
        try:
            ahead.frames._thread.join(10.0)
            assert ahead.decoded_all and ahead.frames._buffer.qsize() == 13  # 12 frames and the end mark
        finally:
            ahead.close()

    def test_keeps_the_decoded_frames_for_the_render_pass(self, clip_720p):
        with MotionInput(motion_decoder(clip_720p), ahead=4, cache_bytes=2 ** 26) as ahead:
            assert ahead.decoded_frames() is None  # not before the motion pass has read everything
            got = [image.copy() for image, _ in ahead.frames]
            cache = ahead.decoded_frames()
        assert cache is not None and len(cache) == len(got) == 12 and cache.first_index == 0
        renderer = FrameDecoder(clip_720p, "yuv420p")
        assert all(np.array_equal(a, b) for (a, _), (b, _) in zip(renderer.replay(cache), renderer, strict=True))

    def test_no_cache_by_default_and_the_last_frames_when_small(self, clip_720p):
        with MotionInput(motion_decoder(clip_720p)) as ahead:
            list(ahead.frames)
            assert ahead.cache is None and ahead.decoded_frames() is None
        with MotionInput(motion_decoder(clip_720p), cache_bytes=5 * 2 ** 20) as ahead:  # 12 frames need ~17 MB
            list(ahead.frames)
            cache = ahead.decoded_frames()
        assert cache is not None and len(cache) == 3 and cache.first_index == 9  # 1.4 MB each
        renderer = FrameDecoder(clip_720p, "yuv420p")
        assert all(np.array_equal(a, b) for (a, _), (b, _) in zip(renderer.replay(cache), renderer, strict=True))

    def test_start_is_quiet_about_bad_input(self, tmp_path):
        assert MotionInput.start(str(tmp_path / "missing.mp4")) is None
        (tmp_path / "notes.mp4").write_text("not a video")
        assert MotionInput.start(str(tmp_path / "notes.mp4")) is None

    def test_close_stops_the_thread(self, clip_720p):
        ahead = MotionInput.start(clip_720p, in_process=False)
        assert isinstance(ahead, MotionInput)
        ahead.close()
        assert not ahead.frames._thread.is_alive()

    def test_start_forks_where_it_can(self, clip_720p):
        ahead = MotionInput.start(clip_720p)
        try:
            assert isinstance(ahead, ProcessMotionInput if fork_available() else MotionInput)
        finally:
            ahead.close()

    def test_needs_no_torch(self):
        # started by the command line before torch loads; the command line's front module is torch-free too
        code = "import sys; import stn_stab.motion_input, stn_stab.cli.stabilize; sys.exit('torch' in sys.modules)"
        assert subprocess.run([sys.executable, "-c", code]).returncode == 0


@pytest.mark.skipif(not fork_available(), reason="needs os.fork (Linux)")
class TestProcessMotionInput:
    def test_frames_equal_the_threads(self, clip_720p):
        with MotionInput(motion_decoder(clip_720p), ahead=4) as thread:
            expected = [(image.copy(), stamp) for image, stamp in thread.frames]
        with ProcessMotionInput(motion_decoder(clip_720p), ahead=4) as process:
            got = [(image.copy(), stamp) for image, stamp in process.frames]
            assert process.decoded_all
        assert len(got) == len(expected) == 12
        assert all(np.array_equal(a, b) and s == t for (a, s), (b, t) in zip(got, expected, strict=True))

    def test_keeps_the_render_pass_frames(self, clip_720p):
        with ProcessMotionInput(motion_decoder(clip_720p), ahead=4, cache_bytes=5 * 2 ** 20) as process:
            assert process.decoded_frames() is None
            list(process.frames)
            kept = process.decoded_frames()
        assert kept is not None and len(kept) == 3 and kept.first_index == 9  # 1.4 MB each, as the thread's
        renderer = FrameDecoder(clip_720p, "yuv420p")
        assert kept.can_replay(renderer) and not kept.can_replay(FrameDecoder(clip_720p, "rgb24"))
        assert all(np.array_equal(a, b) and s == t
                   for (a, s), (b, t) in zip(kept.replay(renderer), renderer, strict=True))

    def test_no_cache_by_default(self, clip_720p):
        with ProcessMotionInput(motion_decoder(clip_720p)) as process:
            list(process.frames)
            assert process.decoded_frames() is None


class TestRenderDecoder:
    def test_packed_i420_of_even_sizes_only(self, clip_720p):
        decoder = render_decoder(clip_720p, motion_decoder(clip_720p).info)
        assert decoder.config.pixel_format == "yuv420p" and decoder.config.shrink == 1
        odd = dataclasses.replace(motion_decoder(clip_720p).info, width=1279)
        assert render_decoder(clip_720p, odd) is None
