import math

import pytest

from stn_stab.selection.candidates import CandidateResult
from stn_stab.selection.ranking import WinCounts, find_result, rank_results, stab_score


def _result(name, level, dx, dy, en_low, system="translation-filter"):
    return CandidateResult(system, name, float(level), dx, dy, en_low, math.nan, 0.0, 0)


class TestStabScore:
    def test_eq_7_1(self):
        assert stab_score(0.01, 0.02, 0.5, alpha=0.01) == pytest.approx(0.01 + 0.02 + 0.02)

    def test_nan_is_worst(self):
        assert stab_score(math.nan, 0.0, 1.0) == math.inf

    def test_bad_alpha(self):
        with pytest.raises(ValueError):
            stab_score(0.0, 0.0, 1.0, alpha=-1.0)


class TestRankResults:
    def test_known_best(self):
        results = [_result("butterworth", 70, 0.02, 0.02, 1.0), _result("kalman", 50, 0.005, 0.005, 0.9),
                   _result("fft", 100, 0.001, 0.001, 0.1)]  # smallest D_f, but a shaky path: alpha / En_low = 0.1
        ranked = rank_results(results, alpha=0.01)
        assert [r.filter_name for r, _ in ranked] == ["kalman", "butterworth", "fft"]
        assert ranked[0][1] == pytest.approx(0.01 + 0.01 / 0.9)
        # without the frequency term the smallest displacement wins
        assert rank_results(results, alpha=0.0)[0][0].filter_name == "fft"

    def test_ties_keep_order(self):
        results = [_result("gaussian", 6, 0.01, 0.01, 1.0), _result("gaussian", 8, 0.01, 0.01, 1.0)]
        assert [r.level for r, _ in rank_results(results)] == [6.0, 8.0]

    def test_find_result(self):
        results = [_result("gaussian", 6, 0.01, 0.01, 1.0)]
        assert find_result(results, "translation-filter", "gaussian", 6).level == 6.0
        with pytest.raises(KeyError):
            find_result(results, "homography-filter", "gaussian", 6)


class TestWinCounts:
    def test_counts_sum_to_videos(self):
        wins, top = WinCounts(1), WinCounts(3)
        videos = [[("butterworth", 70), ("kalman", 50), ("fft", 40)], [("kalman", 50), ("gaussian", 6), ("fft", 40)],
                  [("butterworth", 70), ("butterworth", 60), ("kalman", 1)]]
        for order in videos:
            ranked = [(_result(n, lv, 0.01 * i, 0.0, 1.0), 0.01 * i) for i, (n, lv) in enumerate(order)]
            wins.add(ranked)
            top.add(ranked)
        assert sum(wins.by_level.values()) == 3 == wins.num_videos
        assert wins.by_level == {"butterworth 70": 2, "kalman 50": 1}
        assert wins.by_filter == {"butterworth": 2, "kalman": 1}
        assert sum(top.by_level.values()) == 9
        assert top.as_dict()["by_filter"] == {"butterworth": 3, "kalman": 3, "fft": 2, "gaussian": 1}

    def test_bad_k(self):
        with pytest.raises(ValueError):
            WinCounts(0)
