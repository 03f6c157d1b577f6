"""The filter-selection report: per-video rankings, win counts, automatic vs fixed vs oracle; JSON, Markdown, PNG.

``results.json`` holds everything (every candidate's D_f(x), D_f(y), En_low, SSIM and Stab, so Stab can be
recomputed for another ``alpha``); ``report.md`` the tables; ``wins.png`` the win chart. Each file is written
to a temporary name and renamed into place (:class:`~stn_stab.io.AtomicOutputFile`).
"""

import json
import math
import os
from typing import Dict, List, Optional, Sequence

from stn_stab.io import AtomicOutputFile
from stn_stab.selection.auto_select import NoReferenceScore, pick_from_scores, score_without_ground_truth
from stn_stab.selection.candidates import candidate_label, fixed_default, table_7_1_candidates
from stn_stab.selection.chart import write_win_chart
from stn_stab.selection.ranking import WinCounts, rank_results, split_by_system
from stn_stab.selection.sweep import VideoSweep

REPORT_FORMAT = "stn_stab-filter-selection"
REPORT_VERSION = 1
RESULTS_NAME, MARKDOWN_NAME, CHART_NAME = "results.json", "report.md", "wins.png"
#: Stab differences up to this are ties (auto and default often pick the same candidate: exactly equal)
TIE_TOLERANCE: float = 1e-6


def _number(value: float) -> Optional[float]:
    return round(float(value), 8) if math.isfinite(value) else None


def _entry(result, stab: float) -> dict:
    return {"filter": result.filter_name, "level": result.level, "label": candidate_label(result.filter_name,
                                                                                          result.level),
            "stab": _number(stab), "dx": _number(result.dx), "dy": _number(result.dy),
            "en_low": _number(result.en_low), "ssim": _number(result.ssim), "border_px": _number(result.border_px),
            "skipped_frames": result.skipped_frames}


def _score_entry(score: NoReferenceScore) -> dict:
    return {"label": candidate_label(score.filter_name, score.level), "predicted_stab": _number(score.score),
            "predicted_dx": _number(score.predicted_dx), "predicted_dy": _number(score.predicted_dy),
            "en_low": _number(score.en_low), "border_px": _number(score.border_px),
            "noise_gain": _number(score.noise_gain), "feasible": score.feasible}


def summarize_video(video_id: str, category: str, sweep: VideoSweep, alpha: float, top_k: int = 3,
                    crop_ratio: float = 0.1) -> dict:
    """One video's section of ``results.json``: per system the Stab ranking, the oracle (best), the fixed
    default (Tables 7.2 / 7.3) and the ground-truth-free automatic choice, each with its Stab and SSIM."""
    systems = {}
    for system, results in split_by_system(sweep.results).items():
        ranked = rank_results(results, alpha)
        ranking = [_entry(r, s) for r, s in ranked]
        rank_of = {e["label"]: i + 1 for i, e in enumerate(ranking)}
        scores = score_without_ground_truth(sweep.prev_homo_cur, system, sweep.height, sweep.width, sweep.fps,
                                            crop_ratio, alpha=alpha)
        auto = pick_from_scores(scores)
        default = fixed_default(system)
        picks = {}
        for name, (filter_name, level) in (("oracle", (ranked[0][0].filter_name, ranked[0][0].level)),
                                           ("default", (default.filter_name, default.level)),
                                           ("auto", (auto.filter_name, auto.level))):
            rank = rank_of[candidate_label(filter_name, level)]
            picks[name] = dict(ranking[rank - 1], rank=rank)
        picks["auto"]["predicted_stab"] = _number(auto.score)
        systems[system] = {"ranking": ranking, "best": ranking[0]["label"],
                           "top_k": [e["label"] for e in ranking[:top_k]], **picks,
                           "auto_scores": [_score_entry(s) for s in scores]}
    return {"id": video_id, "category": category, "num_frames": int(sweep.prev_homo_cur.shape[0] + 1),
            "width": sweep.width, "height": sweep.height, "fps": sweep.fps,
            "estimate_seconds": round(sweep.estimate_seconds, 3), "sweep_seconds": round(sweep.sweep_seconds, 3),
            "systems": systems}


def _mean(values: Sequence[Optional[float]]) -> Optional[float]:
    finite = [v for v in values if v is not None]
    return _number(sum(finite) / len(finite)) if finite else None


def compare_choices(videos: Sequence[dict], system: str, challenger: str = "auto", baseline: str = "default") -> dict:
    """How often ``challenger`` has a lower (better) Stab than ``baseline``, ties within :data:`TIE_TOLERANCE`,
    and the mean Stab / SSIM / rank of the oracle, default and auto choices."""
    beats = ties = loses = 0
    for video in videos:
        section = video["systems"].get(system)
        if section is None:
            continue
        a, b = section[challenger]["stab"], section[baseline]["stab"]
        a = math.inf if a is None else a
        b = math.inf if b is None else b
        if abs(a - b) <= TIE_TOLERANCE or a == b:
            ties += 1
        elif a < b:
            beats += 1
        else:
            loses += 1
    sections = [v["systems"][system] for v in videos if system in v["systems"]]
    means = {key: {name: _mean([s[name][key] for s in sections]) for name in ("oracle", "default", "auto")}
             for key in ("stab", "ssim", "rank")}
    return {"challenger": challenger, "baseline": baseline, "beats": beats, "ties": ties, "loses": loses,
            "num_videos": len(sections), "auto_is_oracle": sum(1 for s in sections if s["auto"]["rank"] == 1),
            "default_is_oracle": sum(1 for s in sections if s["default"]["rank"] == 1),
            "mean_stab": means["stab"], "mean_ssim": means["ssim"], "mean_rank": means["rank"]}


def summarize_dataset(videos: Sequence[dict], systems: Sequence[str], alpha: float, top_k: int,
                      settings: Optional[dict] = None) -> dict:
    """The whole ``results.json``: settings, videos, win counts (best and top-k) and auto vs default."""
    wins, comparison = {}, {}
    for system in systems:
        best, top = WinCounts(1), WinCounts(top_k)
        for video in videos:
            section = video["systems"].get(system)
            if section is None:
                continue
            # WinCounts counts (result, stab) pairs; rebuild light ones from the stored ranking
            ranked = [(_Ranked(e["filter"], e["level"]), math.inf if e["stab"] is None else e["stab"])
                      for e in section["ranking"]]
            best.add(ranked)
            top.add(ranked)
        wins[system] = {"best": best.as_dict(), "top_k": top.as_dict()}
        comparison[system] = {"auto_vs_default": compare_choices(videos, system, "auto", "default"),
                              "auto_vs_oracle": compare_choices(videos, system, "auto", "oracle")}
    return {"format": REPORT_FORMAT, "version": REPORT_VERSION, "settings": dict(settings or {}), "alpha": alpha,
            "top_k": top_k, "systems": list(systems), "num_videos": len(videos), "wins": wins,
            "comparison": comparison, "videos": list(videos)}


class _Ranked:
    """The two fields of a result that :class:`WinCounts` reads."""

    def __init__(self, filter_name: str, level: float) -> None:
        self.filter_name = filter_name
        self.level = level


def _fmt(value: Optional[float], digits: int = 4) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


def markdown_report(summary: dict) -> str:
    """``report.md``: win tables, auto vs default vs oracle, the per-video best and the Stab table."""
    lines: List[str] = ["# Filter selection (thesis Sec. 7.2, Table 7.1)", ""]
    settings = summary.get("settings", {})
    lines += [f"Dataset: `{settings.get('dataset', '?')}`, {summary['num_videos']} video(s); Stab = D_f(x) + D_f(y) + "
              f"alpha / En_low with alpha = {summary['alpha']:g}; motion: {settings.get('motion', 'estimated')}.", ""]
    for system in summary["systems"]:
        wins = summary["wins"][system]
        lines += [f"## {system}", "", f"Wins (best by Stab per video) and top-{summary['top_k']} appearances:", "",
                  "| filter-level | wins | top-k |", "|---|---:|---:|"]
        for label in sorted(set(wins["best"]["by_level"]) | set(wins["top_k"]["by_level"]),
                            key=lambda lab: (-wins["best"]["by_level"].get(lab, 0), -wins["top_k"]["by_level"][lab])):
            lines.append(f"| {label} | {wins['best']['by_level'].get(label, 0)} | {wins['top_k']['by_level'][label]} |")
        lines += ["", "| filter | wins | top-k |", "|---|---:|---:|"]
        for name, count in wins["top_k"]["by_filter"].items():
            lines.append(f"| {name} | {wins['best']['by_filter'].get(name, 0)} | {count} |")
        comp = summary["comparison"][system]["auto_vs_default"]
        lines += ["", f"Automatic choice (no ground truth) vs the fixed default: beats {comp['beats']}, ties "
                  f"{comp['ties']}, loses {comp['loses']} of {comp['num_videos']}; it is the oracle's choice in "
                  f"{comp['auto_is_oracle']} (the default: {comp['default_is_oracle']}).", "",
                  "| choice | mean Stab | mean SSIM | mean rank (1-20) |", "|---|---:|---:|---:|"]
        for name in ("oracle", "default", "auto"):
            lines.append(f"| {name} | {_fmt(comp['mean_stab'][name])} | {_fmt(comp['mean_ssim'][name])} | "
                         f"{_fmt(comp['mean_rank'][name], 2)} |")
        lines += ["", "| video | category | best (Stab) | default (Stab, rank) | auto (Stab, rank) | top-k |",
                  "|---|---|---|---|---|---|"]
        for video in summary["videos"]:
            s = video["systems"].get(system)
            if s is None:
                continue
            lines.append(f"| {video['id']} | {video['category']} "
                         f"| {s['oracle']['label']} ({_fmt(s['oracle']['stab'])}) "
                         f"| {s['default']['label']} ({_fmt(s['default']['stab'])}, {s['default']['rank']}) "
                         f"| {s['auto']['label']} ({_fmt(s['auto']['stab'])}, {s['auto']['rank']}) "
                         f"| {', '.join(s['top_k'])} |")
        swept = {e["label"] for v in summary["videos"] for e in v["systems"].get(system, {}).get("ranking", [])}
        labels = [c.label for c in table_7_1_candidates() if c.label in swept]
        lines += ["", "Stab per video and filter-level (lower is better):", "",
                  "| filter-level | " + " | ".join(v["id"] for v in summary["videos"]) + " |",
                  "|---|" + "---:|" * len(summary["videos"])]
        for label in labels:
            cells = []
            for video in summary["videos"]:
                stab = {e["label"]: e["stab"] for e in video["systems"][system]["ranking"]}.get(label)
                cells.append(_fmt(stab))
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines) + "\n"


def write_report(out_dir: str, summary: dict) -> Dict[str, str]:
    """Write ``results.json``, ``report.md`` and ``wins.png`` into ``out_dir`` (created if missing), atomically.

    Returns:
        ``{"results": path, "markdown": path, "chart": path}``.
    """
    os.makedirs(out_dir, exist_ok=True)
    paths = {"results": os.path.join(out_dir, RESULTS_NAME), "markdown": os.path.join(out_dir, MARKDOWN_NAME),
             "chart": os.path.join(out_dir, CHART_NAME)}
    files = {key: AtomicOutputFile(path) for key, path in paths.items()}
    try:
        with open(files["results"].temp_path, "w") as fh:
            json.dump(summary, fh, indent=1, allow_nan=False)
        with open(files["markdown"].temp_path, "w") as fh:
            fh.write(markdown_report(summary))
        write_win_chart(files["chart"].temp_path,
                        {system: summary["wins"][system]["top_k"]["by_level"] for system in summary["systems"]},
                        title=f"Filter-levels among the best {summary['top_k']} by Stab, {summary['num_videos']} "
                              "video(s)")
        for out in files.values():
            out.commit()
    finally:
        for out in files.values():
            out.discard()
    return paths
