import math

import pytest
import scipy.signal

from stn_stab.smoothing import units
from stn_stab.smoothing.kalman import steady_state_gain
from stn_stab.smoothing.units import (
    HUMAN_UNITS,
    MAX_NORMALIZED_CUTOFF,
    TABLE_7_1_LEVELS,
    TABLE_7_2_HOMOGRAPHY,
    TABLE_7_3_TRANSLATION,
    hz_to_level,
    hz_to_normalized,
    level_from_units,
    level_to_hz,
    level_to_normalized,
    usable_cutoff_hz,
)


class TestLevelToHz:
    def test_values(self):
        assert level_to_hz(60) == pytest.approx(0.6)
        assert level_to_hz(100) == pytest.approx(1.0)
        assert [level_to_hz(level) for level in TABLE_7_1_LEVELS["butterworth"]] == pytest.approx(
            [0.2, 0.3, 0.5, 0.6, 0.7]
        )

    @pytest.mark.parametrize("level", [0.0, -5.0, float("nan"), float("inf")])
    def test_errors(self, level):
        with pytest.raises(ValueError, match="cut-off level"):
            level_to_hz(level)


class TestHzToNormalized:
    def test_values(self):
        assert hz_to_normalized(0.6, 30.0) == pytest.approx(0.04)
        assert hz_to_normalized(0.6) == pytest.approx(0.04)  # 30 fps by default
        assert level_to_normalized(70, 60.0) == pytest.approx(0.7 / 30.0)

    def test_errors(self):
        with pytest.raises(ValueError, match="Nyquist"):
            hz_to_normalized(15.0, 30.0)
        with pytest.raises(ValueError, match="Nyquist"):
            hz_to_normalized(20.0, 30.0)
        with pytest.raises(ValueError, match="fps"):
            hz_to_normalized(1.0, 0.0)
        with pytest.raises(ValueError, match="cut-off frequency"):
            hz_to_normalized(-1.0, 30.0)

    def test_butter_minus_3db_at_the_level(self):
        # The design really has its -3 dB point at level / 100 Hz.
        b, a = scipy.signal.butter(2, level_to_normalized(60, 30.0))
        _, response = scipy.signal.freqz(b, a, worN=[0.6], fs=30.0)
        assert abs(response[0]) == pytest.approx(1 / math.sqrt(2), rel=1e-6)


class TestTables:
    def test_contents(self):
        assert TABLE_7_1_LEVELS == {
            "butterworth": (20, 30, 50, 60, 70),
            "gaussian": (6, 8, 9, 10, 12),
            "kalman": (1, 5, 10, 30, 50),
            "fft": (40, 50, 75, 85, 100),
        }
        assert TABLE_7_2_HOMOGRAPHY == {"butterworth": 60, "kalman": 1}
        assert TABLE_7_3_TRANSLATION == {"butterworth": 70, "kalman": 50}
        assert units.DEFAULT_FPS == 30.0

    def test_gaussian_sigmas_span_the_same_band(self):
        # -3 dB frequency of a Gaussian of sigma frames: sqrt(ln 2) / (2 pi sigma) cycles per frame,
        # about 0.13 / sigma; at 30 fps the Table 7.1 sigmas land inside the Butterworth band 0.2-0.7 Hz.
        low, high = level_to_hz(20), level_to_hz(70)
        for sigma in TABLE_7_1_LEVELS["gaussian"]:
            hz = math.sqrt(math.log(2.0)) / (2 * math.pi * sigma) * 30.0
            assert low <= hz <= high


class TestHumanUnits:
    def test_cutoff_hz(self):
        assert hz_to_level(0.6) == pytest.approx(60.0)
        assert level_from_units("butterworth", 30.0, cutoff_hz=0.6) == pytest.approx(60.0)
        assert level_from_units("fft", 25.0, cutoff_hz=0.85) == pytest.approx(85.0)
        # the Gaussian's sigma whose -3 dB point is the cut-off (checked on the sampled kernel's response)
        sigma = level_from_units("gaussian", 30.0, cutoff_hz=0.5)
        radius = int(4 * sigma + 0.5)
        taps = [math.exp(-0.5 * (k / sigma) ** 2) for k in range(-radius, radius + 1)]
        _, response = scipy.signal.freqz([t / sum(taps) for t in taps], [1.0], worN=[0.5], fs=30.0)
        assert abs(response[0]) == pytest.approx(1 / math.sqrt(2), abs=1e-3)

    def test_window_s(self):
        assert level_from_units("moving_average", 30.0, window_s=0.5) == 15.0
        assert level_from_units("dual_moving_average", 24.0, window_s=1.0) == 24.0
        assert level_from_units("moving_average", 1.0, window_s=0.2) == 1.0  # at least one frame
        assert level_from_units("ewma", 60.0, window_s=0.5) == pytest.approx(30.0)
        assert level_from_units("dual_ewma", 25.0, window_s=0.3) == 8.0
        assert level_from_units("gaussian", 30.0, window_s=0.3) == pytest.approx(9.0)
        # Kalman: the steady-state EWMA has the asked time constant -1 / ln(1 - K)
        ratio = level_from_units("kalman", 30.0, window_s=0.25)
        gain = steady_state_gain(ratio)
        assert -1.0 / math.log(1.0 - gain) == pytest.approx(7.5, rel=1e-9)

    def test_every_filter_takes_a_unit(self):
        assert set(HUMAN_UNITS) == set(TABLE_7_1_LEVELS) | {"moving_average", "dual_moving_average", "ewma",
                                                             "dual_ewma"}

    def test_errors(self):
        with pytest.raises(ValueError, match="exactly one"):
            level_from_units("butterworth", 30.0)
        with pytest.raises(ValueError, match="exactly one"):
            level_from_units("gaussian", 30.0, cutoff_hz=0.5, window_s=1.0)
        with pytest.raises(ValueError, match="takes cutoff_hz, not window_s"):
            level_from_units("butterworth", 30.0, window_s=1.0)
        with pytest.raises(ValueError, match="takes window_s, not cutoff_hz"):
            level_from_units("kalman", 30.0, cutoff_hz=1.0)
        with pytest.raises(ValueError, match="unknown smoother"):
            level_from_units("median", 30.0, window_s=1.0)
        with pytest.raises(ValueError, match="window"):
            level_from_units("ewma", 30.0, window_s=-1.0)
        with pytest.raises(ValueError, match="fps"):
            level_from_units("ewma", 0.0, window_s=1.0)


class TestUsableCutoff:
    def test_kept_below_the_limit(self, recwarn):
        assert usable_cutoff_hz(0.6, 30.0) == 0.6
        assert usable_cutoff_hz(0.39, 1.0) == 0.39
        assert not [w for w in recwarn if issubclass(w.category, UserWarning)]

    @pytest.mark.parametrize("fps", [1.0, 1.2])
    def test_lowered_with_a_warning(self, fps):
        with pytest.warns(UserWarning, match="0.6 Hz is too high"):
            usable = usable_cutoff_hz(0.6, fps)
        assert usable == pytest.approx(MAX_NORMALIZED_CUTOFF * fps / 2)
        assert hz_to_normalized(usable, fps) < 1.0  # and it can be designed

    def test_nyquist_error_says_what_works(self):
        with pytest.raises(ValueError, match=r"use a cut-off below 0.5 Hz \(a level below 50"):
            hz_to_normalized(0.6, 1.0)
