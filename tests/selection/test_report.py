import json
import math

import torch

from stn_stab.selection.candidates import CandidateResult, table_7_1_candidates
from stn_stab.selection.chart import ring_segments
from stn_stab.selection.report import compare_choices, markdown_report, summarize_dataset, summarize_video, write_report
from stn_stab.selection.sweep import VideoSweep

SYSTEMS = ("translation-filter", "homography-filter")


def _sweep(winner: str, seed: int) -> VideoSweep:
    gen = torch.Generator().manual_seed(seed)
    prev = torch.eye(3, dtype=torch.float64).repeat(29, 1, 1)
    prev[:, 0, 2] = torch.randn(29, generator=gen, dtype=torch.float64)
    results = []
    for system in SYSTEMS:
        for i, cand in enumerate(table_7_1_candidates()):
            dx = 0.001 if cand.label == winner else 0.01 + 0.001 * i
            results.append(CandidateResult(system, cand.filter_name, cand.level, dx, 0.01, 1.0, 0.9, 0.0, 0))
    return VideoSweep(results, prev, 72, 96, 30.0, 0.5, 2.0)


class TestReport:
    def test_summary_and_files(self, tmp_path):
        videos = [summarize_video(f"0000{i}", "procedural-pan", _sweep(w, i), alpha=0.01, top_k=3)
                  for i, w in enumerate(["butterworth 70", "kalman 50", "butterworth 70"])]
        assert videos[0]["systems"]["translation-filter"]["oracle"]["label"] == "butterworth 70"
        assert videos[0]["systems"]["translation-filter"]["default"]["rank"] == 1
        assert videos[1]["systems"]["homography-filter"]["default"]["label"] == "butterworth 60"
        summary = summarize_dataset(videos, SYSTEMS, 0.01, 3, {"dataset": "x"})
        wins = summary["wins"]["translation-filter"]["best"]
        assert sum(wins["by_level"].values()) == 3 == wins["num_videos"]
        assert wins["by_level"] == {"butterworth 70": 2, "kalman 50": 1}
        assert sum(summary["wins"]["translation-filter"]["top_k"]["by_level"].values()) == 9
        comp = summary["comparison"]["translation-filter"]["auto_vs_default"]
        assert comp["beats"] + comp["ties"] + comp["loses"] == 3
        assert summary["comparison"]["translation-filter"]["auto_vs_oracle"]["beats"] == 0
        paths = write_report(str(tmp_path / "rep"), summary)
        loaded = json.loads(open(paths["results"]).read())
        assert loaded["num_videos"] == 3 and loaded["wins"] == summary["wins"]
        assert "butterworth 70 | 2 |" in open(paths["markdown"]).read()
        assert open(paths["chart"], "rb").read(8) == b"\x89PNG\r\n\x1a\n"
        assert sorted(p.name for p in (tmp_path / "rep").iterdir()) == ["report.md", "results.json", "wins.png"]

    def test_markdown_without_numbers(self):
        videos = [summarize_video("00000", "real", _sweep("fft 40", 0), alpha=0.01)]
        text = markdown_report(summarize_dataset(videos, SYSTEMS, 0.01, 3))
        assert "fft 40" in text and "## homography-filter" in text

    def test_ties(self):
        section = {"oracle": {"stab": 0.01, "ssim": 0.9, "rank": 1}, "default": {"stab": 0.02, "ssim": 0.8, "rank": 5},
                   "auto": {"stab": 0.02, "ssim": 0.8, "rank": 5}}
        comp = compare_choices([{"systems": {"translation-filter": section}}], "translation-filter")
        assert (comp["beats"], comp["ties"], comp["loses"]) == (0, 1, 0)
        assert math.isclose(comp["mean_stab"]["oracle"], 0.01)


class TestRingSegments:
    def test_order_and_totals(self):
        inner, outer = ring_segments({"kalman 50": 2, "butterworth 70": 3, "butterworth 60": 1})
        assert inner == [("butterworth", 4), ("kalman", 2)]
        assert [label for _, label, _ in outer] == ["butterworth 60", "butterworth 70", "kalman 50"]
