import math

import pytest
import torch

from stn_stab.data.jitter import random_shake_path
from stn_stab.data.procedural import dead_leaves
from stn_stab.data.synthetic_video import make_unsteady_video, undo_shake
from stn_stab.metrics import STAB_ALPHA, evaluate_video_pair
from stn_stab.metrics.functional import (
    center_crop_to_match,
    estimate_homographies,
    feature_displacement,
    final_resolution,
    motion_parameter_error,
    stability_score,
    video_mse,
    video_ssim,
)

FULL_REFERENCE = {"mse", "ssim", "dx", "dy", "dx_px", "dy_px", "feature_skipped_frames", "res_prev",
                  "final_resolution", "itf"}
STABILITY = {"stability", "stability_mean", "stability_translation", "stability_rotation", "stability_x",
             "stability_y", "stability_failed"}
WITH_INPUT = {"cropping_ratio", "cropping_ratio_min", "distortion", "distortion_mean", "homography_failed"}
MOTION = {"motion_corner_px", "motion_corner_px_median", "motion_corner_px_max", "motion_param_mse",
          "motion_skipped"}


def _identity_motion(num: int) -> torch.Tensor:
    return torch.eye(3, dtype=torch.float64).repeat(num, 1, 1)


class TestEvaluateVideoPair:
    def test_keys_and_types(self, video):
        results = evaluate_video_pair(video, video)
        assert set(results) == FULL_REFERENCE | STABILITY
        assert all(isinstance(value, (int, float)) for value in results.values())
        assert isinstance(results["final_resolution"], int) and isinstance(results["stability_failed"], int)

    def test_with_unstable_path_and_motion(self, video):
        path = torch.randn(10, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(0)).cumsum(0)
        motion = _identity_motion(9)
        results = evaluate_video_pair(video, video, unstable=video, camera_path=path,
                                      estimated_prev_homo_cur=motion, true_prev_homo_cur=motion)
        assert set(results) == FULL_REFERENCE | STABILITY | WITH_INPUT | MOTION | {"stab"}
        assert results["homography_failed"] == 0
        # dx = dy = 0, and with 10 frames every non-DC frequency is "low": En_low = 1, Stab = alpha.
        assert STAB_ALPHA == 0.01 and results["stab"] == pytest.approx(0.01)

    def test_motion_needs_both(self, video):
        with pytest.raises(ValueError, match="both"):
            evaluate_video_pair(video, video, estimated_prev_homo_cur=_identity_motion(9))

    def test_motion_size_defaults_to_the_frames(self, video):
        estimated = _identity_motion(9)
        estimated[:, 0, 0] = 1.01  # a 1 % x zoom about the origin: the error grows with the frame size
        results = evaluate_video_pair(video[:2], video[:2], estimated_prev_homo_cur=estimated,
                                      true_prev_homo_cur=_identity_motion(9))
        expected = motion_parameter_error(estimated, _identity_motion(9), 96, 128)
        assert results["motion_corner_px"] == pytest.approx(expected["corner_px"].item())
        small = evaluate_video_pair(video[:2], video[:2], estimated_prev_homo_cur=estimated,
                                    true_prev_homo_cur=_identity_motion(9), motion_size=(48, 64))
        assert small["motion_corner_px"] < results["motion_corner_px"]

    def test_short_video_skips_temporal_metrics(self, video):
        results = evaluate_video_pair(video[:2], video[:2])
        assert set(results) == FULL_REFERENCE
        assert set(evaluate_video_pair(video[:1], video[:1])) == FULL_REFERENCE - {"itf"}


class TestIdenticalVideos:
    """Output == ground truth == input: every metric at its best value."""

    def test_all_metrics(self, video):
        motion = _identity_motion(9)
        motion[:, :2, 2] = torch.randn(9, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
        results = evaluate_video_pair(video, video, unstable=video, estimated_prev_homo_cur=motion,
                                      true_prev_homo_cur=motion.clone())
        assert results["mse"] == 0.0 and results["ssim"] == pytest.approx(1.0, abs=1e-6)
        assert results["dx"] == 0.0 and results["dy"] == 0.0 and results["feature_skipped_frames"] == 0
        assert results["res_prev"] == 1.0 and results["final_resolution"] == 96 * 128
        assert results["cropping_ratio"] == pytest.approx(1.0, abs=1e-3)
        assert results["cropping_ratio_min"] == pytest.approx(1.0, abs=1e-3)
        assert results["distortion"] == pytest.approx(1.0, abs=1e-3)
        assert results["motion_corner_px"] == 0.0 and results["motion_param_mse"] == 0.0
        assert results["motion_skipped"] == 0
        assert math.isfinite(results["itf"])


class TestKnownShift:
    """The output is the ground truth moved by a whole number of pixels."""

    @pytest.mark.parametrize("shift_x, shift_y", [(4, 0), (-3, 2)])
    def test_feature_displacement(self, texture, windows, shift_x, shift_y):
        tex = texture(160, 200, seed=12)
        offsets = [(30 + i, 40 + i) for i in range(5)]
        gt = windows(tex, offsets)
        st = windows(tex, [(r - shift_y, c - shift_x) for r, c in offsets])
        results = evaluate_video_pair(st, gt)
        assert results["dx_px"] == pytest.approx(abs(shift_x), abs=0.05)
        assert results["dy_px"] == pytest.approx(abs(shift_y), abs=0.05)
        assert results["dx"] == pytest.approx(abs(shift_x) / 128, abs=0.05 / 128)
        assert results["dy"] == pytest.approx(abs(shift_y) / 96, abs=0.05 / 96)
        assert results["mse"] > 1e-3 and results["ssim"] < 0.9


class TestKnownCrop:
    """The output is the centre 80 x 112 of the 96 x 128 ground truth (and of the input)."""

    def test_crop_metrics(self, video):
        stabilized = video[:, :, 8:88, 8:120]
        st_cropped, gt_cropped = center_crop_to_match(stabilized, video)
        assert torch.equal(st_cropped, stabilized) and torch.equal(gt_cropped, stabilized)
        assert final_resolution(stabilized).item() == 80 * 112
        results = evaluate_video_pair(stabilized, video, unstable=video)
        # The ground truth is cropped to the output: the full-reference metrics see identical frames.
        assert results["mse"] == 0.0 and results["dx_px"] == 0.0 and results["dy_px"] == 0.0
        assert results["res_prev"] == 1.0
        assert results["final_resolution"] == 80 * 112
        # Resized back to the input size the output is zoomed by 128 / 112 in x and 96 / 80 in y: the
        # cropping ratio is the geometric mean of the kept fractions, the distortion their ratio.
        assert results["cropping_ratio"] == pytest.approx(math.sqrt(112 / 128 * 80 / 96), abs=0.01)
        assert results["distortion"] == pytest.approx((128 / 112) / (96 / 80), abs=0.01)
        assert results["homography_failed"] == 0


@pytest.fixture(scope="module")
def shaken():
    """A static dead-leaves scene (30 frames, 120 x 160) shaken by Algorithm 1, cropped 10 % (108 x 144)."""
    frame = dead_leaves(120, 160, torch.Generator().manual_seed(0))
    stable = frame.expand(30, 3, 120, 160).contiguous()
    pair = make_unsteady_video(stable, random_shake_path(30, torch.Generator().manual_seed(1)), crop_ratio=0.1)
    inverted = undo_shake(pair.unstable, pair.shaky_homo_stable_cropped)
    return pair, inverted


class TestShakyVersusInverted:
    """A shaky clip against its exact inversion with the true motion (the oracle stabiliser)."""

    def test_inverted_matches_the_ground_truth(self, shaken):
        pair, inverted = shaken
        # Away from the border that the shake moved out of the frame (at most ~7 px here).
        interior = (slice(None), slice(None), slice(10, -10), slice(10, -10))
        inverted_ssim = video_ssim(inverted[interior], pair.ground_truth[interior]).item()
        assert inverted_ssim > 0.97
        assert video_ssim(pair.unstable[interior], pair.ground_truth[interior]).item() < inverted_ssim - 0.1
        assert video_mse(inverted[interior], pair.ground_truth[interior]).item() < 1e-3
        displacement = feature_displacement(inverted, pair.ground_truth)
        assert displacement["dx_px"].item() < 0.05 and displacement["dy_px"].item() < 0.05

    def test_motion_error(self, shaken):
        pair, _ = shaken
        true = pair.shaky_homo_stable_cropped.double()
        exact = motion_parameter_error(true, true.clone(), 108, 144)
        assert exact["corner_px"].item() == 0.0 and exact["param_mse"].item() == 0.0
        # The ground truth -> unstable homographies that SIFT + RANSAC find are the true shake, to a fraction
        # of a pixel at the corners; the identity (no estimate) is pixels off.
        estimated, valid = estimate_homographies(pair.ground_truth, pair.unstable)
        assert valid.all()
        frames = pair.ground_truth[:2]  # only sets the frame size (108 x 144) of the motion error
        results = evaluate_video_pair(frames, frames, estimated_prev_homo_cur=estimated, true_prev_homo_cur=true)
        assert results["motion_corner_px"] < 0.5 and results["motion_skipped"] == 0
        none = motion_parameter_error(_identity_motion(30), true, 108, 144)
        assert none["corner_px"].item() > 4 * results["motion_corner_px"]

    def test_inverted_is_more_stable(self, shaken):
        pair, inverted = shaken
        shaky = stability_score(pair.unstable)
        steady = stability_score(inverted)
        assert shaky["num_failed"].item() == 0 and steady["num_failed"].item() == 0
        assert steady["stability"] > shaky["stability"] + 0.2
        assert steady["stability_mean"] > shaky["stability_mean"] + 0.2
        assert steady["rotation"] > 0.9 and shaky["rotation"] < 0.5
