"""build_stabilizer's frame rate and smoothing units: fps never silently assumed, cut-offs in Hz, windows in
seconds, and every default system working from 1 to 240 fps."""

import warnings

import pytest
import torch

from stn_stab.smoothing import Butterworth, FFTLowPass, Gaussian, Kalman, MovingAverage
from stn_stab.systems import DEFAULT_METHOD, FILTERS, METHODS, build_stabilizer

from .test_stabilizer import tiny_estimator

H, W = 48, 64


def clip(frames: int, seed: int = 0) -> torch.Tensor:
    # a shaking textured scene: shifted copies of one smooth random image
    base = torch.rand(1, 3, H + 8, W + 8, generator=torch.Generator().manual_seed(seed))
    base = torch.nn.functional.avg_pool2d(base, 3, 1, 1)
    offsets = torch.randint(0, 5, (frames, 2), generator=torch.Generator().manual_seed(seed + 1))
    return torch.cat([base[..., y:y + H, x:x + W] for y, x in offsets.tolist()])


class TestFps:
    def test_missing_fps_warns_for_filter_systems(self):
        with pytest.warns(UserWarning, match="fps not given, assuming 30 fps"):
            module = build_stabilizer(DEFAULT_METHOD, estimator=tiny_estimator())
        assert module.planner.smoother.fps == 30.0
        with warnings.catch_warnings():
            warnings.simplefilter("error", UserWarning)
            build_stabilizer(DEFAULT_METHOD, estimator=tiny_estimator(), fps=25.0)
            build_stabilizer("translation-mvi", estimator=tiny_estimator())  # no fps needed

    def test_fps_reaches_the_filter_and_the_end_extension(self):
        module = build_stabilizer("translation-filter", estimator=tiny_estimator(), fps=24.0)
        assert module.planner.smoother.fps == 24.0 and module.planner.end_pad == 48

    @pytest.mark.parametrize("fps", [1.0, 1.2, 24.0, 240.0])
    @pytest.mark.parametrize("method", METHODS)
    def test_every_default_system_runs(self, method, fps):
        # issue 21 item 4: a 1 fps clip was refused under the defaults
        window = {} if method.endswith("-filter") else {"window": 3}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # the lowered cut-off at 1 and 1.2 fps
            module = build_stabilizer(method, estimator=tiny_estimator(), fps=fps,
                                      **({} if method == "translation-mvi" else window)).eval()
        with torch.no_grad():
            out = module(clip(6))
        assert out.shape[0] == 6 and torch.isfinite(out).all()

    @pytest.mark.parametrize("fps", [1.0, 1.2])
    @pytest.mark.parametrize("filter_name", FILTERS)
    def test_every_default_filter_builds_at_low_fps(self, filter_name, fps):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            module = build_stabilizer("translation-filter", filter_name, estimator=tiny_estimator(), fps=fps)
        smoother = module.planner.smoother
        lowered = [w for w in caught if "too high for" in str(w.message)]
        if isinstance(smoother, (Butterworth, FFTLowPass)):
            assert smoother.cutoff_hz < fps / 2
            assert len(lowered) == 1
        else:
            assert not lowered


class TestHumanUnits:
    def test_cutoff_hz(self):
        module = build_stabilizer(DEFAULT_METHOD, estimator=tiny_estimator(), fps=25.0, cutoff_hz=0.4)
        assert isinstance(module.planner.smoother, Butterworth)
        assert module.planner.smoother.cutoff_hz == pytest.approx(0.4)
        gaussian = build_stabilizer("translation-filter", "gaussian", estimator=tiny_estimator(), fps=30.0,
                                    cutoff_hz=0.5).planner.smoother
        assert isinstance(gaussian, Gaussian) and gaussian.sigma == pytest.approx(0.1325 * 30 / 0.5, rel=1e-3)

    def test_window_s(self):
        est = tiny_estimator()
        ma = build_stabilizer("similarity-filter", "moving_average", estimator=est, fps=50.0, window_s=0.4)
        assert isinstance(ma.planner.smoother, MovingAverage) and ma.planner.smoother.window == 20
        kalman = build_stabilizer("translation-filter", "kalman", estimator=est, fps=30.0, window_s=0.2)
        assert isinstance(kalman.planner.smoother, Kalman)
        # 6 frames of time constant: between the thesis levels 30 (5.5 frames) and 50 (7.1 frames)
        assert 30.0 < kalman.planner.smoother.prediction_error_covariance < 50.0

    def test_errors(self):
        est = tiny_estimator()
        with pytest.raises(ValueError, match="at most one"):
            build_stabilizer(DEFAULT_METHOD, estimator=est, fps=30.0, level=60, cutoff_hz=0.6)
        with pytest.raises(ValueError, match="takes cutoff_hz, not window_s"):
            build_stabilizer(DEFAULT_METHOD, estimator=est, fps=30.0, window_s=1.0)
        with pytest.raises(ValueError, match="takes no"):
            build_stabilizer("translation-mvi", estimator=est, cutoff_hz=0.6)
