"""FrameCache: the last decoded frames that fit a budget, and FrameDecoder.decode(cache) / replay."""

import subprocess
import sys
import threading

import av
import numpy as np
import pytest

from stn_stab.io.decoding import FrameDecoder
from stn_stab.io.errors import CorruptVideoError
from stn_stab.io.frame_cache import FrameCache, decoded_frame_bytes, frame_bytes, frame_cache_budget


def _one_frame_bytes(path: str) -> int:
    with av.open(path) as container:
        return frame_bytes(next(container.decode(video=0)))


def _decoded_with(path: str, pixel_format: str, max_bytes: int, **kwargs):
    decoder = FrameDecoder(path, pixel_format, **kwargs)
    cache = FrameCache(max_bytes)
    images = [(image.copy(), stamp) for image, stamp in decoder.decode(cache)]
    return decoder, cache, images


class TestFrameCache:
    def test_keeps_a_video_that_fits(self, square_mp4):
        decoder, cache, images = _decoded_with(square_mp4.path, "rgb24", 10 ** 8)
        assert cache.complete and cache.first_index == 0 and len(cache) == 30 == len(images)
        # 64x48 yuv420p: 3072 + 2 * 768 bytes of pixels, plus the rows' padding
        assert cache.nbytes >= 30 * 64 * 48 * 3 // 2

    def test_replay_gives_the_decoders_frames(self, vfr_mp4):
        # the timestamps too: a variable frame rate's are not a multiple of anything
        for pixel_format in ("rgb24", "luma", "yuv420p"):
            decoder, cache, images = _decoded_with(vfr_mp4.path, pixel_format, 10 ** 8)
            replayed = list(decoder.replay(cache))
            assert len(replayed) == len(images) == len(vfr_mp4.pts)
            assert all(np.array_equal(a, b) and s == t for (a, s), (b, t) in zip(replayed, images, strict=True))

    def test_another_format_of_the_same_frames(self, square_mp4):
        # the motion pass decodes luma; the render pass converts the kept frames to its own format
        _, cache, _ = _decoded_with(square_mp4.path, "luma", 10 ** 8, shrink=2)
        renderer = FrameDecoder(square_mp4.path, "yuv420p")
        replayed = list(renderer.replay(cache))
        decoded = list(renderer)
        assert all(np.array_equal(a, b) and s == t for (a, s), (b, t) in zip(replayed, decoded, strict=True))

    def test_keeps_the_last_frames_that_fit(self, vfr_mp4):
        one = _one_frame_bytes(vfr_mp4.path)
        decoder, cache, images = _decoded_with(vfr_mp4.path, "rgb24", 7 * one)
        assert cache.complete and len(cache) == 7 and cache.first_index == len(images) - 7
        assert cache.nbytes == 7 * one
        # replayed: the frames before the kept ones decoded again, the kept ones converted, timestamps included
        replayed = list(decoder.replay(cache))
        assert all(np.array_equal(a, b) and s == t for (a, s), (b, t) in zip(replayed, images, strict=True))

    def test_replay_decodes_only_the_frames_not_kept(self, square_mp4, monkeypatch):
        one = _one_frame_bytes(square_mp4.path)
        decoder, cache, _ = _decoded_with(square_mp4.path, "rgb24", 12 * one)
        decoded = []
        real = decoder._decoded_frames

        def counting(*args):
            for frame in real(*args):
                decoded.append(frame.pts)
                yield frame

        monkeypatch.setattr(decoder, "_decoded_frames", counting)
        assert len(list(decoder.replay(cache))) == 30
        assert len(decoded) == 18  # the decoding stopped where the kept frames begin

    def test_exact_budget_fits(self, square_mp4):
        _, full, _ = _decoded_with(square_mp4.path, "rgb24", 10 ** 8)
        _, exact, _ = _decoded_with(square_mp4.path, "rgb24", full.nbytes)
        _, short, _ = _decoded_with(square_mp4.path, "rgb24", full.nbytes - 1)
        assert exact.first_index == 0 and short.first_index == 1 and len(short) == 29

    def test_zero_budget_keeps_nothing(self, square_mp4):
        decoder, cache, images = _decoded_with(square_mp4.path, "rgb24", 0)
        assert cache.complete and len(cache) == 0 and cache.first_index == 30
        replayed = list(decoder.replay(cache))  # everything decoded again
        assert all(np.array_equal(a, b) and s == t for (a, s), (b, t) in zip(replayed, images, strict=True))

    def test_a_file_that_gives_fewer_frames_the_second_time(self, square_mp4, long_mp4):
        # a replay must not shift frames: if the file decodes to fewer frames than before, it is an error
        one = _one_frame_bytes(long_mp4.path)
        long_decoder, cache, _ = _decoded_with(long_mp4.path, "gray", 10 * one)
        assert cache.first_index == 50
        shorter = FrameDecoder(square_mp4.path, "gray")  # 30 frames of the same size
        with pytest.raises(CorruptVideoError, match="fewer frames"):
            list(shorter.replay(cache))

    def test_unfinished_decoding_is_not_complete(self, square_mp4):
        cache = FrameCache(10 ** 8)
        frames = FrameDecoder(square_mp4.path).decode(cache)
        next(frames)
        next(frames)
        assert len(cache) == 2 and not cache.complete
        frames.close()  # stopped early: it did not see the whole video
        assert not cache.complete
        with pytest.raises(RuntimeError, match="not complete"):
            cache.take()

    def test_failed_decoding_is_not_complete(self, corrupt_mp4):
        cache = FrameCache(10 ** 8)
        with pytest.raises(CorruptVideoError):
            for _ in FrameDecoder(corrupt_mp4.path, strict=True).decode(cache):
                pass
        assert not cache.complete

    def test_max_frames_completes_with_those_frames(self, square_mp4):
        decoder, cache, images = _decoded_with(square_mp4.path, "gray", 10 ** 8, max_frames=7)
        assert cache.complete and len(cache) == 7 == len(images)

    def test_take_once_and_releases(self, square_mp4):
        _, cache, _ = _decoded_with(square_mp4.path, "rgb24", 10 ** 8)
        first, taken = cache.take()
        assert first == 0 and not cache.complete and len(cache) == 0 and cache.nbytes == 0
        assert len(list(taken)) == 30
        with pytest.raises(RuntimeError):
            cache.take()

    def test_clear(self, square_mp4):
        _, cache, _ = _decoded_with(square_mp4.path, "rgb24", 10 ** 8)
        cache.clear()
        assert not cache.complete and len(cache) == 0

    def test_filled_in_another_thread(self, long_mp4):
        decoder = FrameDecoder(long_mp4.path, "gray")
        cache = FrameCache(10 ** 8)
        worker = threading.Thread(target=lambda: [None for _ in decoder.decode(cache)])
        worker.start()
        worker.join(30.0)
        assert cache.complete and len(list(decoder.replay(cache))) == 60

    def test_decoding_closes_the_file_when_stopped(self, square_mp4, monkeypatch):
        import stn_stab.io.decoding as decoding

        class Recorded:  # the container, with its close() recorded
            def __init__(self, container):
                self.container, self.closed = container, False

            def __getattr__(self, name):
                return getattr(self.container, name)

            def close(self):
                self.closed = True
                self.container.close()

        containers = []
        real_open = decoding.open_input
        monkeypatch.setattr(decoding, "open_input", lambda path: containers.append(Recorded(real_open(path)))
                            or containers[-1])
        assert len(list(FrameDecoder(square_mp4.path, max_frames=3))) == 3  # stopped by max_frames
        partial = FrameDecoder(square_mp4.path).decode()
        next(partial)
        assert not containers[-1].closed
        partial.close()  # stopped by its consumer
        one = _one_frame_bytes(square_mp4.path)
        decoder, cache, _ = _decoded_with(square_mp4.path, "rgb24", 12 * one)
        replay = decoder.replay(cache)
        for _ in range(18):  # the frames before the kept ones come from the file...
            next(replay)
        next(replay)
        assert containers[-1].closed  # ...which is closed when the first kept frame is asked for
        assert len(containers) == 4 and all(c.closed for c in containers)

    def test_errors(self):
        with pytest.raises(ValueError, match="max_bytes"):
            FrameCache(-1)
        with pytest.raises(TypeError, match="max_bytes"):
            FrameCache(1.5)

    def test_needs_no_torch(self):
        code = "import sys; import stn_stab.io.frame_cache; sys.exit('torch' in sys.modules)"
        assert subprocess.run([sys.executable, "-c", code]).returncode == 0


class TestFrameCacheBudget:
    """The budget is a few seconds of the input's frames, at most the given maximum."""

    def _info(self, square_mp4, **changes):
        import dataclasses

        from stn_stab.io.probe import probe_video

        return dataclasses.replace(probe_video(square_mp4.path), **changes)

    @pytest.mark.parametrize("pix_fmt, expected", [("yuv420p", 1280 * 720 * 3 // 2), ("nv12", 1280 * 720 * 3 // 2),
                                                   ("rgb24", 1280 * 720 * 3), ("yuv444p", 1280 * 720 * 3),
                                                   ("yuv420p10le", 1280 * 720 * 3)])
    def test_decoded_frame_bytes(self, square_mp4, pix_fmt, expected):
        bit_depth = 10 if "10" in pix_fmt else 8
        info = self._info(square_mp4, width=1280, height=720, pix_fmt=pix_fmt, bit_depth=bit_depth)
        assert decoded_frame_bytes(info) == expected

    def test_against_real_frames(self, square_mp4):
        # the estimate, with its padding allowance, holds at least the frames FFmpeg's buffers take
        from stn_stab.io.probe import probe_video

        info = probe_video(square_mp4.path)
        budget = frame_cache_budget(info, 10 ** 9, seconds=0.2)  # 5 frames at 25 fps
        cache = FrameCache(budget)
        for _ in FrameDecoder(square_mp4.path).decode(cache):
            pass
        assert 5 <= len(cache) <= 10 and cache.nbytes <= budget

    def test_seconds_and_cap(self, square_mp4):
        info = self._info(square_mp4, width=1280, height=720, pix_fmt="yuv420p", fps=30.0)
        one = frame_cache_budget(info, 10 ** 12, seconds=1.0)
        assert frame_cache_budget(info, 10 ** 12, seconds=5.0) == 5 * one
        assert 30 * 1280 * 720 * 3 // 2 <= one < 1.25 * 30 * 1280 * 720 * 3 // 2
        assert frame_cache_budget(info, 10 ** 6, seconds=5.0) == 10 ** 6  # the user's maximum holds
        assert frame_cache_budget(info, 0) == 0
        assert frame_cache_budget(info, 10 ** 12, frame_size=100, seconds=1.0) == 30 * (100 + 6 + 3 * 64 * 720
                                                                                         + 4096)

    def test_no_frame_rate(self, square_mp4):
        info = self._info(square_mp4, fps=0.0)
        assert frame_cache_budget(info, 10 ** 12, seconds=1.0) == frame_cache_budget(
            self._info(square_mp4, fps=30.0), 10 ** 12, seconds=1.0)

    def test_errors(self, square_mp4):
        info = self._info(square_mp4)
        with pytest.raises(ValueError):
            frame_cache_budget(info, -1)
        with pytest.raises(ValueError):
            frame_cache_budget(info, 10, seconds=-1.0)
