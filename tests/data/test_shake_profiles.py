import math

import numpy as np
import pytest
import torch

from stn_stab.data.jitter import random_shake_path
from stn_stab.data.shake_profiles import PROFILE_PARAMETERS, SHAKE_PROFILES, profile_shake


def gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def dominant_hz(signal: torch.Tensor, fps: float) -> float:
    values = signal.numpy() - signal.numpy().mean()
    power = np.abs(np.fft.rfft(values * np.hanning(values.size))) ** 2
    freqs = np.fft.rfftfreq(values.size, 1.0 / fps)
    return float(freqs[1 + np.argmax(power[1:])])


def power_fraction_below(signal: torch.Tensor, fps: float, hz: float) -> float:
    values = signal.numpy() - signal.numpy().mean()
    power = np.abs(np.fft.rfft(values)) ** 2
    freqs = np.fft.rfftfreq(values.size, 1.0 / fps)
    return float(power[freqs < hz].sum() / power.sum())


class TestProfileShake:
    @pytest.mark.parametrize("profile", SHAKE_PROFILES)
    def test_shapes_and_reproducibility(self, profile):
        first = profile_shake(profile, 120, gen(3))
        again = profile_shake(profile, 120, gen(3))
        other = profile_shake(profile, 120, gen(4))
        assert first.shake.shape == (120, 4) and first.shake.dtype == torch.float64
        assert bool(torch.isfinite(first.shake).all())
        torch.testing.assert_close(first.shake, again.shake, rtol=0.0, atol=0.0)
        assert first.details == again.details
        assert not torch.equal(first.shake, other.shake)
        assert (first.intended is None) == (profile != "pan")

    def test_thesis_is_algorithm_1_default(self):
        torch.testing.assert_close(profile_shake("thesis", 50, gen(1)).shake,
                                   random_shake_path(50, gen(1), dtype=torch.float64))

    def test_drift_is_slow_and_as_large_as_documented(self):
        shake = profile_shake("drift", 9000, gen(0)).shake
        params = PROFILE_PARAMETERS["drift"]
        for column in (2, 3):
            assert power_fraction_below(shake[:, column], 30.0, 0.5) > 0.95
            assert 0.6 * params["std_shift_frac"] < float(shake[:, column].std()) < 1.4 * params["std_shift_frac"]
        angle_std = float(shake[:, 1].std()) * 180.0 / math.pi
        assert 0.6 * params["std_angle_deg"] < angle_std < 1.4 * params["std_angle_deg"]
        # the thesis's shake is not slow: most of its power is above 0.5 Hz
        assert power_fraction_below(profile_shake("thesis", 9000, gen(0)).shake[:, 2], 30.0, 0.5) < 0.2

    @pytest.mark.parametrize("seed", [0, 1, 2, 3])
    def test_walking_bobs_at_the_step_frequency(self, seed):
        drawn = profile_shake("walking", 600, gen(seed))
        step = drawn.details["step_hz"]
        assert 1.5 <= step <= 2.5
        bob = dominant_hz(drawn.shake[:, 3], 30.0)
        assert 1.5 - 0.05 <= bob <= 2.5 + 0.05 and abs(bob - step) <= 0.06
        # sway and roll once per stride: half the step frequency
        assert abs(dominant_hz(drawn.shake[:, 2], 30.0) - step / 2) <= 0.06
        assert float(drawn.shake[:, 3].abs().max()) <= PROFILE_PARAMETERS["walking"]["bob_frac"] + 0.003 + 1e-9

    @pytest.mark.parametrize("fps", [30.0, 60.0, 24.0])
    def test_vehicle_vibrates_at_5_to_15_hz(self, fps):
        drawn = profile_shake("vehicle", int(20 * fps), gen(5), fps=fps)
        sideways = dominant_hz(drawn.shake[:, 2], fps)
        assert 5.0 - 0.1 <= sideways <= min(15.0, 0.45 * fps) + 0.1
        assert power_fraction_below(drawn.shake[:, 2], fps, 4.5) < 0.05
        std = float(drawn.shake[:, 2].std())
        assert 0.7 * 0.0025 < std < 1.3 * 0.0025

    def test_vehicle_bumps(self):
        drawn = profile_shake("vehicle", 3000, gen(6))   # 100 s: about 30 bumps
        times = drawn.details["bump_times_s"]
        assert 15 <= len(times) <= 45 and all(0.0 <= t <= 100.0 for t in times)
        # a bump lifts the vertical shake well above the vibration
        assert float(drawn.shake[:, 3].abs().max()) > 3.0 * float(drawn.shake[:, 2].std())

    def test_pan_is_eased_intended_motion_plus_jitter(self):
        kinds = set()
        for seed in range(12):
            drawn = profile_shake("pan", 90, gen(seed))
            kind = drawn.details["kind"]
            kinds.add(kind)
            intended = drawn.intended
            column = {"pan-x": 2, "pan-y": 3, "zoom-in": 0, "zoom-out": 0}[kind]
            span = float(intended[-1, column] - intended[0, column])
            expected = {"pan-x": 0.08, "pan-y": 0.08, "zoom-in": math.log(1.08), "zoom-out": -math.log(1.08)}[kind]
            assert span == pytest.approx(expected, abs=1e-9)
            velocity = intended[1:, column] - intended[:-1, column]
            assert abs(float(velocity[0])) < 0.05 * abs(float(velocity.abs().max()))   # eased: still at the ends
            others = [c for c in range(4) if c != column]
            assert float(intended[:, others].abs().max()) == 0.0
            assert float(drawn.shake[:, 2:].abs().max()) <= 0.015 + 1e-12
        assert len(kinds) >= 3

    def test_errors(self):
        with pytest.raises(ValueError, match="unknown shake profile"):
            profile_shake("earthquake", 10, gen(0))
        with pytest.raises(ValueError, match="num_frames"):
            profile_shake("drift", 0, gen(0))
        with pytest.raises(ValueError, match="fps"):
            profile_shake("walking", 10, gen(0), fps=0.0)
