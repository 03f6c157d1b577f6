import json
import os

import pytest

from stn_stab.evaluation import runner
from stn_stab.evaluation.external import find_ffmpeg, peer_availability
from stn_stab.evaluation.runner import (
    DEFAULT_METHODS,
    RESULTS_FORMAT,
    EvaluationSettings,
    evaluate_dataset,
    resolve_methods,
)
from stn_stab.evaluation.scoring import METRICS
from stn_stab.systems import DEFAULT_METHOD, METHODS

NUM_CLIPS = 2  # tests/evaluation/conftest.py

AVAILABLE_PEERS = [name for name, reason in peer_availability(find_ffmpeg()).items() if reason is None]


class TestResolveMethods:
    def test_all_default_and_unknown(self):
        assert resolve_methods(["all"]) == list(METHODS)
        assert resolve_methods(["homography-ma", "homography-ma"]) == ["homography-ma"]
        assert DEFAULT_METHODS[0] == DEFAULT_METHOD and set(DEFAULT_METHODS) <= set(METHODS)
        with pytest.raises(ValueError, match="unknown method 'nope'"):
            resolve_methods(["translation-filter", "nope"])


class TestEvaluateDataset:
    def test_results_structure(self, evaluation):
        results, out, _ = evaluation
        on_disk = json.loads(open(os.path.join(out, "results.json")).read())
        assert on_disk == results
        assert results["format"] == RESULTS_FORMAT and results["command"].startswith("python -m stn_stab")
        assert results["dataset"]["num_evaluated"] == NUM_CLIPS and results["dataset"]["seed"] == 3
        assert list(results["methods"]) == ["input", "oracle", "translation-filter", *AVAILABLE_PEERS]
        assert len(results["videos"]) == NUM_CLIPS
        for video in results["videos"]:
            assert video["motion_error"]["corner_px"] < 2.0
            for record in video["methods"].values():
                assert record["status"] == "ok", record.get("error")
                assert set(METRICS) <= set(record["metrics"])
                if record["kind"] != "reference":
                    assert record["wall_s"] > 0 and record["fps"] > 0
        assert sorted(os.listdir(out)) == [".clip-cache", "charts", "report.md", "results.json"]  # scratch removed

    def test_oracle_beats_input(self, evaluation):
        results, _, _ = evaluation
        for video in results["videos"]:
            oracle, unstable = video["methods"]["oracle"]["metrics"], video["methods"]["input"]["metrics"]
            assert oracle["ssim"] > unstable["ssim"] + 0.02
            assert oracle["mse"] < unstable["mse"]
            # the oracle is cropped like our CLI: both have the same final resolution, below the input's
            ours = video["methods"]["translation-filter"]["metrics"]
            assert oracle["final_resolution"] == ours["final_resolution"] < unstable["final_resolution"]

    def test_report_and_charts(self, evaluation):
        results, out, _ = evaluation
        text = open(os.path.join(out, "report.md")).read()
        header = next(line for line in text.splitlines() if line.startswith("| method | MSE"))
        start = text.index(header)
        table = text[start:text.index("\n\n", start)].splitlines()[2:]
        assert [row.split("|")[1].strip().split(" ")[0] for row in table] == list(results["methods"])
        assert all("±" in row for row in table)
        assert results["command"] in text
        assert os.path.isfile(os.path.join(out, "charts", "ssim.png"))

    def test_vmaf_is_null_when_unavailable(self, tiny_dataset, tmp_path, monkeypatch):
        monkeypatch.setattr(runner, "find_vmaf_ffmpeg", lambda: None)
        notes = []
        settings = EvaluationSettings(dataset=tiny_dataset, out=str(tmp_path / "r"), methods=["translation-ewma"],
                                      peers=False, max_videos=1, in_process=True, quiet=True)
        results = evaluate_dataset(settings, on_message=notes.append)
        assert results["vmaf"].startswith("unavailable")
        assert any("VMAF unavailable" in note for note in notes)
        assert list(results["methods"]) == ["input", "oracle", "translation-ewma"]
        assert len(results["videos"]) == 1
        for record in results["videos"][0]["methods"].values():
            assert record["metrics"]["vmaf"] is None
        text = open(tmp_path / "r" / "report.md").read()
        row = next(line for line in text.splitlines() if line.startswith("| translation-ewma |"))
        assert row.rstrip().endswith("| unavailable |")
        assert results["command"] is None and "Made by" not in text

    def test_a_failing_method_is_recorded(self, tiny_dataset, tmp_path, monkeypatch):
        monkeypatch.setattr(runner, "find_vmaf_ffmpeg", lambda: None)

        def broken(*args, **kwargs):
            return runner.ProcessStats(0.1, float("nan"), 1, "stn-stab: internal error: boom\n")

        monkeypatch.setattr(runner, "run_ours", broken)
        settings = EvaluationSettings(dataset=tiny_dataset, out=str(tmp_path), methods=["translation-ewma"],
                                      peers=False, max_videos=1, quiet=True)
        results = evaluate_dataset(settings, on_message=lambda _: None)
        record = results["videos"][0]["methods"]["translation-ewma"]
        assert record["status"] == "failed" and record["error"] == "stn-stab: internal error: boom"
        assert "metrics" not in record
        assert results["summary"]["methods"]["translation-ewma"]["ssim"]["n"] == 0
        assert "- 00000 translation-ewma: stn-stab: internal error: boom" in open(tmp_path / "report.md").read()

    def test_bad_settings(self, tiny_dataset, tmp_path):
        with pytest.raises(ValueError, match="threads"):
            evaluate_dataset(EvaluationSettings(tiny_dataset, str(tmp_path), threads=0))
        with pytest.raises(ValueError, match="max-videos"):
            evaluate_dataset(EvaluationSettings(tiny_dataset, str(tmp_path), max_videos=0))
        with pytest.raises(FileNotFoundError):
            evaluate_dataset(EvaluationSettings(str(tmp_path / "none"), str(tmp_path)))
        (tmp_path / "file").write_text("x")
        with pytest.raises(ValueError, match="not a folder"):
            evaluate_dataset(EvaluationSettings(tiny_dataset, str(tmp_path / "file")))


def _metrics(results):
    return {(video["id"], name): record.get("metrics") for video in results["videos"]
            for name, record in video["methods"].items()}


class TestOncePerClipAndJobs:
    def test_clip_reference_computed_once_per_clip_and_cached(self, tiny_dataset, tmp_path, monkeypatch):
        from stn_stab.evaluation import clip_reference

        calls = []
        compute = clip_reference.compute_clip_reference
        monkeypatch.setattr(clip_reference, "compute_clip_reference",
                            lambda *args, **kwargs: (calls.append(args[0]), compute(*args, **kwargs))[1])
        settings = EvaluationSettings(dataset=tiny_dataset, out=str(tmp_path / "r"), methods=["translation-ewma"],
                                      peers=False, in_process=True, quiet=True)
        first = evaluate_dataset(settings)
        # 2 clips x 3 rows (input, oracle, translation-ewma) scored, the reference computed once per clip
        assert len(calls) == NUM_CLIPS and len(set(calls)) == NUM_CLIPS
        again = evaluate_dataset(settings)
        assert len(calls) == NUM_CLIPS  # the second evaluation reads the cache
        assert _metrics(again) == _metrics(first)

    def test_jobs_give_the_same_scores(self, tiny_dataset, tmp_path):
        common = dict(dataset=tiny_dataset, methods=["translation-ewma"], peers=False, in_process=True, quiet=True,
                      max_videos=1)
        serial = evaluate_dataset(EvaluationSettings(out=str(tmp_path / "one"), **common))
        parallel = evaluate_dataset(EvaluationSettings(out=str(tmp_path / "two"), jobs=2, **common))
        assert list(parallel["methods"]) == list(serial["methods"])
        assert parallel["settings"]["jobs"] == 2
        assert _metrics(parallel) == _metrics(serial)
        assert parallel["videos"][0]["motion_error"] == serial["videos"][0]["motion_error"]

    def test_bad_jobs(self, tiny_dataset, tmp_path):
        with pytest.raises(ValueError, match="--jobs"):
            evaluate_dataset(EvaluationSettings(dataset=tiny_dataset, out=str(tmp_path), jobs=0, quiet=True))
