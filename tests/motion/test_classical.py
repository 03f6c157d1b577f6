"""The feature-track estimator (GFTT + LK + RANSAC) against a clip's known camera motion."""

import pytest
import torch

from stn_stab.data.moving_objects import render_moving_objects_video
from stn_stab.metrics.functional.motion_error import motion_parameter_error
from stn_stab.motion.classical import FeatureTrackMotionEstimator


@pytest.fixture(scope="module")
def clip():
    return render_moving_objects_video(8, 144, 256, torch.Generator().manual_seed(5), coverage=0.2,
                                       num_objects=2)


class TestFeatureTrackMotionEstimator:
    @pytest.mark.parametrize("model", ["similarity", "homography"])
    def test_against_known_motion(self, clip, model):
        estimator = FeatureTrackMotionEstimator(model=model)
        homo, confidence = estimator.forward_with_confidence(clip.frames)
        assert homo.shape == (7, 3, 3) and confidence.shape == (7,)
        assert float(confidence.min()) > 0.0 and float(confidence.max()) <= 1.0
        error = motion_parameter_error(homo.double(), clip.prev_homo_cur, 144, 256)
        eye = torch.eye(3, dtype=torch.float64).expand(7, 3, 3)
        none = motion_parameter_error(eye, clip.prev_homo_cur, 144, 256)
        assert float(error["corner_px_max"]) < 0.5, error
        assert float(none["corner_px"]) > 4.0 * float(error["corner_px"])
        torch.testing.assert_close(estimator(clip.frames), homo)

    def test_shrinking_keeps_frame_pixels(self, clip):
        small = FeatureTrackMotionEstimator(max_side=128)(clip.frames)
        error = motion_parameter_error(small.double(), clip.prev_homo_cur, 144, 256)
        assert float(error["corner_px"]) < 0.6, error

    def test_textureless_gives_identity_and_zero_confidence(self):
        frames = torch.full((3, 3, 64, 64), 0.5)
        homo, confidence = FeatureTrackMotionEstimator().forward_with_confidence(frames)
        torch.testing.assert_close(homo, torch.eye(3).expand(2, 3, 3))
        assert float(confidence.max()) == 0.0

    def test_errors(self):
        with pytest.raises(ValueError):
            FeatureTrackMotionEstimator(model="affine")
        with pytest.raises(ValueError):
            FeatureTrackMotionEstimator(max_corners=2)
        with pytest.raises(ValueError):
            FeatureTrackMotionEstimator()(torch.rand(1, 3, 32, 32))
