import pytest
import torch

from stn_stab.motion.keyframes import consecutive_from_keyframes, keyframe_lags
from stn_stab.streaming import estimate_stream

from ..test_stabilizer import tiny_estimator, video


def random_motion(num: int, seed: int = 0) -> torch.Tensor:
    """``prev_homo_cur`` ``(num, 3, 3)`` float64: small random homographies, identity first."""
    g = torch.Generator().manual_seed(seed)
    homo = torch.eye(3, dtype=torch.float64).repeat(num, 1, 1)
    homo[1:] += 0.02 * torch.randn(num - 1, 3, 3, generator=g, dtype=torch.float64)
    homo[1:, :2, 2] *= 100.0       # pixel-sized shifts
    homo[1:, 2, :2] *= 0.01        # mild perspective
    homo[1:, 2, 2] = 1.0
    return homo


def to_keyframes(prev_homo_cur: torch.Tensor, interval: int) -> torch.Tensor:
    """What an exact estimator gives against the keyframes: each frame's motion to its keyframe, composed."""
    lags = keyframe_lags(prev_homo_cur.shape[0], interval)
    out = [torch.eye(3, dtype=prev_homo_cur.dtype)]
    for t in range(1, prev_homo_cur.shape[0]):
        homo = torch.eye(3, dtype=prev_homo_cur.dtype)
        for s in range(t - lags[t] + 1, t + 1):
            homo = homo @ prev_homo_cur[s]
        out.append(homo)
    return torch.stack(out)


class TestKeyframeLags:
    def test_values(self):
        assert keyframe_lags(8, 3) == [0, 1, 2, 3, 1, 2, 3, 1]
        assert keyframe_lags(4, 1) == [0, 1, 1, 1]
        assert keyframe_lags(1, 5) == [0]
        assert keyframe_lags(0, 5) == []

    def test_references_are_keyframes(self):
        lags = keyframe_lags(40, 7)
        assert all((t - lags[t]) % 7 == 0 for t in range(1, 40))

    def test_errors(self):
        with pytest.raises(ValueError):
            keyframe_lags(5, 0)
        with pytest.raises(ValueError):
            keyframe_lags(-1, 2)


class TestConsecutiveFromKeyframes:
    @pytest.mark.parametrize("interval", [1, 2, 5, 20])
    def test_inverts_keyframe_composition(self, interval):
        truth = random_motion(23)
        out = consecutive_from_keyframes(to_keyframes(truth, interval), interval)
        assert out.shape == (23, 3, 3) and out.dtype == torch.float64
        torch.testing.assert_close(out, truth / truth[:, 2:3, 2:3], atol=1e-10, rtol=0.0)

    def test_path_error_does_not_add_up_within_a_segment(self):
        # one bad keyframe estimate moves only the frames of its own segment, and by its own error
        truth = random_motion(13)
        keys = to_keyframes(truth, 4)
        shift = torch.eye(3, dtype=torch.float64)
        shift[0, 2] = 3.0
        keys[6] = shift @ keys[6]  # frame 6: 3 px off in x
        out = consecutive_from_keyframes(keys, 4)
        acc_out, acc_true = [torch.eye(3, dtype=torch.float64)], [torch.eye(3, dtype=torch.float64)]
        for t in range(1, 13):
            acc_out.append(acc_out[-1] @ out[t])
            acc_true.append(acc_true[-1] @ truth[t])
        moved = [t for t in range(13)
                 if not torch.allclose(acc_out[t] / acc_out[t][2, 2], acc_true[t] / acc_true[t][2, 2], atol=1e-8)]
        assert moved == [6]

    def test_invalid_estimates_are_no_motion(self):
        truth = random_motion(11)
        keys = to_keyframes(truth, 4)
        valid = torch.ones(11, dtype=torch.bool)
        valid[[0, 2, 5]] = False     # 2: inside a segment; 5: the first frame after keyframe 4
        keys[2] = keys[5] = float("nan")
        out = consecutive_from_keyframes(keys, 4, valid)
        assert torch.isfinite(out).all()
        torch.testing.assert_close(out[[2, 5]], torch.eye(3, dtype=torch.float64).expand(2, 3, 3))
        # frame 3 is chained through frame 1: its motion covers frames 1 -> 3; frame 6 covers 4 -> 6
        torch.testing.assert_close(out[3], truth[2] @ truth[3] / (truth[2] @ truth[3])[2, 2], atol=1e-10, rtol=0)
        torch.testing.assert_close(out[6], truth[5] @ truth[6] / (truth[5] @ truth[6])[2, 2], atol=1e-10, rtol=0)
        torch.testing.assert_close(out[[1, 4, 7, 8, 9, 10]], (truth / truth[:, 2:3, 2:3])[[1, 4, 7, 8, 9, 10]],
                                   atol=1e-10, rtol=0.0)

    def test_gradcheck(self):
        keys = to_keyframes(random_motion(7), 3).requires_grad_(True)
        assert torch.autograd.gradcheck(lambda k: consecutive_from_keyframes(k, 3), (keys,))

    def test_scripted_equals_eager(self):
        scripted = torch.jit.script(consecutive_from_keyframes)
        keys = to_keyframes(random_motion(9), 4)
        valid = torch.ones(9, dtype=torch.bool)
        valid[3] = False
        torch.testing.assert_close(scripted(keys, 4, valid), consecutive_from_keyframes(keys, 4, valid))
        torch.testing.assert_close(scripted(keys, 4, None), consecutive_from_keyframes(keys, 4))

    def test_errors(self):
        with pytest.raises(ValueError):
            consecutive_from_keyframes(torch.eye(3).expand(4, 3, 3), 0)
        with pytest.raises(ValueError):
            consecutive_from_keyframes(torch.eye(3), 2)
        with pytest.raises(ValueError):
            consecutive_from_keyframes(torch.eye(3).expand(4, 3, 3), 2, torch.ones(3, dtype=torch.bool))


def keyframe_estimator(interval: int):
    est = tiny_estimator()
    est.keyframe_interval = interval
    return est


class TestKeyframeEstimator:
    def test_lagged_estimates_against_keyframes(self):
        # the frame-to-frame motion is composed from the direct estimates of each frame against its keyframe
        frames = video(9)
        est = keyframe_estimator(3)
        with torch.no_grad():
            motion, valid = est.lagged(frames, [1])
            direct, _ = tiny_estimator().lagged(frames, [1, 2, 3])
        lags = keyframe_lags(9, 3)
        keys = torch.stack([torch.eye(3)] + [direct[t, lags[t] - 1] for t in range(1, 9)])
        assert motion.shape == (9, 1, 3, 3) and torch.equal(valid[:, 0], torch.arange(9) >= 1)
        torch.testing.assert_close(motion[:, 0], consecutive_from_keyframes(keys, 3), atol=1e-5, rtol=0.0)
        with torch.no_grad():
            torch.testing.assert_close(est(frames), motion[1:, 0])

    def test_interval_one_is_frame_to_frame(self):
        frames = video(6)
        with torch.no_grad():
            torch.testing.assert_close(keyframe_estimator(1)(frames), tiny_estimator()(frames))

    def test_other_lags_stay_direct(self):
        frames = video(6)
        with torch.no_grad():
            torch.testing.assert_close(keyframe_estimator(4).lagged(frames, [1, 2])[0],
                                       tiny_estimator().lagged(frames, [1, 2])[0])

    @pytest.mark.parametrize("sizes", [[10], [1] * 10, [2, 5, 3], [4, 6]])
    def test_stream_equals_lagged(self, sizes):
        frames = video(10)
        est = keyframe_estimator(4)
        chunks, start = [], 0
        for size in sizes:
            chunks.append(frames[start:start + size])
            start += size
        motion = estimate_stream(iter(chunks), est, [1])
        with torch.no_grad():
            expected, valid = est.lagged(frames, [1])
        assert torch.equal(motion.valid, valid)
        torch.testing.assert_close(motion.past_homo_cur, expected, atol=1e-4, rtol=0.0)

    def test_scripted_equals_eager(self):
        est = keyframe_estimator(3).eval()
        frames = video(7)
        with torch.no_grad():
            torch.testing.assert_close(torch.jit.script(est)(frames), est(frames), atol=1e-5, rtol=0.0)

    def test_rejects_bad_interval(self):
        with pytest.raises(ValueError):
            type(tiny_estimator())(tiny_estimator().localization, keyframe_interval=0)
