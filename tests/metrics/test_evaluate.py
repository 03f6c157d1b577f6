import math

import pytest
import torch

from stn_stab.metrics import evaluate_video_pair

FULL_REFERENCE = {"mse", "ssim", "dx", "dy", "dx_px", "dy_px", "feature_skipped_frames", "res_prev",
                  "final_resolution", "itf"}
STABILITY = {"stability", "stability_translation", "stability_rotation", "stability_x", "stability_y",
             "stability_average", "stability_failed"}
WITH_INPUT = {"cropping_ratio", "cropping_ratio_min", "distortion", "distortion_mean", "homography_failed"}


class TestEvaluateVideoPair:
    def test_identical_videos(self, video):
        results = evaluate_video_pair(video, video)
        assert set(results) == FULL_REFERENCE | STABILITY
        assert all(isinstance(value, (int, float)) for value in results.values())
        assert results["mse"] == 0.0 and results["ssim"] == pytest.approx(1.0)
        assert abs(results["dx"]) < 1e-6 and abs(results["dy"]) < 1e-6
        assert results["res_prev"] == 1.0 and results["final_resolution"] == 96 * 128
        assert math.isfinite(results["itf"])

    def test_with_unstable_and_path(self, video):
        path = torch.randn(10, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(0)).cumsum(0)
        results = evaluate_video_pair(video, video, unstable=video, camera_path=path)
        assert set(results) == FULL_REFERENCE | STABILITY | WITH_INPUT | {"stab"}
        assert results["cropping_ratio"] == pytest.approx(1.0, abs=1e-3)
        assert results["distortion"] == pytest.approx(1.0, abs=1e-3)
        assert results["homography_failed"] == 0
        # dx = dy = 0, and with 10 frames every non-DC frequency is "low": En_low = 1, Stab = alpha.
        assert results["stab"] == pytest.approx(0.01)

    def test_size_mismatch_is_centre_cropped(self, video):
        stabilized = video[:, :, 8:88, 8:120]  # a centre crop of the ground truth
        results = evaluate_video_pair(stabilized, video)
        assert results["mse"] == 0.0
        assert abs(results["dx_px"]) < 1e-6
        assert results["final_resolution"] == 80 * 112

    def test_short_video_skips_temporal_metrics(self, video):
        results = evaluate_video_pair(video[:2], video[:2])
        assert set(results) == FULL_REFERENCE
        assert set(evaluate_video_pair(video[:1], video[:1])) == FULL_REFERENCE - {"itf"}
