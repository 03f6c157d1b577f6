import math
import warnings

import numpy as np
import pytest
import torch
from torch import Tensor, nn

from stn_stab.planning.camera_path import accumulate_path, homographies_from_path, path_from_homographies
from stn_stab.planning.l1_optimal import (
    L1ExportError,
    L1OptimalPlanner,
    L1PlanError,
    l1_optimal_path,
    plan_l1_optimal,
)
from stn_stab.stabilizer import StabilizerModule
from stn_stab.synthesis.crop import crop_box

HEIGHT, WIDTH = 48, 64   # not square


def motion_from_path(first_homo_cur: Tensor) -> Tensor:
    """Frame-to-frame motion ``(T - 1, 3, 3)`` whose accumulation is ``first_homo_cur`` ``(T, 3, 3)``."""
    return torch.linalg.solve(first_homo_cur[:-1], first_homo_cur[1:])


def translation_motion(xy: Tensor) -> Tensor:
    """Motion of a camera whose path is the translations ``xy`` ``(T, 2)`` (``xy[0]`` taken as the origin)."""
    return motion_from_path(homographies_from_path(xy - xy[:1], "translation", HEIGHT, WIDTH))


def shaky_similarity_path(num: int, seed: int, angle: float = 0.03, log_scale: float = 0.02,
                          shift: float = 3.0) -> Tensor:
    """``(T, 4)`` similarity path: a random walk plus jitter in every parameter (float64)."""
    gen = torch.Generator().manual_seed(seed)
    scales = torch.tensor([log_scale, angle, shift, shift], dtype=torch.float64)
    walk = torch.cumsum(0.2 * torch.randn(num, 4, generator=gen, dtype=torch.float64), dim=0)
    jitter = torch.randn(num, 4, generator=gen, dtype=torch.float64)
    path = (walk + jitter) * scales
    return path - path[:1]


def lagged(prev_homo_cur: Tensor) -> Tensor:
    eye = torch.eye(3, dtype=prev_homo_cur.dtype)[None]
    return torch.cat([eye, prev_homo_cur], dim=0)[:, None]


def render_white(corrections: Tensor, synthesis: str, crop_ratio: float) -> Tensor:
    """White frames moved by ``corrections`` and border-cropped, as the stabiliser renders them."""
    module = StabilizerModule(nn.Identity(), nn.Identity(), synthesis, crop_ratio)
    frames = torch.ones(corrections.shape[0], 1, HEIGHT, WIDTH)
    return module.render(frames, corrections.float())


class TestL1OptimalPath:
    def test_hand_solved(self):
        # 1-D: the camera jumps 4 px right and back; the crop leaves 1 px each side (20 px, ratio 0.1), so
        # P_t in [C_t - 1, C_t + 1]. Cost (w1 + w2)(2 P_1 - P_0 - P_2) is least at P = (1, 3, 1), value 8.
        path = torch.tensor([[0.0, 0.0], [4.0, 0.0], [0.0, 0.0]], dtype=torch.float64)
        smooth = l1_optimal_path(path, "translation", 20, 20, 0.1, weights=(1.0, 1.0, 0.0))
        torch.testing.assert_close(smooth, torch.tensor([[1.0, 0.0], [3.0, 0.0], [1.0, 0.0]],
                                                        dtype=torch.float64), atol=1e-7, rtol=0.0)

    def test_hand_solved_step(self):
        # a step of 10 px with a 2 px margin each side (40 px, ratio 0.1) and velocity only: the path must
        # move at least 10 - 2 - 2 = 6 px; the tie-breaker keeps P as close to C as that allows, so it jumps
        # from 2 to 8 in the frame of the step.
        camera = torch.tensor([0.0, 0.0, 0.0, 10.0, 10.0, 10.0], dtype=torch.float64)
        path = torch.stack([camera, torch.zeros_like(camera)], dim=1)
        smooth = l1_optimal_path(path, "translation", 40, 40, 0.1, weights=(1.0, 0.0, 0.0))
        torch.testing.assert_close(smooth[:, 0], torch.tensor([2.0, 2.0, 2.0, 8.0, 8.0, 8.0], dtype=torch.float64),
                                   atol=1e-7, rtol=0.0)

    @pytest.mark.parametrize("model", ["translation", "similarity"])
    def test_still_camera_gives_a_constant_path(self, model):
        # noise around a constant, smaller than the crop's margin (32 px at 640 x 360, ratio 0.1), over three
        # windows: one position throughout
        gen = torch.Generator().manual_seed(0)
        num = 700
        path = torch.zeros(num, 4, dtype=torch.float64)
        path[:, 2:] = torch.tensor([5.0, -3.0], dtype=torch.float64) + 4.0 * (
            torch.rand(num, 2, generator=gen, dtype=torch.float64) - 0.5)
        path[:, :2] = 0.004 * (torch.rand(num, 2, generator=gen, dtype=torch.float64) - 0.5)
        if model == "translation":
            path = path[:, 2:]
        smooth = l1_optimal_path(path, model, 360, 640, 0.1)
        spread = (smooth.amax(dim=0) - smooth.amin(dim=0)).abs().max().item()
        assert spread < 1e-6
        assert (path - smooth)[:, -2:].abs().max().item() > 1.0  # it did correct the shake

    @pytest.mark.parametrize("model", ["translation", "similarity"])
    def test_constant_pan_gives_a_linear_path(self, model):
        num = 200
        path = torch.zeros(num, 4, dtype=torch.float64)
        path[:, 2] = 2.0 * torch.arange(num, dtype=torch.float64)
        path[:, 3] = -0.5 * torch.arange(num, dtype=torch.float64)
        if model == "translation":
            path = path[:, 2:]
        smooth = l1_optimal_path(path, model, 360, 640, 0.1).numpy()
        assert np.abs(np.diff(smooth, n=2, axis=0)).max() < 1e-6
        velocity = np.diff(smooth[:, -2:], axis=0).mean(axis=0)
        assert velocity[0] > 1.0 and velocity[1] < -0.1  # it still pans, the same way

    def test_windows_agree_with_one_programme(self):
        # windows see 8 s ahead only: the solution costs more than the single programme's, within a bound
        num = 400
        path = shaky_similarity_path(num, seed=3)[:, 2:]

        def cost(p: np.ndarray) -> float:
            return sum(w * np.abs(np.diff(p, n=k, axis=0)).sum()
                       for k, w in zip((1, 2, 3), (10.0, 1.0, 100.0), strict=True))

        whole = l1_optimal_path(path, "translation", 360, 640, 0.1, window=num + 10).numpy()
        windows = l1_optimal_path(path, "translation", 360, 640, 0.1, window=240, overlap=60).numpy()
        assert cost(whole) - 1e-6 <= cost(windows) <= 2.0 * cost(whole)
        assert cost(windows) < 0.5 * cost(path.numpy())

    def test_translation_stays_in_the_budget(self):
        path = shaky_similarity_path(300, seed=1, shift=20.0)[:, 2:]
        smooth = l1_optimal_path(path, "translation", HEIGHT, WIDTH, 0.2)
        top, left, out_h, out_w = crop_box(HEIGHT, WIDTH, 0.2)
        shift = smooth - path   # B's translation
        assert shift[:, 0].min() >= -left - 1e-7 and shift[:, 0].max() <= WIDTH - left - out_w + 1e-7
        assert shift[:, 1].min() >= -top - 1e-7 and shift[:, 1].max() <= HEIGHT - top - out_h + 1e-7

    def test_zero_crop_follows_the_camera(self):
        # no margin and no zoom allowed: B = I is the only feasible update
        path = shaky_similarity_path(50, seed=2)
        smooth = l1_optimal_path(path, "similarity", HEIGHT, WIDTH, 0.0, max_zoom=0.0)
        torch.testing.assert_close(smooth, path, atol=1e-6, rtol=0.0)
        smooth = l1_optimal_path(path[:, 2:], "translation", HEIGHT, WIDTH, 0.0)
        torch.testing.assert_close(smooth, path[:, 2:], atol=1e-9, rtol=0.0)
        # with zoom allowed, the similarity model zooms in to make room
        zoomed = l1_optimal_path(path, "similarity", HEIGHT, WIDTH, 0.0)
        assert (zoomed - path).abs().max().item() > 0.1
        # B = C^-1 P keeps a >= 1 - max_zoom, so its scale (P's over C's) stays >= 0.9
        assert (zoomed[:, 0] - path[:, 0]).min().item() >= math.log(0.9) - 1e-6

    def test_errors(self):
        path = torch.zeros(5, 2, dtype=torch.float64)
        with pytest.raises(ValueError, match="model"):
            l1_optimal_path(path, "homography", HEIGHT, WIDTH)
        with pytest.raises(ValueError, match="must be"):
            l1_optimal_path(path, "similarity", HEIGHT, WIDTH)
        with pytest.raises(ValueError, match="crop_ratio"):
            l1_optimal_path(path, "translation", HEIGHT, WIDTH, 1.0)
        with pytest.raises(ValueError, match="weights"):
            l1_optimal_path(path, "translation", HEIGHT, WIDTH, weights=(0.0, 0.0, 0.0))
        with pytest.raises(ValueError, match="window"):
            l1_optimal_path(path, "translation", HEIGHT, WIDTH, window=10, overlap=8)
        with pytest.raises(ValueError, match="NaN"):
            l1_optimal_path(torch.full((5, 2), math.nan, dtype=torch.float64), "translation", HEIGHT, WIDTH)


class TestSolverFailure:
    def test_raises_by_default(self):
        path = shaky_similarity_path(200, seed=4)
        with pytest.raises(L1PlanError, match="no optimal"):
            l1_optimal_path(path, "similarity", HEIGHT, WIDTH, 0.2, time_limit=1e-9)

    def test_follow_falls_back_to_the_camera(self):
        path = shaky_similarity_path(200, seed=4)
        with pytest.warns(RuntimeWarning, match="follow the camera"):
            smooth = l1_optimal_path(path, "similarity", HEIGHT, WIDTH, 0.2, on_failure="follow", time_limit=1e-9)
        torch.testing.assert_close(smooth, path, atol=1e-9, rtol=0.0)


class TestNoBlackBorder:
    @pytest.mark.parametrize("crop_ratio", [0.1, 0.2])
    def test_similarity(self, crop_ratio):
        # a strong shake with rotation and zoom, on a projective camera path (the correction is a similarity)
        path = shaky_similarity_path(240, seed=5, angle=0.05, log_scale=0.03, shift=4.0)
        first_homo_cur = homographies_from_path(path, "similarity", HEIGHT, WIDTH)
        first_homo_cur[:, 2, :2] += 1e-4 * torch.randn(240, 2, generator=torch.Generator().manual_seed(0),
                                                       dtype=torch.float64)
        first_homo_cur[0] = torch.eye(3, dtype=torch.float64)
        corrections = plan_l1_optimal(motion_from_path(first_homo_cur), "similarity", HEIGHT, WIDTH, crop_ratio,
                                      window=100, overlap=30)
        out = render_white(corrections, "warp", crop_ratio)
        assert out.min().item() > 0.99
        # and it did move the frames: without the budget the same shake shows black
        unbounded = render_white(torch.linalg.inv(first_homo_cur), "warp", crop_ratio)
        assert unbounded.min().item() == 0.0

    def test_translation(self):
        path = shaky_similarity_path(240, seed=6, shift=12.0)[:, 2:]
        corrections = plan_l1_optimal(translation_motion(path), "translation", HEIGHT, WIDTH, 0.2, window=100,
                                      overlap=30)
        out = render_white(corrections, "translate", 0.2)
        assert out.min().item() == 1.0
        assert corrections[:, :2, 2].abs().max().item() >= 4.0


class TestL1OptimalPlanner:
    def test_matches_the_function_and_shapes(self):
        motion = translation_motion(shaky_similarity_path(30, seed=7)[:, 2:])
        planner = L1OptimalPlanner("translation", crop_ratio=0.2)
        out = planner(lagged(motion), torch.ones(30, 1, dtype=torch.bool), HEIGHT, WIDTH)
        assert out.shape == (30, 3, 3) and out.dtype == torch.float64 and planner.lags == [1]
        torch.testing.assert_close(out, plan_l1_optimal(motion, "translation", HEIGHT, WIDTH, 0.2))
        # translation corrections are pure translations (the whole-pixel synthesis needs them)
        torch.testing.assert_close(out[:, :2, :2], torch.eye(2, dtype=torch.float64).expand(30, 2, 2))

    def test_gradient_flows_through_the_camera_path(self):
        motion = motion_from_path(homographies_from_path(shaky_similarity_path(20, seed=8), "similarity", HEIGHT,
                                                         WIDTH)).requires_grad_(True)
        corrections = plan_l1_optimal(motion, "similarity", HEIGHT, WIDTH, 0.1)
        corrections[:, :2, 2].sum().backward()
        assert motion.grad is not None and motion.grad.abs().sum().item() > 0.0

    def test_float32_motion(self):
        motion = translation_motion(shaky_similarity_path(10, seed=9)[:, 2:]).float()
        out = L1OptimalPlanner("translation")(lagged(motion), torch.ones(10, 1, dtype=torch.bool), HEIGHT, WIDTH)
        assert out.dtype == torch.float32

    def test_one_frame(self):
        out = L1OptimalPlanner("similarity")(torch.eye(3, dtype=torch.float64)[None, None],
                                             torch.zeros(1, 1, dtype=torch.bool), HEIGHT, WIDTH)
        torch.testing.assert_close(out, torch.eye(3, dtype=torch.float64)[None])

    def test_accumulated_path_is_the_input(self):
        # the planner works on the model projection of the accumulated motion
        first_homo_cur = homographies_from_path(shaky_similarity_path(12, seed=10), "similarity", HEIGHT, WIDTH)
        path = path_from_homographies(accumulate_path(motion_from_path(first_homo_cur)), "similarity", HEIGHT, WIDTH)
        torch.testing.assert_close(path, path_from_homographies(first_homo_cur, "similarity", HEIGHT, WIDTH))

    def test_not_scriptable(self):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            with pytest.raises(L1ExportError, match="cannot be scripted"):
                torch.jit.script(L1OptimalPlanner())

    def test_not_exportable(self):
        class Wrapper(nn.Module):
            def __init__(self) -> None:
                super().__init__()
                self.planner = L1OptimalPlanner("translation")

            def forward(self, past_homo_cur: Tensor) -> Tensor:
                return self.planner(past_homo_cur, torch.ones(4, 1, dtype=torch.bool), HEIGHT, WIDTH)

        with pytest.raises(Exception, match="cannot be scripted or exported"):
            torch.export.export(Wrapper(), (torch.eye(3).expand(4, 1, 3, 3).clone(),), strict=False)

    def test_errors(self):
        with pytest.raises(ValueError, match="model"):
            L1OptimalPlanner("homography")
        with pytest.raises(ValueError, match="on_failure"):
            L1OptimalPlanner(on_failure="ignore")
        with pytest.raises(ValueError, match="max_zoom"):
            L1OptimalPlanner(max_zoom=-0.1)


class TestL1Systems:
    @pytest.mark.parametrize("method,model,synthesis", [("translation-l1", "translation", "translate"),
                                                        ("similarity-l1", "similarity", "warp")])
    def test_build(self, method, model, synthesis):
        from stn_stab.systems import METHODS, build_stabilizer

        module = build_stabilizer(method, estimator=nn.Identity(), crop_ratio=0.15)
        assert method in METHODS and isinstance(module.planner, L1OptimalPlanner)
        assert module.planner.model == model and module.synthesis == synthesis
        assert module.planner.crop_ratio == module.crop_ratio == 0.15

    def test_errors(self):
        from stn_stab.systems import build_stabilizer

        with pytest.raises(ValueError, match="takes no"):
            build_stabilizer("similarity-l1", "gaussian", estimator=nn.Identity())
        with pytest.raises(ValueError, match="cannot lock"):
            build_stabilizer("translation-l1", estimator=nn.Identity(), still_camera="on")
        with pytest.raises(ValueError, match="plans for crop_ratio"):
            StabilizerModule(nn.Identity(), L1OptimalPlanner(crop_ratio=0.2), "warp", 0.1)

    def test_export_refuses_clearly(self, tmp_path, capsys):
        from stn_stab.cli.export import main

        assert main(["-o", str(tmp_path / "l1.pt"), "--method", "similarity-l1"]) == 2
        assert "cannot be scripted" in capsys.readouterr().err
        assert not (tmp_path / "l1.pt").exists()
