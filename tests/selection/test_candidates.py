import pytest

from stn_stab.selection.candidates import (
    SELECTION_SYSTEMS,
    Candidate,
    candidate_label,
    check_system,
    fixed_default,
    path_model,
    table_7_1_candidates,
)


class TestTable71Candidates:
    def test_exactly_table_7_1(self):
        cands = table_7_1_candidates()
        assert len(cands) == 20
        assert len(set(cands)) == 20
        expected = {"butterworth": [20, 30, 50, 60, 70], "gaussian": [6, 8, 9, 10, 12], "kalman": [1, 5, 10, 30, 50],
                    "fft": [40, 50, 75, 85, 100]}
        for name, levels in expected.items():
            assert [c.level for c in cands if c.filter_name == name] == [float(v) for v in levels]

    def test_labels(self):
        assert Candidate("butterworth", 70.0).label == "butterworth 70"
        assert candidate_label("kalman", 1) == "kalman 1"


class TestSystems:
    def test_defaults_are_tables_7_2_7_3(self):
        assert fixed_default("translation-filter") == Candidate("butterworth", 70.0)
        assert fixed_default("homography-filter") == Candidate("butterworth", 60.0)

    def test_models(self):
        assert [path_model(s) for s in SELECTION_SYSTEMS] == ["translation", "homography"]

    def test_bad_system(self):
        with pytest.raises(ValueError, match="unknown system"):
            check_system("homography-ma")
