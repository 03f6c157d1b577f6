import warnings

import pytest
import torch
from torch import Tensor, nn

from stn_stab.planning import PathSmoothingPlanner, accumulate_path
from stn_stab.planning.camera_path import path_from_homographies
from stn_stab.planning.path_smoothing import (
    corrections_from_paths,
    crop_inside,
    keep_inside_crop,
    plan_path_smoothing,
)
from stn_stab.stabilizer import StabilizerModule

from .test_camera_path import HEIGHT, WIDTH, random_homographies

MODELS = ["translation", "similarity", "homography"]


class MeanOverTime(nn.Module):
    """A tripod 'smoother': the path's mean, which leaves large corrections on a shaky path."""

    def forward(self, path: Tensor) -> Tensor:
        return path.mean(dim=1, keepdim=True).expand_as(path)


def shaky_motion(num: int, seed: int) -> Tensor:
    """Frame-to-frame motion ``(num - 1, 3, 3)`` of a wandering, shaky camera (float64)."""
    eye = torch.eye(3, dtype=torch.float64)
    return eye + 0.25 * (random_homographies(num - 1, seed=seed, perspective=2e-5) - eye)


def render_white(corrections: Tensor, synthesis: str, crop_ratio: float) -> Tensor:
    module = StabilizerModule(nn.Identity(), nn.Identity(), synthesis, crop_ratio)
    return module.render(torch.ones(corrections.shape[0], 1, HEIGHT, WIDTH), corrections.float())


def lagged(prev_homo_cur: Tensor) -> Tensor:
    eye = torch.eye(3, dtype=prev_homo_cur.dtype)[None]
    return torch.cat([eye, prev_homo_cur], dim=0)[:, None]


class TestCropInside:
    def test_identity_and_shifts(self):
        eye = torch.eye(3, dtype=torch.float64)
        shifts = eye.repeat(4, 1, 1)
        # crop 0.25 of 64 px: 8 px each side; a shift of 8 px keeps the window inside, 8.5 does not
        shifts[1, 0, 2], shifts[2, 0, 2], shifts[3, 1, 2] = 8.0, 8.5, -7.0
        assert crop_inside(shifts, HEIGHT, WIDTH, 0.25).tolist() == [True, True, False, False]
        assert bool(crop_inside(eye[None], HEIGHT, WIDTH, 0.0).all())

    @pytest.mark.parametrize("model", MODELS)
    def test_agrees_with_rendering(self, model):
        motion = shaky_motion(40, seed=1)
        path = path_from_homographies(accumulate_path(motion), model, HEIGHT, WIDTH)
        corrections = corrections_from_paths(path, path.mean(dim=0, keepdim=True).expand_as(path), model, HEIGHT,
                                             WIDTH)
        if model == "translation":
            corrections[:, :2, 2] = torch.round(corrections[:, :2, 2])   # the shifts integer_translate makes
        inside = crop_inside(corrections, HEIGHT, WIDTH, 0.1)
        white = render_white(corrections, "translate" if model == "translation" else "warp", 0.1)
        darkest = white.flatten(1).amin(dim=1)
        assert bool((~inside).any()) and bool(inside.any())   # both kinds of frame occur
        # inside: every pixel sees the frame; outside: some pixel mixes in the black beyond it
        assert bool((darkest[inside] > 0.99).all())
        assert bool((darkest[~inside] < 0.999).all())


class TestKeepInsideCrop:
    @pytest.mark.parametrize("model", MODELS)
    def test_no_black_border_and_untouched_frames(self, model):
        motion = shaky_motion(60, seed=2)
        path = path_from_homographies(accumulate_path(motion), model, HEIGHT, WIDTH)
        target = path.mean(dim=0, keepdim=True).expand_as(path)
        kept, needed = keep_inside_crop(path, target, model, HEIGHT, WIDTH, 0.1)
        assert 0 < int(needed.sum()) < 60
        torch.testing.assert_close(kept[~needed], target[~needed], rtol=0.0, atol=0.0)
        corrections = corrections_from_paths(path, kept, model, HEIGHT, WIDTH)
        assert bool(crop_inside(corrections, HEIGHT, WIDTH, 0.1).all())
        white = render_white(corrections, "translate" if model == "translation" else "warp", 0.1)
        assert white.min().item() > 0.99
        # moved only as far as needed: the clamped frames still correct part of the way
        moved = (kept - path)[needed].abs().amax(dim=1)
        assert bool((moved > 0.0).all())

    def test_planner_option(self):
        motion = shaky_motion(30, seed=3)
        planner = PathSmoothingPlanner(MeanOverTime(), "similarity", crop_ratio=0.1)
        out = planner(lagged(motion), torch.ones(30, 1, dtype=torch.bool), HEIGHT, WIDTH)
        assert bool(crop_inside(out, HEIGHT, WIDTH, 0.1).all())
        free = PathSmoothingPlanner(MeanOverTime(), "similarity")(lagged(motion), torch.ones(30, 1, dtype=torch.bool),
                                                                  HEIGHT, WIDTH)
        assert not bool(crop_inside(free, HEIGHT, WIDTH, 0.1).all())
        torch.testing.assert_close(out, plan_path_smoothing(motion, MeanOverTime(), "similarity", HEIGHT, WIDTH,
                                                            crop_ratio=0.1))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            scripted = torch.jit.script(planner)
        torch.testing.assert_close(scripted(lagged(motion), torch.ones(30, 1, dtype=torch.bool), HEIGHT, WIDTH), out)
        # the count of frames it pulled back: those whose unclamped correction left the window
        expected = int((~crop_inside(free, HEIGHT, WIDTH, 0.1)).sum())
        assert planner.frames_kept_inside(lagged(motion), HEIGHT, WIDTH) == expected > 0
        assert scripted.frames_kept_inside(lagged(motion), HEIGHT, WIDTH) == expected
        assert PathSmoothingPlanner(MeanOverTime(), "similarity").frames_kept_inside(lagged(motion), HEIGHT, WIDTH) == 0
        with pytest.raises(ValueError, match="crop_ratio"):
            PathSmoothingPlanner(MeanOverTime(), crop_ratio=1.5)
        with pytest.raises(ValueError, match="plans for crop_ratio"):
            StabilizerModule(nn.Identity(), planner, "warp", 0.2)


class TestSmallestInsideCrop:
    def test_shift(self):
        from stn_stab.planning.path_smoothing import smallest_inside_crop

        shifts = torch.eye(3, dtype=torch.float64).repeat(3, 1, 1)
        shifts[1, 0, 2] = 5.0    # 5 px right: the left margin must be >= 5 px of 64, i.e. ratio >= 10 / 64
        ratio, left = smallest_inside_crop(shifts, HEIGHT, WIDTH)
        assert left == 0 and 10 / 64 <= ratio <= 10 / 64 + 1e-6
        assert bool(crop_inside(shifts, HEIGHT, WIDTH, ratio).all())
        assert not bool(crop_inside(shifts, HEIGHT, WIDTH, ratio - 1e-3).all())
        assert smallest_inside_crop(torch.eye(3, dtype=torch.float64)[None], HEIGHT, WIDTH) == (0.0, 0)
        shifts[2, 1, 2] = -20.0  # 20 px of 48 up: more than a 0.2 crop allows
        assert smallest_inside_crop(shifts, HEIGHT, WIDTH, 0.2) == (0.2, 1)
        with pytest.raises(ValueError, match="max_ratio"):
            smallest_inside_crop(shifts, HEIGHT, WIDTH, 1.0)
