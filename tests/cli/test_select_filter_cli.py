import json
import os

import pytest

from stn_stab.cli import select_filter


def _one_error_line(capsys):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("stn-stab: error: ")
    return err[0]


class TestSelectFilterCli:
    def test_missing_dataset(self, tmp_path, capsys):
        code = select_filter.main(["--dataset", str(tmp_path / "nope"), "--out", str(tmp_path / "rep"), "--quiet"])
        assert code == 2
        assert "no such folder" in _one_error_line(capsys)
        assert not (tmp_path / "rep").exists()

    def test_bad_system(self, tmp_path, capsys):
        code = select_filter.main(["--dataset", str(tmp_path), "--systems", "homography-ma", "--quiet"])
        assert code == 2
        assert "unknown system 'homography-ma'" in _one_error_line(capsys)

    @pytest.mark.parametrize("flags", [["--alpha", "-1"], ["--top-k", "0"], ["--motion", "guess"],
                                       ["--ssim", "some"], ["--max-frames", "2"]])
    def test_bad_values(self, tmp_path, capsys, flags):
        assert select_filter.main(["--dataset", str(tmp_path), "--quiet"] + flags) == 2
        _one_error_line(capsys)

    def test_not_a_dataset(self, tmp_path, capsys):
        assert select_filter.main(["--dataset", str(tmp_path), "--out", str(tmp_path / "rep"), "--quiet"]) == 2
        assert "manifest.json" in _one_error_line(capsys)

    @pytest.mark.slow
    def test_end_to_end(self, tmp_path, capsys):
        from stn_stab.data.dataset import make_dataset

        make_dataset(str(tmp_path / "ds"), procedural=2, procedural_frames=16, procedural_size=(96, 72), seed=1)
        code = select_filter.main(["--dataset", str(tmp_path / "ds"), "--out", str(tmp_path / "rep")])
        assert code == 0, capsys.readouterr().err
        out = capsys.readouterr().out
        assert "auto vs default" in out
        results = json.load(open(tmp_path / "rep" / "results.json"))
        assert results["num_videos"] == 2
        for system in ("translation-filter", "homography-filter"):
            assert sum(results["wins"][system]["best"]["by_level"].values()) == 2
            assert len(results["videos"][0]["systems"][system]["ranking"]) == 20
        assert os.path.getsize(tmp_path / "rep" / "wins.png") > 1000
