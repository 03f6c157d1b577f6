import pytest
import torch

from stn_stab.smoothing import (
    EWMA,
    SMOOTHER_NAMES,
    Butterworth,
    DualEWMA,
    DualMovingAverage,
    FFTLowPass,
    Gaussian,
    Kalman,
    MovingAverage,
    build_smoother,
)

from ._helpers import random_path, script


class TestBuildSmoother:
    def test_types_and_levels(self):
        assert build_smoother("moving_average", 20).window == 20
        assert isinstance(build_smoother("moving_average", 20), MovingAverage)
        assert build_smoother("moving_average", 20).causal
        assert isinstance(build_smoother("dual_moving_average", 20), DualMovingAverage)
        ewma = build_smoother("ewma", 20)
        assert isinstance(ewma, EWMA) and ewma.alpha == pytest.approx(2.0 / 21.0)
        assert isinstance(build_smoother("dual_ewma", 20), DualEWMA)
        butterworth = build_smoother("butterworth", 70, fps=25.0)
        assert isinstance(butterworth, Butterworth)
        assert (butterworth.order, butterworth.cutoff_hz, butterworth.fps) == (2, pytest.approx(0.7), 25.0)
        assert butterworth.zero_phase
        assert (
            isinstance(build_smoother("gaussian", 9), Gaussian) and build_smoother("gaussian", 9).sigma == 9.0
        )
        kalman = build_smoother("kalman", 50)
        assert isinstance(kalman, Kalman) and kalman.prediction_error_covariance == 50.0
        assert not kalman.smoother
        fft = build_smoother("fft", 85)
        assert isinstance(fft, FFTLowPass) and fft.cutoff_hz == pytest.approx(0.85)

    @pytest.mark.parametrize("name", SMOOTHER_NAMES)
    def test_every_name_smooths_and_scripts(self, name):
        module = build_smoother(name, 6)
        path = random_path(2, 90, 8)
        out = module(path)
        assert out.shape == path.shape
        # Every filter removes jitter: the frame-to-frame differences shrink.
        assert float(out.diff(dim=1).pow(2).mean()) < float(path.diff(dim=1).pow(2).mean())
        torch.testing.assert_close(script(module)(path), out, atol=1e-12, rtol=0.0)

    def test_errors(self):
        with pytest.raises(ValueError, match="unknown smoother"):
            build_smoother("median", 5)
        with pytest.raises(ValueError, match="whole number"):
            build_smoother("moving_average", 2.5)
        with pytest.raises(ValueError, match="whole number"):
            build_smoother("dual_ewma", 7.5)
        with pytest.raises(ValueError, match="cut-off"):
            build_smoother("butterworth", 0)
        with pytest.raises(ValueError, match="span"):
            build_smoother("ewma", 0.5)


class TestLowFrameRates:
    @pytest.mark.parametrize("name", ["butterworth", "fft"])
    @pytest.mark.parametrize("fps", [1.0, 1.2])
    def test_cutoff_above_nyquist_is_lowered_with_a_warning(self, name, fps):
        # issue: the default Butterworth 60 (0.6 Hz) was refused under 1.2 fps
        with pytest.warns(UserWarning, match="too high for"):
            module = build_smoother(name, 60, fps=fps)
        assert module.cutoff_hz == pytest.approx(0.8 * fps / 2)
        path = random_path(1, 40, 2)
        assert torch.isfinite(module(path)).all()

    def test_usable_cutoff_is_kept(self, recwarn):
        assert build_smoother("butterworth", 60, fps=24.0).cutoff_hz == pytest.approx(0.6)
        assert build_smoother("fft", 100, fps=240.0).cutoff_hz == pytest.approx(1.0)
        assert not [w for w in recwarn if issubclass(w.category, UserWarning)]
        with pytest.warns(UserWarning, match="too high"):
            assert build_smoother("butterworth", 1500, fps=30.0).cutoff_hz == pytest.approx(12.0)

    def test_module_still_refuses_with_what_works(self):
        with pytest.raises(ValueError, match=r"below 0.5 Hz \(a level below 50"):
            Butterworth(cutoff=60, fps=1.0)
