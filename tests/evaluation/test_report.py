import json
import os
import statistics

import pytest

from stn_stab.evaluation.report import format_number, render_markdown, summarize, write_charts, write_report
from stn_stab.evaluation.scoring import METRICS


def _results(vmaf="unavailable: no libvmaf"):
    """A hand-made results dict: two clips, a reference row, one of ours (failed on clip 2), a peer."""
    def record(kind, ssim, mse, wall=None, status="ok"):
        rec = {"kind": kind, "status": status}
        if status == "ok":
            rec["metrics"] = {key: None for key in METRICS}
            rec["metrics"].update(ssim=ssim, mse=mse, final_resolution=100)
        else:
            rec["error"] = "boom"
        if wall is not None:
            rec.update(wall_s=wall, fps=10 / wall, peak_rss_mb=None)
        return rec

    videos = [
        {"id": "00000", "motion_error": {"corner_px": 0.5, "corner_px_median": 0.4, "corner_px_max": 0.9,
                                         "param_mse": 1e-6, "num_valid": 9, "num_skipped": 0},
         "methods": {"input": record("reference", 0.5, 0.02), "ours-a": record("ours", 0.8, 0.01, 2.0),
                     "peer-b": record("peer", 0.6, 0.03, 0.5)}},
        {"id": "00001", "motion_error": None,
         "methods": {"input": record("reference", 0.7, 0.04), "ours-a": record("ours", 0, 0, 1.0, "failed"),
                     "peer-b": record("peer", 0.9, 0.01, 0.25)}},
    ]
    results = {
        "command": "python -m stn_stab evaluate --dataset D --out R",
        "dataset": {"directory": "/d", "num_evaluated": 2, "num_videos": 2, "seed": 0},
        "settings": {"encode": "libx264", "crop_ratio": 0.1, "threads": 1, "in_process": False},
        "versions": {"stn_stab": "0"}, "vmaf": vmaf, "skipped": {"vid.stab": "no filter"},
        "methods": {"input": {"kind": "reference", "description": ""}, "ours-a": {"kind": "ours", "description": ""},
                    "peer-b": {"kind": "peer", "description": ""}},
        "videos": videos,
    }
    results["summary"] = summarize(results)
    return results


class TestSummarize:
    def test_mean_std_count(self):
        summary = _results()["summary"]
        ssim = summary["methods"]["peer-b"]["ssim"]
        assert ssim["mean"] == pytest.approx(0.75) and ssim["n"] == 2
        assert ssim["std"] == pytest.approx(statistics.stdev([0.6, 0.9]))
        # a failed run is left out, and n = 1 has no standard deviation
        ours = summary["methods"]["ours-a"]["ssim"]
        assert ours == {"mean": 0.8, "std": None, "n": 1}
        assert summary["methods"]["ours-a"]["wall_s"]["mean"] == 2.0
        # None values (vmaf unavailable) give no mean
        assert summary["methods"]["input"]["vmaf"] == {"mean": None, "std": None, "n": 0}
        # motion error over the clips where it is known
        assert summary["motion_error"]["corner_px"]["n"] == 1


class TestFormatNumber:
    @pytest.mark.parametrize("value, text", [(None, "-"), (float("nan"), "-"), (0.0, "0"), (12345.6, "12346"),
                                             (123.45, "123.5"), (1.23456, "1.235"), (0.012345, "0.0123"),
                                             (1.5e-5, "1.50e-05")])
    def test_cells(self, value, text):
        assert format_number(value) == text


class TestRenderMarkdown:
    def test_rows_and_cells(self):
        text = render_markdown(_results())
        assert "python -m stn_stab evaluate --dataset D --out R" in text
        lines = text.splitlines()
        header = next(i for i, line in enumerate(lines) if line.startswith("| method | MSE"))
        column = [c.strip() for c in lines[header].split("|")].index("SSIM ↑")
        peer_row = next(line for line in lines[header:] if line.startswith("| peer-b (ffmpeg) |"))
        assert [c.strip() for c in peer_row.split("|")][column] == "0.7500 ± 0.2121"
        ours_row = next(line for line in lines[header:] if line.startswith("| ours-a |"))
        assert [c.strip() for c in ours_row.split("|")][column] == "0.8000"  # n = 1: no ± part
        table_rows = [line for line in text.splitlines() if line.startswith("| input (reference) |")]
        assert len(table_rows) >= 3  # full reference, stability, per-clip SSIM
        assert "unavailable" in table_rows[0]  # the VMAF cell, not 0
        assert "vid.stab skipped: no filter" in text
        assert "- 00001 ours-a: boom" in text
        assert "| 00001 | n/a | n/a | n/a | n/a |" in text

    def test_vmaf_available_but_missing_is_na(self):
        text = render_markdown(_results(vmaf="available"))
        row = next(line for line in text.splitlines() if line.startswith("| input (reference) |"))
        assert "unavailable" not in row and row.rstrip().endswith("| n/a |")


class TestWriteReport:
    def test_files(self, tmp_path):
        results = _results()
        paths = write_report(results, str(tmp_path))
        assert json.loads(open(paths["results"]).read()) == results
        assert open(paths["report"]).read().startswith("# Stabilisation evaluation")
        charts = {os.path.basename(p) for p in paths["charts"]}
        assert {"ssim.png", "mse.png", "fps.png"} <= charts and "vmaf.png" not in charts
        for path in paths["charts"]:
            with open(path, "rb") as fh:
                assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
        leftovers = [n for n in os.listdir(str(tmp_path)) + os.listdir(str(tmp_path / "charts")) if ".tmp-" in n]
        assert leftovers == []

    def test_nan_is_rejected(self, tmp_path):
        results = _results()
        results["elapsed_s"] = float("nan")
        with pytest.raises(ValueError):
            write_report(results, str(tmp_path))
        assert not os.path.exists(tmp_path / "results.json")

    def test_charts_only_for_metrics_with_values(self, tmp_path):
        written = write_charts(_results(), str(tmp_path))
        assert len(written) == len([k for k in METRICS if k not in ("vmaf", "dx", "dy", "res_prev", "stab",
                                                                    "cropping_ratio", "distortion", "stability",
                                                                    "stability_mean", "itf")]) + 1


class TestScoringSettingsLine:
    def test_working_resolution_and_jobs_are_stated(self):
        results = _results()
        results["summary"] = summarize(results)
        assert "working resolution" not in render_markdown(results)  # older results: no line
        results["settings"].update(working_size=640, jobs=3)
        text = render_markdown(results)
        assert "at most 640 px on the long side, reported in full-frame units" in text
        assert "3 runs in parallel" in text
        results["settings"].update(working_size=None, jobs=1)
        text = render_markdown(results)
        assert "at full resolution" in text and "in parallel" not in text
