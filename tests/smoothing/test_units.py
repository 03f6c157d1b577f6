import math

import pytest
import scipy.signal

from stn_stab.smoothing import units
from stn_stab.smoothing.units import (
    TABLE_7_1_LEVELS,
    TABLE_7_2_HOMOGRAPHY,
    TABLE_7_3_TRANSLATION,
    hz_to_normalized,
    level_to_hz,
    level_to_normalized,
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
