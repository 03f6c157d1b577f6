"""``stn-stab evaluate``: errors are one line and exit code 2; a tiny run writes the report it documents."""

import argparse
import json
import os
import shlex

import pytest

from stn_stab.cli import evaluate
from stn_stab.data.dataset import make_dataset


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    folder = os.path.join(str(tmp_path_factory.mktemp("evaluate_cli")), "dataset")
    make_dataset(folder, procedural=1, procedural_frames=8, procedural_size=(96, 72), seed=1)
    return folder


def _one_error_line(capsys):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("stn-stab: error: ")
    return err[0]


class TestErrors:
    def test_missing_dataset(self, tmp_path, capsys):
        code = evaluate.main(["--dataset", str(tmp_path / "nope"), "--out", str(tmp_path / "r"), "--quiet"])
        assert code == 2
        assert "not found" in _one_error_line(capsys)
        assert not os.path.exists(tmp_path / "r")

    def test_bad_manifest(self, tmp_path, capsys):
        (tmp_path / "manifest.json").write_text("{not json")
        assert evaluate.main(["--dataset", str(tmp_path), "--out", str(tmp_path / "r"), "--quiet"]) == 2
        assert "not valid JSON" in _one_error_line(capsys)
        (tmp_path / "manifest.json").write_text(json.dumps({"format": "something-else"}))
        assert evaluate.main(["--dataset", str(tmp_path), "--out", str(tmp_path / "r"), "--quiet"]) == 2
        assert "manifest" in _one_error_line(capsys)

    def test_unknown_method(self, dataset, tmp_path, capsys):
        code = evaluate.main(["--dataset", dataset, "--out", str(tmp_path), "--methods", "translation-filter",
                              "warp-drive", "--quiet"])
        assert code == 2
        line = _one_error_line(capsys)
        assert "unknown method 'warp-drive'" in line and "translation-filter" in line

    @pytest.mark.parametrize("flag, value", [("--threads", "0"), ("--max-videos", "0")])
    def test_bad_numbers(self, dataset, tmp_path, capsys, flag, value):
        assert evaluate.main(["--dataset", dataset, "--out", str(tmp_path), flag, value, "--quiet"]) == 2
        assert flag in _one_error_line(capsys)

    def test_out_is_a_file(self, dataset, tmp_path, capsys):
        (tmp_path / "f").write_text("")
        assert evaluate.main(["--dataset", dataset, "--out", str(tmp_path / "f"), "--quiet"]) == 2
        assert "not a folder" in _one_error_line(capsys)


class TestCommandLine:
    def test_round_trip(self):
        parser = argparse.ArgumentParser()
        evaluate.add_arguments(parser)
        args = parser.parse_args(["--dataset", "my data", "--out", "r", "--methods", "all", "--no-peers",
                                  "--max-videos", "2", "--in-process"])
        text = evaluate.command_line(args)
        assert text.startswith("python -m stn_stab evaluate ") and "'my data'" in text
        again = parser.parse_args(shlex.split(text)[4:])
        assert vars(again) == vars(args)

    def test_defaults(self):
        parser = argparse.ArgumentParser()
        evaluate.add_arguments(parser)
        args = parser.parse_args(["--dataset", "d", "--out", "r"])
        assert args.peers is True and args.threads == 1 and args.methods == list(evaluate.DEFAULT_METHODS)


class TestRun:
    def test_tiny_run(self, dataset, tmp_path, capsys, monkeypatch):
        from stn_stab.evaluation import runner

        monkeypatch.setattr(runner, "find_vmaf_ffmpeg", lambda: None)  # VMAF has its own tests; keep this fast
        out = str(tmp_path / "report")
        code = evaluate.main(["--dataset", dataset, "--out", out, "--methods", "translation-ewma", "--no-peers",
                              "--in-process"])
        assert code == 0
        captured = capsys.readouterr()
        assert captured.out.strip().startswith(f"{out}: 1 clip(s) x 3 method(s)")
        results = json.loads(open(os.path.join(out, "results.json")).read())
        assert results["command"].startswith("python -m stn_stab evaluate --dataset")
        assert "--no-peers" in results["command"] and results["settings"]["peers"] is False
        assert list(results["methods"]) == ["input", "oracle", "translation-ewma"]
        assert results["command"] in open(os.path.join(out, "report.md")).read()
