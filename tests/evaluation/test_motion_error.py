import pytest
import torch

from stn_stab.data.dataset import load_dataset, read_params
from stn_stab.evaluation.motion_error import estimate_prev_homo_cur, motion_error
from stn_stab.evaluation.runner import read_video
from stn_stab.motion.estimator import MotionEstimator


class TestMotionError:
    def test_estimator_on_known_motion(self, tiny_dataset):
        video = load_dataset(tiny_dataset)[0]
        params = read_params(video)
        frames = read_video(video.unstable_path)
        estimator = MotionEstimator.pretrained(refine_iterations=1).eval()
        estimated = estimate_prev_homo_cur((frames[s:s + 4] for s in range(0, len(frames), 4)), estimator)
        assert estimated.shape == (video.num_frames - 1, 3, 3) and estimated.dtype == torch.float64
        # batching must not matter: the same as one pass of the estimator over the whole clip
        torch.testing.assert_close(estimated, estimator(frames).double(), atol=1e-4, rtol=1e-4)
        error = motion_error(estimated, params.prev_homo_cur, video.height, video.width)
        assert error["num_valid"] == video.num_frames - 1
        assert 0.0 < error["corner_px"] < 1.0  # sub-pixel on these tiny procedural clips
        assert error["corner_px_median"] <= error["corner_px_max"]

    def test_exact_and_unknown(self):
        true = torch.eye(3, dtype=torch.float64).repeat(5, 1, 1)
        shifted = true.clone()
        shifted[:, 0, 2] = 1.5
        assert motion_error(true, true, 48, 64)["corner_px"] == 0.0
        assert motion_error(shifted, true, 48, 64)["corner_px"] == pytest.approx(1.5)
        assert motion_error(shifted, None, 48, 64) is None


def test_dataset_has_known_motion(tiny_dataset):
    assert all(read_params(v).prev_homo_cur is not None for v in load_dataset(tiny_dataset))
