"""DecodingProcess: a FrameDecoder's frames decoded in a forked child into shared memory."""

import gc
import os
import time

import av
import cv2
import numpy as np
import pytest

from stn_stab.io.decode_process import DecodingProcess, SharedFrameTail, fork_available, same_images
from stn_stab.io.decoding import FrameDecoder
from stn_stab.io.errors import CorruptVideoError

pytestmark = pytest.mark.skipif(not fork_available(), reason="needs os.fork (Linux)")


def copied(frames):
    # each image is a view of a slot that the child reuses once the next frame has been taken
    return [(np.array(image), stamp) for image, stamp in frames]


def assert_same_frames(got, expected):
    assert len(got) == len(expected) > 0
    for (image, stamp), (ref_image, ref_stamp) in zip(got, expected, strict=True):
        assert stamp == ref_stamp
        np.testing.assert_array_equal(image, ref_image)


def child_is_gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


class TestSameImages:
    def test_same_images_ignores_threads(self, square_mp4):
        assert same_images(FrameDecoder(square_mp4.path, "yuv420p"), FrameDecoder(square_mp4.path, "yuv420p", 1, 1))
        assert not same_images(FrameDecoder(square_mp4.path, "yuv420p"), FrameDecoder(square_mp4.path, "rgb24"))


class TestDecodingProcess:
    @pytest.mark.parametrize("pixel_format, shrink", [("luma", 2), ("yuv420p", 1), ("rgb24", 1)])
    def test_frames_equal_the_decoders(self, square_mp4, pixel_format, shrink):
        decoder = FrameDecoder(square_mp4.path, pixel_format, shrink)
        with DecodingProcess(decoder, ahead=64) as process:
            got = copied(process)
            assert process.produced_all
        assert_same_frames(got, list(decoder))

    def test_a_small_ring_waits_for_the_consumer(self, square_mp4):
        decoder = FrameDecoder(square_mp4.path, "luma")
        process = DecodingProcess(decoder, ahead=3)
        frames = iter(process)
        got = copied([next(frames)])
        time.sleep(0.5)  # ample for 30 tiny frames: the child still waits for free slots
        assert not process.produced_all
        got += copied(frames)
        assert process.produced_all
        assert_same_frames(got, list(decoder))

    def test_forks_after_opencv_and_pyav_have_used_threads(self, square_mp4):
        # both libraries' thread pools, started in the parent, are missing in a forked child
        cv2.resize(np.zeros((720, 1280), np.uint8), (426, 240), interpolation=cv2.INTER_AREA)
        next(iter(FrameDecoder(square_mp4.path, "rgb24")))
        np.array(av.VideoFrame(64, 48, "yuv420p").to_ndarray(format="rgb24"))
        decoder = FrameDecoder(square_mp4.path, "gray", shrink=2)
        assert_same_frames(copied(DecodingProcess(decoder, ahead=4)), list(decoder))
        assert cv2.getNumThreads() > 1 or os.cpu_count() == 1  # the parent's pool is as it was

    def test_a_ring_of_one(self, long_mp4):
        decoder = FrameDecoder(long_mp4.path, "gray", shrink=2)
        assert_same_frames(copied(DecodingProcess(decoder, ahead=1)), list(decoder))

    def test_keeps_the_last_frames_in_the_render_format(self, square_mp4):
        decoder = FrameDecoder(square_mp4.path, "luma", 2)
        renderer = FrameDecoder(square_mp4.path, "yuv420p")
        budget = 5 * (8 + 72 * 64)  # five packed 64x48 I420 frames and their timestamps
        with DecodingProcess(decoder, ahead=8, tail_decoder=renderer, tail_bytes=budget) as process:
            assert process.tail() is None  # not before the whole video has been read
            copied(process)
            tail = process.tail()
        assert isinstance(tail, SharedFrameTail) and len(tail) == 5 and tail.first_index == 25
        assert tail.can_replay(FrameDecoder(square_mp4.path, "yuv420p", decode_threads=1))
        assert_same_frames(copied(tail.replay(renderer)), list(renderer))

    def test_a_tail_of_another_format_is_refused(self, square_mp4):
        renderer = FrameDecoder(square_mp4.path, "yuv420p")
        with DecodingProcess(FrameDecoder(square_mp4.path, "luma"), 64, renderer, 2 ** 20) as process:
            copied(process)
            tail = process.tail()
        rgb = FrameDecoder(square_mp4.path, "rgb24")
        assert len(tail) == 30 and tail.first_index == 0 and not tail.can_replay(rgb)
        with pytest.raises(ValueError, match="kept frames"):
            tail.replay(rgb)

    def test_no_tail_without_a_budget(self, square_mp4):
        decoder = FrameDecoder(square_mp4.path, "luma")
        with DecodingProcess(decoder, 64, FrameDecoder(square_mp4.path, "yuv420p"), 0) as process:
            copied(process)
            assert process.produced_all and process.tail() is None

    def test_corrupt_data_raises_in_the_parent(self, corrupt_mp4):
        decoder = FrameDecoder(corrupt_mp4.path, "luma", strict=True)
        with pytest.raises(CorruptVideoError) as expected:
            list(decoder)
        seen = 0
        with pytest.raises(CorruptVideoError) as raised:
            for _ in DecodingProcess(decoder, ahead=4):
                seen += 1
        assert str(raised.value) == str(expected.value) and 0 < seen < 40

    def test_skipped_packets_are_reported_in_the_parent(self, corrupt_mp4):
        decoder = FrameDecoder(corrupt_mp4.path, "luma")
        with pytest.warns(RuntimeWarning, match="1 damaged video packet"):
            alone = len(list(decoder))
        expected = decoder.last_report
        decoder.last_report = None
        with pytest.warns(RuntimeWarning, match="1 damaged video packet"):
            got = copied(DecodingProcess(decoder, ahead=4))
        assert len(got) == alone and decoder.last_report == expected
        assert expected.skipped_packets == 1 and expected.expected_frames == 40 and expected.frames == alone

    def test_warnings_reach_the_parent(self, tmp_path, noise_faststart_mp4):
        with av.open(noise_faststart_mp4.path) as container:
            packets = [p for p in container.demux(video=0) if p.size > 0]
        end = packets[20].pos + packets[20].size  # cut after a packet: fewer frames than the header says
        path = str(tmp_path / "cut.mp4")
        with open(noise_faststart_mp4.path, "rb") as handle:
            open(path, "wb").write(handle.read()[:end])
        with pytest.warns(RuntimeWarning, match="ended after 21 of the 40 frames"):
            got = copied(DecodingProcess(FrameDecoder(path, "luma"), ahead=64))
        assert len(got) == 21

    def test_the_child_leaves_the_parents_garbage_alone(self, tmp_path, square_mp4, monkeypatch):
        # the parent's uncollected garbage is copied into the child; collecting it there once hung the suite
        # (a PyAV codec context in it joined decoding threads the child does not have)
        marker = tmp_path / "collected_in"
        parent = os.getpid()

        class Finalized:
            def __del__(self):
                marker.write_text("child" if os.getpid() != parent else "parent")

        real_decode = FrameDecoder.decode

        def collecting_decode(decoder, *args, **kwargs):
            gc.collect()  # in the child: what a collection there would find
            return real_decode(decoder, *args, **kwargs)

        monkeypatch.setattr(FrameDecoder, "decode", collecting_decode)
        was_enabled = gc.isenabled()
        gc.disable()  # so that the cycle is still there when the child is forked
        try:
            cycle = [Finalized()]
            cycle.append(cycle)
            del cycle
            got = copied(DecodingProcess(FrameDecoder(square_mp4.path, "luma"), ahead=64))
        finally:
            if was_enabled:
                gc.enable()
        assert len(got) == 30
        assert not marker.exists()
        gc.collect()
        assert marker.read_text() == "parent"

    def test_close_ends_the_child_at_once(self, long_mp4):
        process = DecodingProcess(FrameDecoder(long_mp4.path, "rgb24"), ahead=1)
        pid = process.pid
        next(iter(process))
        process.close()
        assert process.pid == 0 and child_is_gone(pid)
        process.close()  # twice is harmless

    def test_the_child_ends_with_the_iteration(self, square_mp4):
        process = DecodingProcess(FrameDecoder(square_mp4.path, "luma"), ahead=64)
        pid = process.pid
        copied(process)
        assert process.pid == 0 and child_is_gone(pid)

    def test_errors(self, square_mp4, long_mp4):
        decoder = FrameDecoder(square_mp4.path, "luma")
        with pytest.raises(ValueError, match="ahead"):
            DecodingProcess(decoder, ahead=0)
        with pytest.raises(ValueError, match="same file"):
            DecodingProcess(decoder, 4, FrameDecoder(long_mp4.path, "yuv420p"), 2 ** 20)
