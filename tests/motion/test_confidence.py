"""The estimator's per-pair confidence and its robust-loss option."""

import pytest
import torch

from stn_stab.data.moving_objects import render_moving_objects_video
from stn_stab.motion.estimator import MotionEstimator
from stn_stab.motion.localization import LocalizationNet


def _estimator(full_frame: bool, loss: str = "geman_mcclure", keyframe_interval: int = 1) -> MotionEstimator:
    torch.manual_seed(0)
    net = LocalizationNet().eval()
    torch.nn.init.normal_(net.head[-1].weight, std=1e-3)
    return MotionEstimator(net, batch_size=3, full_frame=full_frame, loss=loss,
                           keyframe_interval=keyframe_interval).eval()


@pytest.fixture(scope="module")
def frames():
    clip = render_moving_objects_video(6, 90, 160, torch.Generator().manual_seed(2), num_objects=0)
    out = clip.frames.clone()
    # a cut: frame 3 is another scene
    out[3] = render_moving_objects_video(2, 90, 160, torch.Generator().manual_seed(9), num_objects=0).frames[0]
    return out


class TestConfidence:
    @pytest.mark.parametrize("full_frame", [False, True])
    def test_matches_forward_and_flags_a_cut(self, frames, full_frame):
        est = _estimator(full_frame)
        with torch.no_grad():
            homo, confidence = est.forward_with_confidence(frames)
            torch.testing.assert_close(homo, est(frames))
        assert confidence.shape == (5,)
        assert float(confidence.min()) >= 0.0 and float(confidence.max()) <= 1.0
        # pairs (2, 3) and (3, 4) straddle the cut
        ok = confidence[[0, 1, 4]]
        cut = confidence[[2, 3]]
        assert float(cut.max()) < float(ok.min()) - 0.1, confidence

    def test_keyframes_take_the_lower_of_the_two(self, frames):
        est = _estimator(True, keyframe_interval=3)
        with torch.no_grad():
            _, confidence = est.forward_with_confidence(frames)
            prepared = est.prepare(frames)
            # frame t against keyframe 0 (t = 1..3), frames 4, 5 against keyframe 3
            _, key = est.estimate_pairs_with_confidence(prepared[[0, 0, 0, 3, 3]], prepared[[1, 2, 3, 4, 5]])
        expected = torch.stack([key[0], torch.minimum(key[0], key[1]), torch.minimum(key[1], key[2]), key[3],
                                torch.minimum(key[3], key[4])])
        torch.testing.assert_close(confidence, expected)

    def test_scripted_equals_eager(self, frames):
        est = _estimator(True)
        scripted = torch.jit.script(est)
        with torch.no_grad():
            homo, confidence = est.forward_with_confidence(frames)
            s_homo, s_confidence = scripted.forward_with_confidence(frames)
        torch.testing.assert_close(s_homo, homo, atol=1e-4, rtol=0.0)
        torch.testing.assert_close(s_confidence, confidence, atol=1e-3, rtol=0.0)

    def test_unknown_loss(self):
        with pytest.raises(ValueError):
            MotionEstimator(LocalizationNet(), loss="l2")
