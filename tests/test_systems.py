import pytest
import torch

from stn_stab.planning import LagAveragePlanner, MotionIntegrationPlanner, PathSmoothingPlanner
from stn_stab.smoothing import Butterworth, Kalman
from stn_stab.systems import (
    DEFAULT_LEVEL,
    DEFAULT_METHOD,
    FILTERS,
    METHODS,
    build_stabilizer,
    default_level,
    uses_full_frame,
)

from .test_stabilizer import H, W, tiny_estimator, video


class TestBuildStabilizer:
    @pytest.mark.parametrize("method", list(METHODS))
    def test_every_method_runs(self, method):
        module = build_stabilizer(method, estimator=tiny_estimator(), window=3)
        frames = video(4)
        out = module(frames)
        assert out.shape == (4, 3, *module.output_size(H, W))
        assert bool(torch.isfinite(out).all())
        expected = "translate" if method.startswith("translation") else "warp"
        assert module.synthesis == expected

    @pytest.mark.parametrize("filter_name", FILTERS)
    def test_every_filter_runs(self, filter_name):
        module = build_stabilizer("translation-filter", filter_name, estimator=tiny_estimator())
        assert module(video(4)).shape == (4, 3, *module.output_size(H, W))

    def test_planners(self):
        est = tiny_estimator()
        ma = build_stabilizer("homography-ma-dual", estimator=est, window=6)
        assert isinstance(ma.planner, LagAveragePlanner) and ma.planner.dual and ma.planner.window == 6
        assert ma.planner.weighting == "mean" and ma.planner.model == "homography" and ma.clamp_scale
        ewma = build_stabilizer("translation-ewma", estimator=est)
        assert ewma.planner.weighting == "ewma" and ewma.planner.model == "translation"
        assert not ewma.planner.dual and ewma.planner.lags == list(range(1, 21))
        mvi = build_stabilizer("translation-mvi", estimator=est, damping=0.75)
        assert isinstance(mvi.planner, MotionIntegrationPlanner) and mvi.planner.damping == 0.75
        sim = build_stabilizer("similarity-filter", estimator=est, crop_ratio=0.2)
        assert isinstance(sim.planner, PathSmoothingPlanner) and sim.planner.model == "similarity"
        assert sim.crop_ratio == 0.2

    def test_tables_7_2_and_7_3(self):
        est = tiny_estimator()
        homography = build_stabilizer("homography-filter", estimator=est).planner.smoother
        assert isinstance(homography, Butterworth) and homography.cutoff == 60.0 and homography.zero_phase
        translation = build_stabilizer("translation-filter", estimator=est).planner.smoother
        assert isinstance(translation, Butterworth) and translation.cutoff == 70.0
        kalman_h = build_stabilizer("homography-filter", "kalman", estimator=est).planner.smoother
        kalman_t = build_stabilizer("translation-filter", "kalman", estimator=est).planner.smoother
        assert isinstance(kalman_h, Kalman) and kalman_h.prediction_error_covariance == 1.0
        assert kalman_t.prediction_error_covariance == 50.0
        assert default_level("homography-filter", "butterworth") == 60.0
        assert default_level("translation-filter", "kalman") == 50.0
        default = build_stabilizer(DEFAULT_METHOD, estimator=est).planner.smoother
        assert isinstance(default, Butterworth) and default.cutoff == DEFAULT_LEVEL  # Table 7.3

    def test_level_and_fps(self):
        smoother = build_stabilizer("translation-filter", "butterworth", 30.0, fps=60.0,
                                    estimator=tiny_estimator()).planner.smoother
        assert smoother.cutoff == 30.0 and smoother.fps == 60.0

    def test_errors(self):
        est = tiny_estimator()
        with pytest.raises(ValueError, match="unknown method"):
            build_stabilizer("homography-median", estimator=est)
        with pytest.raises(ValueError, match="unknown filter"):
            build_stabilizer("translation-filter", "wiener", estimator=est)
        with pytest.raises(ValueError, match="takes no"):
            build_stabilizer("translation-ewma", "kalman", estimator=est)
        with pytest.raises(ValueError, match="takes no"):
            build_stabilizer("homography-ma", level=10.0, estimator=est)


class TestUsesFullFrame:
    def test_warp_systems_refine_on_the_whole_frame(self):
        for method in METHODS:
            module = build_stabilizer(method)
            assert module.estimator.full_frame == uses_full_frame(method) == (module.synthesis == "warp")
