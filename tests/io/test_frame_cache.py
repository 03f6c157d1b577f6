"""FrameCache: decoded frames kept within a budget, and FrameDecoder.decode(cache) / convert."""

import subprocess
import sys
import threading

import av
import numpy as np
import pytest

from stn_stab.io.decoding import FrameDecoder
from stn_stab.io.errors import CorruptVideoError
from stn_stab.io.frame_cache import FrameCache, frame_bytes


def _decoded_with(path: str, pixel_format: str, max_bytes: int, **kwargs):
    decoder = FrameDecoder(path, pixel_format, **kwargs)
    cache = FrameCache(max_bytes)
    images = [(image.copy(), stamp) for image, stamp in decoder.decode(cache)]
    return decoder, cache, images


class TestFrameCache:
    def test_keeps_a_video_that_fits(self, square_mp4):
        decoder, cache, images = _decoded_with(square_mp4.path, "rgb24", 10 ** 8)
        assert cache.complete and not cache.overflowed and len(cache) == 30 == len(images)
        # 64x48 yuv420p: 3072 + 2 * 768 bytes of pixels, plus the rows' padding
        assert cache.nbytes >= 30 * 64 * 48 * 3 // 2

    def test_convert_gives_the_decoders_frames(self, vfr_mp4):
        # the timestamps too: a variable frame rate's are not a multiple of anything
        for pixel_format in ("rgb24", "luma", "yuv420p"):
            decoder, cache, images = _decoded_with(vfr_mp4.path, pixel_format, 10 ** 8)
            converted = list(decoder.convert(cache.take()))
            assert len(converted) == len(images) == len(vfr_mp4.pts)
            assert all(np.array_equal(a, b) and s == t for (a, s), (b, t) in zip(converted, images, strict=True))

    def test_another_conversion_of_the_same_frames(self, square_mp4):
        # the motion pass decodes luma; the render pass converts the kept frames to its own format
        _, cache, _ = _decoded_with(square_mp4.path, "luma", 10 ** 8, shrink=2)
        renderer = FrameDecoder(square_mp4.path, "yuv420p")
        converted = list(renderer.convert(cache.take()))
        decoded = list(renderer)
        assert all(np.array_equal(a, b) and s == t for (a, s), (b, t) in zip(converted, decoded, strict=True))

    def test_overflow_drops_everything(self, square_mp4):
        with av.open(square_mp4.path) as container:
            one = frame_bytes(next(container.decode(video=0)))
        decoder, cache, images = _decoded_with(square_mp4.path, "rgb24", 10 * one)
        assert len(images) == 30  # the decoding itself is unaffected
        assert cache.overflowed and not cache.complete and len(cache) == 0 and cache.nbytes == 0
        with pytest.raises(RuntimeError, match="not complete"):
            cache.take()

    def test_exact_budget_fits(self, square_mp4):
        _, full, _ = _decoded_with(square_mp4.path, "rgb24", 10 ** 8)
        _, exact, _ = _decoded_with(square_mp4.path, "rgb24", full.nbytes)
        _, short, _ = _decoded_with(square_mp4.path, "rgb24", full.nbytes - 1)
        assert exact.complete and not short.complete

    def test_a_video_stated_too_long_is_not_kept_at_all(self, square_mp4):
        _, full, _ = _decoded_with(square_mp4.path, "rgb24", 10 ** 8)
        stated_long = FrameCache(full.nbytes, expected_frames=31)  # 31 frames of this size would not fit
        decoder = FrameDecoder(square_mp4.path)
        frames = decoder.decode(stated_long)
        next(frames)
        assert stated_long.overflowed and len(stated_long) == 0  # from the first frame on
        frames.close()
        stated_right = FrameCache(full.nbytes, expected_frames=30)
        assert len(list(decoder.decode(stated_right))) == 30 and stated_right.complete

    def test_zero_budget_keeps_nothing(self, square_mp4):
        _, cache, _ = _decoded_with(square_mp4.path, "rgb24", 0)
        assert cache.overflowed and not cache.complete

    def test_unfinished_decoding_is_not_complete(self, square_mp4):
        cache = FrameCache(10 ** 8)
        frames = FrameDecoder(square_mp4.path).decode(cache)
        next(frames)
        next(frames)
        assert len(cache) == 2 and not cache.complete
        frames.close()  # stopped early: it did not see the whole video
        assert not cache.complete

    def test_failed_decoding_is_not_complete(self, corrupt_mp4):
        cache = FrameCache(10 ** 8)
        with pytest.raises(CorruptVideoError):
            for _ in FrameDecoder(corrupt_mp4.path).decode(cache):
                pass
        assert not cache.complete

    def test_max_frames_completes_with_those_frames(self, square_mp4):
        decoder, cache, images = _decoded_with(square_mp4.path, "gray", 10 ** 8, max_frames=7)
        assert cache.complete and len(cache) == 7 == len(images)

    def test_take_once_and_releases(self, square_mp4):
        _, cache, _ = _decoded_with(square_mp4.path, "rgb24", 10 ** 8)
        taken = cache.take()
        assert not cache.complete and len(cache) == 0 and cache.nbytes == 0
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
        assert cache.complete and len(list(decoder.convert(cache.take()))) == 60

    def test_errors(self):
        with pytest.raises(ValueError, match="max_bytes"):
            FrameCache(-1)
        with pytest.raises(TypeError, match="max_bytes"):
            FrameCache(1.5)
        with pytest.raises(ValueError, match="expected_frames"):
            FrameCache(10, expected_frames=-1)

    def test_needs_no_torch(self):
        code = "import sys; import stn_stab.io.frame_cache; sys.exit('torch' in sys.modules)"
        assert subprocess.run([sys.executable, "-c", code]).returncode == 0
