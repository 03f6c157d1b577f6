import warnings

import pytest
import torch
from torch import Tensor, nn

from stn_stab.data.jitter import random_shake_path
from stn_stab.data.procedural import clouds
from stn_stab.data.synthetic_video import make_unsteady_video
from stn_stab.planning import PathSmoothingPlanner, accumulate_path
from stn_stab.planning.camera_path import path_from_homographies
from stn_stab.planning.path_smoothing import (
    end_point_trend,
    least_squares_trend,
    plan_path_smoothing,
    smooth_detrended,
)
from stn_stab.smoothing import EWMA, MovingAverage, build_smoother
from stn_stab.synthesis import homography_warp

from .test_camera_path import HEIGHT, WIDTH, random_homographies, similarity_np

MODELS = ["translation", "similarity", "homography"]


class Identity(nn.Module):
    """A 'smoother' that keeps the path: nothing to correct."""

    def forward(self, path: Tensor) -> Tensor:
        return path


class MeanOverTime(nn.Module):
    """A constant-output 'smoother': the path's mean, i.e. a tripod at the average position."""

    def forward(self, path: Tensor) -> Tensor:
        return path.mean(dim=1, keepdim=True).expand_as(path)


def lagged(prev_homo_cur: Tensor) -> Tensor:
    """``past_homo_cur`` ``(T, 1, 3, 3)`` (row 0 the identity) from frame-to-frame motion ``(T - 1, 3, 3)``."""
    eye = torch.eye(3, dtype=prev_homo_cur.dtype)[None]
    return torch.cat([eye, prev_homo_cur], dim=0)[:, None]


def valid_mask(num: int) -> Tensor:
    valid = torch.ones(num, 1, dtype=torch.bool)
    valid[0] = False
    return valid


class TestPathSmoothingPlanner:
    @pytest.mark.parametrize("model", MODELS)
    def test_identity_smoother_gives_identity(self, model):
        past_homo_cur = lagged(random_homographies(9))
        out = PathSmoothingPlanner(Identity(), model)(past_homo_cur, valid_mask(10), HEIGHT, WIDTH)
        assert out.shape == (10, 3, 3)
        torch.testing.assert_close(out, torch.eye(3, dtype=torch.float64).expand(10, 3, 3), atol=1e-10,
                                   rtol=0.0)

    def test_translation_model_corrects_pure_translations(self):
        # X_lpf^-1 X_act in the translation model: the translation path - smooth path, even when the camera
        # also rotates (the whole-pixel synthesis reads only the translation of the correction)
        prev_homo_cur = random_homographies(7, seed=2)
        planner = PathSmoothingPlanner(MeanOverTime(), "translation", detrend=False)
        out = planner(lagged(prev_homo_cur), valid_mask(8), HEIGHT, WIDTH)
        path = path_from_homographies(accumulate_path(prev_homo_cur), "translation", HEIGHT, WIDTH)
        torch.testing.assert_close(out[:, :2, :2], torch.eye(2, dtype=torch.float64).expand(8, 2, 2))
        torch.testing.assert_close(out[:, 2], torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64).expand(8, 3))
        torch.testing.assert_close(out[:, :2, 2], path - path.mean(dim=0), atol=1e-10, rtol=0.0)

    @pytest.mark.parametrize("model", ["similarity", "homography"])
    def test_constant_smoother_steadies_a_shaken_static_scene(self, model):
        gen = torch.Generator().manual_seed(0)
        frames = clouds(HEIGHT, WIDTH, gen, dtype=torch.float64)[None].repeat(8, 1, 1, 1)
        shake = random_shake_path(8, gen, max_angle_deg=2.0, max_shift_frac=0.05, smoothing_alpha=1.0,
                                  dtype=torch.float64)
        pair = make_unsteady_video(frames, shake, crop_ratio=0.0)
        shaky_homo_stable = pair.shaky_homo_stable
        # true motion: frame t + 1 -> stable -> frame t
        prev_homo_cur = shaky_homo_stable[:-1] @ torch.linalg.inv(shaky_homo_stable[1:])
        planner = PathSmoothingPlanner(MeanOverTime(), model, detrend=False)
        corrections = planner(lagged(prev_homo_cur), valid_mask(8), HEIGHT, WIDTH)
        out = homography_warp(pair.unstable, corrections)
        inner = (slice(None), slice(None), slice(10, HEIGHT - 10), slice(12, WIDTH - 12))

        def spread(video: Tensor) -> float:
            v = video[inner]
            return float(((v - v.mean(dim=0, keepdim=True)) ** 2).mean())

        assert spread(pair.unstable) > 1e-3
        assert spread(out) < 2e-2 * spread(pair.unstable)    # 0.7 % measured

    @pytest.mark.parametrize("model", MODELS)
    def test_detrend_keeps_a_steady_pan(self, model):
        # constant frame-to-frame motion: a straight path, which detrending leaves to the filter as zeros;
        # without it the constant-output filter flattens the pan
        step = torch.from_numpy(similarity_np(0.0, 0.0, 2.0, -1.0)) if model != "similarity" else \
            torch.from_numpy(similarity_np(0.0, 0.01, 0.0, 0.0))
        past_homo_cur = lagged(step.expand(6, 3, 3))
        eye = torch.eye(3, dtype=torch.float64).expand(7, 3, 3)
        kept = PathSmoothingPlanner(MeanOverTime(), model)(past_homo_cur, valid_mask(7), HEIGHT, WIDTH)
        torch.testing.assert_close(kept, eye, atol=1e-10, rtol=0.0)
        flattened = PathSmoothingPlanner(MeanOverTime(), model, detrend=False)(past_homo_cur, valid_mask(7),
                                                                               HEIGHT, WIDTH)
        assert (flattened - eye).abs().max() > 1e-3

    def test_end_point_trend(self):
        path = torch.tensor([[1.0, 0.0], [5.0, 3.0], [-2.0, 1.0], [4.0, 6.0]], dtype=torch.float64)
        expected = torch.tensor([[1.0, 0.0], [2.0, 2.0], [3.0, 4.0], [4.0, 6.0]], dtype=torch.float64)
        torch.testing.assert_close(end_point_trend(path), expected)
        torch.testing.assert_close(end_point_trend(path[:1]), torch.zeros(1, 2, dtype=torch.float64))

    @pytest.mark.parametrize("model", MODELS)
    @pytest.mark.parametrize("detrend", [True, False])
    def test_gradcheck(self, model, detrend):
        planner = PathSmoothingPlanner(MovingAverage(3, causal=True), model, detrend)
        past_homo_cur = lagged(random_homographies(4, seed=6)).requires_grad_(True)
        valid = valid_mask(5)
        assert torch.autograd.gradcheck(lambda m: planner(m, valid, HEIGHT, WIDTH), (past_homo_cur,),
                                        eps=1e-6, atol=1e-6)

    @pytest.mark.parametrize("model", MODELS)
    @pytest.mark.parametrize("detrend", [True, False])
    def test_module_equals_function(self, model, detrend):
        smoother = EWMA(0.3)
        prev_homo_cur = random_homographies(6, seed=7)
        out = PathSmoothingPlanner(smoother, model, detrend)(lagged(prev_homo_cur), valid_mask(7), HEIGHT, WIDTH)
        torch.testing.assert_close(out, plan_path_smoothing(prev_homo_cur, smoother, model, HEIGHT, WIDTH, detrend))

    @pytest.mark.parametrize("model", MODELS)
    @pytest.mark.parametrize("detrend", [True, False])
    def test_scripted_equals_eager(self, model, detrend):
        planner = PathSmoothingPlanner(EWMA(0.3), model, detrend)
        past_homo_cur = lagged(random_homographies(6, seed=8))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            scripted = torch.jit.script(planner)
        valid = valid_mask(7)
        torch.testing.assert_close(scripted(past_homo_cur, valid, HEIGHT, WIDTH),
                                   planner(past_homo_cur, valid, HEIGHT, WIDTH))

    def test_single_frame(self):
        out = PathSmoothingPlanner(EWMA(0.3))(torch.eye(3)[None, None], valid_mask(1), HEIGHT, WIDTH)
        torch.testing.assert_close(out, torch.eye(3)[None])

    def test_module_equals_function_for_any_end_pad(self):
        smoother = build_smoother("butterworth", 60.0, 30.0)
        prev_homo_cur = random_homographies(30, seed=9)
        for end_pad in (0, 7, 45):
            out = PathSmoothingPlanner(smoother, "similarity", end_pad=end_pad)(lagged(prev_homo_cur), valid_mask(31),
                                                                                 HEIGHT, WIDTH)
            torch.testing.assert_close(out, plan_path_smoothing(prev_homo_cur, smoother, "similarity", HEIGHT, WIDTH,
                                                                end_pad=end_pad))

    def test_errors(self):
        with pytest.raises(ValueError, match="model"):
            PathSmoothingPlanner(EWMA(0.3), "affine")
        for end_pad in (-1, True, 2.0):
            with pytest.raises(ValueError, match="end_pad"):
                PathSmoothingPlanner(EWMA(0.3), end_pad=end_pad)


class TestLeastSquaresTrend:
    def test_against_numpy_polyfit(self):
        np = pytest.importorskip("numpy")
        path = torch.randn(25, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
        t = np.arange(25)
        expected = np.stack([np.polyval(np.polyfit(t, path[:, p].numpy(), 1), t) for p in range(3)], axis=1)
        torch.testing.assert_close(least_squares_trend(path), torch.from_numpy(expected))

    def test_a_line_is_its_own_trend(self):
        t = torch.arange(9, dtype=torch.float64)[:, None]
        line = torch.cat([2.0 * t - 1.0, -0.5 * t], dim=1)
        torch.testing.assert_close(least_squares_trend(line), line)

    def test_one_frame(self):
        path = torch.tensor([[1.0, -2.0]], dtype=torch.float64)
        torch.testing.assert_close(least_squares_trend(path), path)


class TestSmoothDetrended:
    def test_end_frames_of_a_still_camera_are_corrected(self):
        # a still camera's shake (zero-mean noise, EWMA-smoothed as Algorithm 1 does): the smoothed path should
        # stay near the camera's true position (0) at the clip's ends too. The line through the end points,
        # with the filter's own (odd) padding, pins the ends to the shaky end frames.
        smoother = build_smoother("butterworth", 60.0, 30.0)
        new_error = old_error = 0.0
        for seed in range(20):
            shake = random_shake_path(120, torch.Generator().manual_seed(seed), dtype=torch.float64)
            path = 100.0 * shake[:, 2:]                                   # x, y in px of a 100 px frame
            new = smooth_detrended(path, smoother, 60)
            trend = end_point_trend(path)
            old = smoother((path - trend)[None])[0] + trend
            new_error += float(new[[0, -1]].abs().mean())
            old_error += float(old[[0, -1]].abs().mean())
        assert new_error < 0.5 * old_error  # measured: about a third

    def test_zero_end_pad_filters_the_residual_as_it_is(self):
        smoother = EWMA(0.3)
        path = torch.randn(12, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
        trend = least_squares_trend(path)
        torch.testing.assert_close(smooth_detrended(path, smoother, 0), smoother((path - trend)[None])[0] + trend)

    def test_keeps_a_straight_pan(self):
        t = torch.arange(50, dtype=torch.float64)[:, None]
        pan = torch.cat([3.0 * t, -t], dim=1)
        torch.testing.assert_close(smooth_detrended(pan, build_smoother("gaussian", 10.0, 30.0), 60), pan)
