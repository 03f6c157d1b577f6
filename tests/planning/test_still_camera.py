"""Still-camera detection and the view lock of PathSmoothingPlanner."""

import math
import warnings

import pytest
import torch

from stn_stab.data.jitter import random_shake_path, shake_to_homography
from stn_stab.planning import PathSmoothingPlanner
from stn_stab.planning.camera_path import accumulate_path, path_from_homographies
from stn_stab.planning.path_smoothing import plan_path_smoothing
from stn_stab.planning.still_camera import (
    STILL_MAX_ANGLE_DEG,
    STILL_MAX_LOG_SCALE,
    STILL_MAX_SHIFT,
    is_still_camera,
    still_camera_deviation,
)
from stn_stab.smoothing import build_smoother

HEIGHT, WIDTH = 240, 320


def shaken_still_motion(num: int, seed: int) -> torch.Tensor:
    """``past_homo_cur`` ``(T, 1, 3, 3)`` of a still camera shaken as Algorithm 1 does (default ranges)."""
    shake = random_shake_path(num, torch.Generator().manual_seed(seed), dtype=torch.float64)
    shaky_homo_stable = shake_to_homography(shake, HEIGHT, WIDTH)
    # frame t's pixels to frame t-1's: through the (fixed) stable view
    prev_homo_cur = shaky_homo_stable[:-1] @ torch.linalg.inv(shaky_homo_stable[1:])
    eye = torch.eye(3, dtype=torch.float64)[None]
    return torch.cat([eye, prev_homo_cur], dim=0)[:, None]


def panning_motion(num: int, seed: int, px_per_frame: float = 1.0) -> torch.Tensor:
    past_homo_cur = shaken_still_motion(num, seed).clone()
    past_homo_cur[1:, 0, 0, 2] += px_per_frame
    return past_homo_cur


def valid(num: int) -> torch.Tensor:
    mask = torch.ones(num, 1, dtype=torch.bool)
    mask[0] = False
    return mask


class TestStillCameraDeviation:
    def test_values(self):
        path = torch.zeros(5, 4, dtype=torch.float64)
        path[2] = torch.tensor([0.01, math.radians(0.5), 6.4, -4.8], dtype=torch.float64)
        deviation = still_camera_deviation(path, HEIGHT, WIDTH)
        # the mean is a fifth of frame 2's values; frame 2 deviates by four fifths of them
        expected = torch.tensor([0.008, 0.4, 6.4 * 0.8 / WIDTH, 4.8 * 0.8 / HEIGHT], dtype=torch.float64)
        torch.testing.assert_close(deviation, expected)

    def test_thresholds(self):
        path = torch.zeros(3, 4, dtype=torch.float64)
        assert bool(is_still_camera(path, HEIGHT, WIDTH))
        for column, limit in ((0, STILL_MAX_LOG_SCALE), (1, math.radians(STILL_MAX_ANGLE_DEG)),
                              (2, STILL_MAX_SHIFT * WIDTH), (3, STILL_MAX_SHIFT * HEIGHT)):
            inside, outside = path.clone(), path.clone()
            # frames 0 and 2 at +-d: the mean is 0 and the deviation d
            inside[0, column], inside[2, column] = 0.99 * limit, -0.99 * limit
            outside[0, column], outside[2, column] = 1.01 * limit, -1.01 * limit
            assert bool(is_still_camera(inside, HEIGHT, WIDTH)) and not bool(is_still_camera(outside, HEIGHT, WIDTH))

    def test_errors(self):
        with pytest.raises(ValueError, match=r"\(T, 4\)"):
            still_camera_deviation(torch.zeros(5, 3), HEIGHT, WIDTH)

    def test_scripted_equals_eager(self):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            scripted = torch.jit.script(is_still_camera)
        path = torch.randn(9, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(0)) * 1e-3
        assert bool(scripted(path, HEIGHT, WIDTH)) == bool(is_still_camera(path, HEIGHT, WIDTH))


class TestViewLock:
    def planner(self, still_camera: str) -> PathSmoothingPlanner:
        return PathSmoothingPlanner(build_smoother("butterworth", 60.0, 30.0), "similarity", end_pad=60,
                                    still_camera=still_camera)

    def output_path(self, corrections: torch.Tensor, past_homo_cur: torch.Tensor) -> torch.Tensor:
        # where the corrected frames sit: first_homo_stable = first_homo_cur @ stable_homo_cur^-1
        first = accumulate_path(past_homo_cur[1:, 0])
        return path_from_homographies(first @ torch.linalg.inv(corrections), "similarity", HEIGHT, WIDTH)

    @pytest.mark.parametrize("seed", range(5))
    def test_auto_locks_a_shaken_still_camera(self, seed):
        motion = shaken_still_motion(120, seed)
        planner = self.planner("auto")
        assert planner.locks_view(motion, HEIGHT, WIDTH)
        out = self.output_path(planner(motion, valid(120), HEIGHT, WIDTH), motion)
        assert (out - out.mean(dim=0)).abs().max() < 1e-6  # every frame at one position
        smoothed = self.output_path(self.planner("off")(motion, valid(120), HEIGHT, WIDTH), motion)
        assert (smoothed - smoothed.mean(dim=0)).abs().max() > 1e-2  # the filter alone leaves some shake

    def test_auto_does_not_lock_a_pan(self):
        motion = panning_motion(120, seed=0)
        planner = self.planner("auto")
        assert not planner.locks_view(motion, HEIGHT, WIDTH)
        torch.testing.assert_close(planner(motion, valid(120), HEIGHT, WIDTH),
                                   self.planner("off")(motion, valid(120), HEIGHT, WIDTH))

    def test_on_locks_a_pan_too(self):
        motion = panning_motion(60, seed=1)
        planner = self.planner("on")
        assert planner.locks_view(motion, HEIGHT, WIDTH)
        out = self.output_path(planner(motion, valid(60), HEIGHT, WIDTH), motion)
        assert (out - out.mean(dim=0)).abs().max() < 1e-6

    @pytest.mark.parametrize("still_camera", ["off", "auto", "on"])
    @pytest.mark.parametrize("make", [shaken_still_motion, panning_motion])
    def test_module_equals_function_and_scripted(self, still_camera, make):
        motion = make(40, 2)
        planner = self.planner(still_camera)
        out = planner(motion, valid(40), HEIGHT, WIDTH)
        torch.testing.assert_close(out, plan_path_smoothing(motion[1:, 0], planner.smoother, "similarity", HEIGHT,
                                                            WIDTH, end_pad=60, still_camera=still_camera))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            scripted = torch.jit.script(planner)
        torch.testing.assert_close(scripted(motion, valid(40), HEIGHT, WIDTH), out)
        assert scripted.locks_view(motion, HEIGHT, WIDTH) == planner.locks_view(motion, HEIGHT, WIDTH)

    def test_gradients_flow_through_the_lock(self):
        motion = shaken_still_motion(12, 3).requires_grad_(True)
        planner = self.planner("on")
        assert torch.autograd.gradcheck(lambda m: planner(m, valid(12), HEIGHT, WIDTH), (motion,), eps=1e-6,
                                        atol=1e-5)

    def test_errors(self):
        smoother = build_smoother("gaussian", 10.0, 30.0)
        with pytest.raises(ValueError, match="still_camera must be one of"):
            PathSmoothingPlanner(smoother, still_camera="tripod")
        with pytest.raises(ValueError, match="offline"):
            PathSmoothingPlanner(smoother, detrend=False, still_camera="auto")
        with pytest.raises(ValueError, match="still_camera must be one of"):
            plan_path_smoothing(torch.eye(3)[None], smoother, "similarity", HEIGHT, WIDTH, still_camera="x")
        with pytest.raises(ValueError, match="offline"):
            plan_path_smoothing(torch.eye(3)[None], smoother, "similarity", HEIGHT, WIDTH, detrend=False,
                                still_camera="on")
