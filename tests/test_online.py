import time

import pytest
import torch
from torch import Tensor, nn

from stn_stab.motion.estimator import MotionEstimator
from stn_stab.online import CAUSAL_FILTERS, OnlineStabilizer, build_online, check_causal
from stn_stab.planning import LagAveragePlanner, MotionIntegrationPlanner, PathSmoothingPlanner
from stn_stab.smoothing import (
    EWMA,
    Butterworth,
    DualEWMA,
    DualMovingAverage,
    FFTLowPass,
    Gaussian,
    Kalman,
    MovingAverage,
)
from stn_stab.stabilizer import StabilizerModule
from stn_stab.systems import build_stabilizer

from .test_stabilizer import H, W, tiny_estimator, video

CAUSAL_SYSTEMS = {
    "ewma-path": lambda: StabilizerModule(tiny_estimator(),
                                          PathSmoothingPlanner(EWMA(0.3), "similarity", detrend=False)),
    "butterworth-causal": lambda: StabilizerModule(
        tiny_estimator(), PathSmoothingPlanner(Butterworth(2, 300.0, zero_phase=False), "homography", False)),
    "kalman-translate": lambda: build_online("translation-filter", "kalman", 5.0, estimator=tiny_estimator()).module,
    "lag-average-clamped": lambda: build_stabilizer("homography-ma", estimator=tiny_estimator(), window=3),
    "translation-ewma": lambda: build_stabilizer("translation-ewma-dual", estimator=tiny_estimator(), window=4),
    "mvi": lambda: build_stabilizer("translation-mvi", estimator=tiny_estimator(), damping=0.8),
    "keyframes": lambda: StabilizerModule(keyframe_estimator(3),
                                          PathSmoothingPlanner(EWMA(0.3), "similarity", detrend=False)),
}


def keyframe_estimator(interval: int) -> MotionEstimator:
    est = tiny_estimator()
    est.keyframe_interval = interval
    return est


def offline(module: StabilizerModule, frames: Tensor) -> Tensor:
    with torch.no_grad():
        return module(frames)


class CountingPlanner(LagAveragePlanner):
    """A causal planner that records how many frames each plan covers."""

    def __init__(self, window: int) -> None:
        super().__init__(window, "ewma", False, "translation")
        self.plan_lengths = []

    def forward(self, past_homo_cur: Tensor, valid: Tensor, height: int, width: int) -> Tensor:
        self.plan_lengths.append(past_homo_cur.shape[0])
        return super().forward(past_homo_cur, valid, height, width)


class CountingEstimator(MotionEstimator):
    """Counts the frame pairs the network is run on."""

    def __init__(self) -> None:
        base = tiny_estimator()
        super().__init__(base.localization, 0, 8, 1, 1)
        self.pairs = 0

    def estimate_pairs(self, ref_prepared: Tensor, cur_prepared: Tensor) -> Tensor:
        self.pairs += ref_prepared.shape[0]
        return super().estimate_pairs(ref_prepared, cur_prepared)


class TestOnlineStabilizer:
    def test_output_per_frame(self):
        online = OnlineStabilizer(CAUSAL_SYSTEMS["ewma-path"](), history=8)
        frames = video(3)
        for t in range(3):
            out = online.push(frames[t])
            assert out.shape == (3, 44, 58) and out.dtype == frames.dtype
        assert online.num_frames == 3
        assert online(frames[0]).shape == (3, 44, 58)

    def test_bounded_state_and_work(self):
        estimator = CountingEstimator()
        planner = CountingPlanner(window=3)
        online = OnlineStabilizer(StabilizerModule(estimator, planner, "translate"), history=5)
        frames = video(12)
        for t in range(12):
            before = estimator.pairs
            online.push(frames[t])
            prepared, rows = online.buffer_lengths()
            assert prepared == min(t + 1, 3) and rows == min(t + 1, 5)
            assert estimator.pairs - before == min(t, 3)       # only the lags' pairs, once each
        assert planner.plan_lengths == [min(t + 1, 5) for t in range(12)]

    def test_keyframes_bounded_state_and_work(self):
        estimator = CountingEstimator()
        estimator.keyframe_interval = 4
        online = OnlineStabilizer(StabilizerModule(estimator, PathSmoothingPlanner(EWMA(0.3), "translation", False),
                                                   "translate"), history=6)
        frames = video(12)
        for t in range(12):
            before = estimator.pairs
            online.push(frames[t])
            assert online.buffer_lengths() == (min(t + 1, 4), min(t + 1, 6))
            assert estimator.pairs - before == min(t, 1)        # one pair per frame: against its keyframe

    def test_keyframes_replace_unusable_estimates(self):
        class NanEstimator(CountingEstimator):
            def estimate_pairs(self, ref_prepared, cur_prepared):
                return torch.full((ref_prepared.shape[0], 3, 3), float("nan"))
        estimator = NanEstimator()
        estimator.keyframe_interval = 3
        online = OnlineStabilizer(StabilizerModule(estimator, PathSmoothingPlanner(EWMA(0.3), "translation", False),
                                                   "translate"), history=6)
        outs = [online.push(frame) for frame in video(5)]
        assert online.num_replaced == 4 and all(torch.isfinite(out).all() for out in outs)

    @pytest.mark.parametrize("name", list(CAUSAL_SYSTEMS))
    def test_equals_offline_within_history(self, name):
        # float64: one pair at a time vs batched convolutions differ by float32 rounding, which bilinear
        # sampling of noise frames turns into ~1e-5; in float64 only the logic can differ
        module = CAUSAL_SYSTEMS[name]().eval().double()
        history = 6
        frames = video(history + 3, seed=3).double()
        online = OnlineStabilizer(module, history)
        live = torch.stack([online.push(frame) for frame in frames])
        expected = offline(module, frames)
        torch.testing.assert_close(live[:history], expected[:history], atol=1e-9, rtol=0.0)
        if name == "translation-ewma":
            # lag averages look at the current row only: equal on every frame
            torch.testing.assert_close(live, expected, atol=1e-9, rtol=0.0)

    def test_window_forgets_old_motion(self):
        # past the window an infinite-memory filter is restarted at the window's first frame: close to
        # the offline output, but not equal
        module = CAUSAL_SYSTEMS["ewma-path"]().eval()
        frames = video(10, seed=4)
        online = OnlineStabilizer(module, history=4)
        live = torch.stack([online.push(frame) for frame in frames])
        assert not torch.allclose(live[4:], offline(module, frames)[4:], atol=1e-5)

    def test_reset(self):
        online = OnlineStabilizer(CAUSAL_SYSTEMS["kalman-translate"](), history=4)
        frames = video(5, seed=5)
        first = [online.push(frame) for frame in frames]
        with pytest.raises(ValueError, match="size changed"):
            online.push(torch.rand(3, H + 2, W))
        online.reset()
        assert online.buffer_lengths() == (0, 0) and online.num_frames == 0
        again = [online.push(frame) for frame in frames]
        for a, b in zip(first, again, strict=True):
            assert torch.equal(a, b)
        online.reset()
        assert online.push(torch.rand(3, H + 2, W)).shape[-2] == 46

    @pytest.mark.parametrize("smoother", [
        Gaussian(3.0), FFTLowPass(100.0), MovingAverage(5, causal=False), Butterworth(2, 60.0, zero_phase=True),
        Kalman(5.0, smoother=True), nn.Identity()])
    def test_rejects_non_causal(self, smoother):
        module = StabilizerModule(tiny_estimator(), PathSmoothingPlanner(smoother, "translation", detrend=False))
        with pytest.raises(ValueError, match="causal"):
            OnlineStabilizer(module)

    def test_rejects_detrending(self):
        # the offline default: a causal filter, but the trend line ends at the last frame
        module = build_stabilizer("translation-filter", "kalman", estimator=tiny_estimator())
        with pytest.raises(ValueError, match="detrend"):
            OnlineStabilizer(module)

    @pytest.mark.parametrize("smoother", [
        MovingAverage(5, causal=True), DualMovingAverage(6), EWMA(0.2), DualEWMA(8),
        Butterworth(2, 60.0, zero_phase=False), Kalman(5.0, smoother=False)])
    def test_accepts_causal(self, smoother):
        check_causal(PathSmoothingPlanner(smoother, "translation", detrend=False))
        check_causal(LagAveragePlanner(4))
        check_causal(MotionIntegrationPlanner())

    def test_errors(self):
        module = CAUSAL_SYSTEMS["ewma-path"]()
        with pytest.raises(TypeError, match="StabilizerModule"):
            OnlineStabilizer(nn.Identity())
        with pytest.raises(ValueError, match="causal planner"):
            OnlineStabilizer(StabilizerModule(tiny_estimator(), nn.Identity()))
        with pytest.raises(ValueError, match="history"):
            OnlineStabilizer(CAUSAL_SYSTEMS["translation-ewma"](), history=3)     # lags 1..4
        with pytest.raises(ValueError, match="history"):
            OnlineStabilizer(module, history=1)
        online = OnlineStabilizer(module)
        with pytest.raises(TypeError, match="float"):
            online.push(torch.zeros(3, H, W, dtype=torch.uint8))
        with pytest.raises(ValueError, match="shape"):
            online.push(video(1))
        with pytest.raises(ValueError, match="small"):
            online.push(torch.rand(3, 8, 8))


class TestBuildOnline:
    def test_default(self):
        online = build_online(estimator=tiny_estimator(), history=24)
        planner = online.module.planner
        assert isinstance(planner, LagAveragePlanner) and planner.weighting == "ewma" and planner.window == 20
        assert online.module.synthesis == "translate" and online.history == 24

    def test_filters(self):
        kalman = build_online("translation-filter", estimator=tiny_estimator()).module.planner.smoother
        assert isinstance(kalman, Kalman) and not kalman.smoother and kalman.prediction_error_covariance == 50.0
        assert not build_online("translation-filter", estimator=tiny_estimator()).module.planner.detrend
        butter = build_online("homography-filter", "butterworth", estimator=tiny_estimator()).module
        assert isinstance(butter.planner.smoother, Butterworth) and not butter.planner.smoother.zero_phase
        assert butter.planner.smoother.cutoff == 60.0 and butter.synthesis == "warp"
        for name in CAUSAL_FILTERS:
            build_online("similarity-filter", name, estimator=tiny_estimator())
        for name in ("gaussian", "fft"):
            with pytest.raises(ValueError, match="future"):
                build_online("similarity-filter", name, estimator=tiny_estimator())


@pytest.mark.slow
class TestOnlineLatency:
    @pytest.mark.parametrize("method,filter_name", [("translation-ewma", None), ("translation-filter", "kalman"),
                                                    ("similarity-filter", "butterworth")])
    def test_latency_320x240(self, method, filter_name):
        online = build_online(method, filter_name)        # the shipped network
        frames = torch.rand(40, 3, 240, 320, generator=torch.Generator().manual_seed(0))
        times = []
        for frame in frames:
            start = time.perf_counter()
            online.push(frame)
            times.append(time.perf_counter() - start)
        steady = torch.tensor(times[20:]) * 1000.0
        print(f"\n{method} {filter_name}: median {float(steady.median()):.1f} ms, max {float(steady.max()):.1f} ms "
              f"per 320x240 frame (torch threads: {torch.get_num_threads()})")
        assert float(steady.median()) < 5000.0
