import pytest
import torch

from stn_stab.motion.estimator import MotionEstimator
from stn_stab.streaming import (
    StreamedMotion,
    estimate_stream,
    render_stream,
    shrunk_to_frame_pixels,
)

from .test_stabilizer import tiny_estimator, tiny_module, video


def batches(frames: torch.Tensor, sizes):
    start = 0
    for size in sizes:
        yield frames[start:start + size]
        start += size
    assert start == frames.shape[0]


class TestEstimateStream:
    @pytest.mark.parametrize("lags", [[1], [1, 2, 3, 4, 5]])
    @pytest.mark.parametrize("sizes", [[9], [1, 1, 1, 1, 1, 1, 1, 1, 1], [2, 5, 1, 1], [4, 3, 2]])
    def test_equals_lagged(self, lags, sizes):
        est = tiny_estimator()
        frames = video(9)
        counts = []
        motion = estimate_stream(batches(frames, sizes), est, lags, on_batch=counts.append)
        with torch.no_grad():
            expected, valid = est.lagged(frames, lags)
        assert isinstance(motion, StreamedMotion) and motion.num_replaced == 0
        assert motion.past_homo_cur.shape == (9, len(lags), 3, 3)
        assert torch.equal(motion.valid, valid)
        # pixel units: float32 sums over differently composed batches agree to ~1e-5 px
        torch.testing.assert_close(motion.past_homo_cur, expected, atol=1e-4, rtol=0.0)
        assert counts == sizes

    def test_errors(self):
        est = tiny_estimator()
        with pytest.raises(ValueError, match="no frames"):
            estimate_stream(iter([]), est, [1])
        with pytest.raises(ValueError, match="N > 0"):
            estimate_stream(iter([video(2)[0]]), est, [1])


class TestRenderStream:
    @pytest.mark.parametrize("synthesis", ["warp", "translate"])
    def test_equals_render(self, synthesis):
        module = tiny_module(synthesis)
        frames = video(7)
        with torch.no_grad():
            corrections = module.plan(*module.estimate(frames), frames.shape[-2], frames.shape[-1])
            expected = module.render(frames, corrections)
        out = torch.cat(list(render_stream(batches(frames, [3, 1, 3]), module, corrections.double())), dim=0)
        assert out.dtype == frames.dtype
        torch.testing.assert_close(out, expected, atol=1e-6, rtol=0.0)

    @pytest.mark.parametrize("synthesis", ["warp", "translate"])
    def test_uint8_frames_stay_uint8(self, synthesis):
        # the CLI's CPU path: whole-pixel shifts or OpenCV's warp on the decoded uint8 frames
        module = tiny_module(synthesis)
        frames = video(5)
        with torch.no_grad():
            corrections = module.plan(*module.estimate(frames), frames.shape[-2], frames.shape[-1])
            expected = module.render(frames, corrections) * 255.0
        frames_u8 = (frames * 255.0).round().to(torch.uint8)
        out = torch.cat(list(render_stream(batches(frames_u8, [2, 3]), module, corrections.double())), dim=0)
        assert out.dtype == torch.uint8 and out.shape == expected.shape
        diff = (out.double() - expected.double()).abs()
        assert diff.mean() < 1.0 and diff.max() <= (1.0 if synthesis == "translate" else 12.0)

    def test_too_many_frames(self):
        module = tiny_module()
        frames = video(3)
        with pytest.raises(ValueError, match="more frames"):
            list(render_stream(batches(frames, [2, 1]), module, torch.eye(3).repeat(2, 1, 1)))


class TestShrink:
    def test_shrunk_pixels_map_to_frame_pixels(self):
        # a block centred on frame pixel k (j + 0.5) - 0.5: a motion sending shrunk (j, i) to (j', i') sends
        # those block centres to each other
        gen = torch.Generator().manual_seed(0)
        homo = torch.eye(3, dtype=torch.float64) + 0.01 * torch.randn(3, 3, generator=gen, dtype=torch.float64)
        factor = 3
        frame = shrunk_to_frame_pixels(homo[None], factor)[0]
        point = torch.tensor([7.0, 4.0, 1.0], dtype=torch.float64)
        moved = homo @ point
        moved = moved / moved[2]
        centre = lambda p: torch.stack([factor * (p[0] + 0.5) - 0.5, factor * (p[1] + 0.5) - 0.5])  # noqa: E731
        out = frame @ torch.cat([centre(point), torch.ones(1, dtype=torch.float64)])
        assert torch.allclose(out[:2] / out[2], centre(moved), atol=1e-9)
        assert shrunk_to_frame_pixels(homo[None], 1) is not None and torch.equal(shrunk_to_frame_pixels(homo, 1), homo)

    def test_motion_of_shrunk_frames_is_the_full_size_motion(self):
        # a textured scene moved by a known sub-pixel shift: the estimate from frames read at a third of the
        # size, mapped back, agrees with the estimate from the full-size frames
        est = MotionEstimator.pretrained(full_frame=True)
        gen = torch.Generator().manual_seed(1)
        scene = torch.nn.functional.interpolate(torch.rand(1, 1, 40, 60, generator=gen), size=(380, 620),
                                                mode="bicubic", align_corners=False)
        frames = torch.stack([scene[0, :, 10:370, 10:610], scene[0, :, 12:372, 7:607]]).clamp(0, 1)  # (2, 1, 360, 600)
        full = estimate_stream(iter([frames]), est, [1]).past_homo_cur[1, 0]
        shrunk_frames = torch.nn.functional.avg_pool2d(frames, 3)  # = VideoReader(shrink=3)'s block means
        shrunk = estimate_stream(iter([shrunk_frames]), est, [1], shrink=3).past_homo_cur[1, 0]
        # cur pixel (x, y) shows scene (x + 7, y + 12), which prev shows at (x - 3, y + 2): prev_homo_cur
        assert full[:2, 2].tolist() == pytest.approx([-3.0, 2.0], abs=0.3)
        assert shrunk[:2, 2].tolist() == pytest.approx(full[:2, 2].tolist(), abs=0.3)


class TestMemoryRelease:
    def test_freed_heap_returned_every_64_frames(self, monkeypatch):
        from stn_stab import streaming

        calls = []
        monkeypatch.setattr(streaming, "release_free_memory", lambda: calls.append(1) or True)
        frames = video(9)
        est = tiny_estimator()
        estimate_stream(batches(torch.cat([frames] * 15), [9] * 15), est, [1])  # 135 frames
        assert len(calls) == 2  # after frames 64 and 128
