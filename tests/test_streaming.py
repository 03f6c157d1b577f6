import pytest
import torch

from stn_stab.streaming import StreamedMotion, estimate_stream, render_stream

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
