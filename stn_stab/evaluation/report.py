"""The evaluation report: per-method summary statistics, ``report.md`` tables and ``charts/*.png`` bar charts.

Everything here reads only the results dict (the content of ``results.json``), so a report can be rebuilt
from a saved ``results.json`` (:func:`write_report`). Means and standard deviations are over the clips where
the method ran and the metric could be computed (``n`` of them); the standard deviation is the sample one
(``ddof = 1``) and is left out when ``n = 1``.
"""

import math
import os
import statistics
from typing import Any, Dict, List, Optional, Sequence

from stn_stab.evaluation.scoring import METRICS
from stn_stab.io import AtomicOutputFile
from stn_stab.io.atomic import write_json_atomically

__all__ = ["MOTION_KEYS", "TIMING", "format_number", "render_markdown", "summarize", "write_charts", "write_json",
           "write_report"]

#: run measurements summarised next to the metrics: key -> (label, better)
TIMING: Dict[str, Any] = {"wall_s": ("wall (s)", "lower"), "fps": ("fps", "higher"),
                          "peak_rss_mb": ("peak RSS (MB)", "lower")}
#: the report's metric tables: title -> metric keys
TABLES: Dict[str, Sequence[str]] = {
    "Full reference (against GT.mp4)": ("mse", "ssim", "dx", "dy", "res_prev", "final_resolution", "vmaf"),
    "Stability and geometry": ("stab", "stability", "stability_mean", "itf", "cropping_ratio", "distortion"),
}
#: the motion-estimation error columns (stn_stab.metrics.functional.motion_parameter_error)
MOTION_KEYS: Dict[str, str] = {"corner_px": "corner error, mean (px)", "corner_px_median": "median (px)",
                               "corner_px_max": "max (px)", "param_mse": "8-parameter MSE"}


def _stats(values: List[float]) -> Dict[str, Any]:
    if not values:
        return {"mean": None, "std": None, "n": 0}
    std = statistics.stdev(values) if len(values) > 1 else None
    return {"mean": statistics.fmean(values), "std": std, "n": len(values)}


def summarize(results: Dict[str, Any]) -> Dict[str, Any]:
    """Mean, sample standard deviation and count over the clips of every metric and timing, per method.

    Returns:
        ``{"methods": {method: {key: {"mean", "std", "n"}}}, "motion_error": {key: {...}}}``; ``mean`` is None
        where no clip gave a value.
    """
    per_method: Dict[str, Dict[str, Any]] = {}
    for method in results["methods"]:
        columns: Dict[str, List[float]] = {key: [] for key in [*METRICS, *TIMING]}
        for video in results["videos"]:
            record = video["methods"].get(method, {})
            if record.get("status") != "ok":
                continue
            for key in METRICS:
                value = record.get("metrics", {}).get(key)
                if value is not None:
                    columns[key].append(float(value))
            for key in TIMING:
                if record.get(key) is not None:
                    columns[key].append(float(record[key]))
        per_method[method] = {key: _stats(values) for key, values in columns.items()}
    motion: Dict[str, List[float]] = {}
    for video in results["videos"]:
        for key, value in (video.get("motion_error") or {}).items():
            if key in MOTION_KEYS and value is not None and math.isfinite(value):
                motion.setdefault(key, []).append(float(value))
    return {"methods": per_method, "motion_error": {key: _stats(values) for key, values in motion.items()}}


def format_number(value: Optional[float]) -> str:
    """A table cell: about 4 significant digits, no exponent for ordinary values, ``-`` for None."""
    if value is None or not math.isfinite(value):
        return "-"
    size = abs(value)
    if size == 0.0:
        return "0"
    if size >= 1000.0:
        return f"{value:.0f}"
    if size >= 100.0:
        return f"{value:.1f}"
    if size >= 1.0:
        return f"{value:.3f}"
    if size >= 1e-3:
        return f"{value:.4f}"
    return f"{value:.2e}"


def _cell(stats: Dict[str, Any], unavailable: bool = False) -> str:
    if stats["mean"] is None:
        return "unavailable" if unavailable else "n/a"
    text = format_number(stats["mean"])
    return text if stats["std"] is None else f"{text} ± {format_number(stats['std'])}"


def _label(method: str, info: Dict[str, str]) -> str:
    suffix = {"reference": " (reference)", "peer": " (ffmpeg)"}.get(info["kind"], "")
    return f"{method}{suffix}"


def _arrow(better: str) -> str:
    return {"higher": " ↑", "lower": " ↓"}.get(better, "")


def _table(headers: Sequence[str], rows: Sequence[Sequence[str]]) -> List[str]:
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join([":---"] + ["---:"] * (len(headers) - 1)) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


def _per_clip_table(results: Dict[str, Any], key: str, methods: Sequence[str]) -> List[str]:
    """A method x clip table of one metric (or of a run measurement such as ``wall_s``)."""
    videos = results["videos"]
    rows = []
    for method in methods:
        row = [_label(method, results["methods"][method])]
        for video in videos:
            record = video["methods"].get(method, {})
            source = record if key in TIMING else record.get("metrics", {})
            value = source.get(key) if record.get("status") == "ok" else None
            row.append("failed" if record.get("status") == "failed" else format_number(value))
        rows.append(row)
    return _table(["method"] + [v["id"] for v in videos], rows)


def render_markdown(results: Dict[str, Any]) -> str:
    """The text of ``report.md`` for a results dict (with its ``summary``)."""
    summary = results["summary"]
    methods = results["methods"]
    videos = results["videos"]
    dataset = results["dataset"]
    settings = results["settings"]
    versions = results["versions"]
    vmaf_unavailable = not str(results.get("vmaf", "")).startswith("available")
    lines = ["# Stabilisation evaluation", ""]
    if results.get("command"):
        lines += ["Made by (rerun it to reproduce every number):", "", "```", results["command"], "```", ""]
    lines += [
        f"Dataset `{dataset['directory']}`: {dataset['num_evaluated']} of {dataset['num_videos']} clips "
        f"(seed {dataset.get('seed')}). Every output, ours, the peers' and the oracle's, is encoded the same way "
        f"({settings['encode']}); our systems run with the CLI defaults (border crop {settings['crop_ratio']:g}), "
        f"the FFmpeg peers with theirs. {settings['threads']} thread(s) per system. Versions: "
        + ", ".join(f"{k} {v}" for k, v in versions.items() if k != "platform") + ".",
        "",
        "Cells are the mean ± sample standard deviation over the clips (see docs/evaluate.md for the columns, "
        "docs/evaluation.md for the definitions). Full-reference metrics compare the output with the centre of "
        "GT.mp4 cropped to the output's size. ↑ higher is better, ↓ lower is better.",
        "",
    ]
    if "working_size" in settings:  # results written before the working resolution existed have none
        working = settings["working_size"]
        lines += [("Feature-based metrics (D_f, cropping, distortion, stability, Stab) at full resolution."
                   if working is None else
                   f"Feature-based metrics (D_f, cropping, distortion, stability, Stab) at a working resolution of "
                   f"at most {working} px on the long side, reported in full-frame units."), ""]
        if settings.get("jobs", 1) > 1:
            lines += [f"{settings['jobs']} runs in parallel: wall times and fps include their competition for "
                      "the CPU.", ""]
    for name, reason in results.get("skipped", {}).items():
        lines.append(f"- {name} skipped: {reason}")
    if vmaf_unavailable:
        lines.append(f"- VMAF {results.get('vmaf', 'unavailable')}")
    if results.get("skipped") or vmaf_unavailable:
        lines.append("")
    for title, keys in TABLES.items():
        headers = ["method"] + [METRICS[k].label + _arrow(METRICS[k].better) for k in keys]
        rows = [[_label(m, info)] + [_cell(summary["methods"][m][k], k == "vmaf" and vmaf_unavailable)
                                     for k in keys] for m, info in methods.items()]
        lines += [f"## {title}", ""] + _table(headers, rows) + [""]
    timed = [m for m, info in methods.items() if info["kind"] != "reference"]
    if timed:
        in_process = settings.get("in_process")
        note = ("our systems ran inside the evaluating process (no start-up, no RSS)" if in_process else
                "every system ran as its own process, timed from start to exit (Python start-up and model load "
                "included for ours, both passes for vid.stab)")
        headers = ["method"] + [label + _arrow(better) for label, better in TIMING.values()]
        rows = [[_label(m, methods[m])] + [_cell(summary["methods"][m][k]) for k in TIMING] for m in timed]
        lines += ["## Speed", "", f"Wall time per clip; {note}.", ""] + _table(headers, rows) + [""]
    lines += ["## SSIM per clip", ""] + _per_clip_table(results, "ssim", list(methods)) + [""]
    if timed:
        lines += ["## Wall time per clip (s)", ""] + _per_clip_table(results, "wall_s", timed) + [""]
    motion = summary.get("motion_error", {})
    lines += ["## Motion estimation error", "",
              "The default system's motion estimator (MotionEstimator, shipped weights, CLI defaults) on "
              "unstable.mp4 against the dataset's true prev_homo_cur; n/a where the true motion is unknown.", ""]
    keys = list(MOTION_KEYS)
    rows = []
    for video in videos:
        error = video.get("motion_error")
        rows.append([video["id"]] + [format_number(error.get(k)) if error else "n/a" for k in keys])
    if motion:
        rows.append(["mean ± std"] + [_cell(motion[k]) if k in motion else "n/a" for k in keys])
    lines += _table(["clip", *MOTION_KEYS.values()], rows) + [""]
    failures = [(v["id"], m, r.get("error", "")) for v in videos for m, r in v["methods"].items()
                if r.get("status") == "failed"]
    if failures:
        lines += ["## Failures", ""] + [f"- {vid} {m}: {err}" for vid, m, err in failures] + [""]
    return "\n".join(lines)


def write_charts(results: Dict[str, Any], folder: str) -> List[str]:
    """One grouped bar chart per metric (and one of fps): a group per clip, a bar per method (as the thesis's
    Figs. 7.4 / 7.9), plus a last "mean" group with standard-deviation whiskers. Returns the files written.

    Metrics without any value (VMAF when unavailable) get no chart.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(folder, exist_ok=True)
    methods = list(results["methods"])
    videos = results["videos"]
    groups = [v["id"] for v in videos] + ["mean"]
    written: List[str] = []
    charts = [(k, info.label, info.better) for k, info in METRICS.items()]
    charts += [("fps", "fps", "higher")]
    for key, label, better in charts:
        table = []
        for method in methods:
            row = []
            for video in videos:
                record = video["methods"].get(method, {})
                source = record if key in TIMING else record.get("metrics", {})
                value = source.get(key) if record.get("status") == "ok" else None
                row.append(math.nan if value is None else float(value))
            stats = results["summary"]["methods"][method][key]
            row.append(math.nan if stats["mean"] is None else stats["mean"])
            table.append((row, 0.0 if stats["std"] is None else stats["std"]))
        if all(math.isnan(v) for row, _ in table for v in row):
            continue
        width = 0.8 / len(methods)
        fig, ax = plt.subplots(figsize=(min(4.0 + 0.18 * len(groups) * len(methods), 30.0), 4.5))
        try:
            for i, (method, (row, std)) in enumerate(zip(methods, table, strict=True)):
                xs = [g + (i - (len(methods) - 1) / 2) * width for g in range(len(groups))]
                ax.bar(xs, row, width, label=method)
                if std > 0.0:  # whiskers on the mean group only
                    ax.errorbar(xs[-1], row[-1], yerr=std, fmt="none", ecolor="black", capsize=3, lw=1)
            ax.set_xticks(range(len(groups)))
            ax.set_xticklabels(groups, rotation=45 if len(groups) > 12 else 0)
            ax.set_xlabel("clip")
            ax.set_ylabel(label + _arrow(better))
            ax.set_title(f"{label} per clip and method" + (f" ({better} is better)" if better else ""))
            ax.grid(axis="y", alpha=0.3)
            ax.legend(fontsize="small", ncol=min(len(methods), 4), loc="upper center", bbox_to_anchor=(0.5, -0.15))
            fig.tight_layout()
            path = os.path.join(folder, f"{key}.png")
            target = AtomicOutputFile(path)
            try:
                fig.savefig(target.temp_path, dpi=100, format="png")
                target.commit()
            finally:
                target.discard()
            written.append(path)
        finally:
            plt.close(fig)
    return written


def write_json(path: str, data: Dict[str, Any]) -> None:
    """Write ``data`` as indented JSON to ``path`` atomically (NaN / inf are not allowed: use None)."""
    write_json_atomically(path, data)


def write_report(results: Dict[str, Any], folder: str) -> Dict[str, Any]:
    """Write ``results.json``, ``report.md`` and ``charts/*.png`` into ``folder``, each atomically.

    Returns:
        ``{"results": path, "report": path, "charts": [paths]}``.
    """
    os.makedirs(folder, exist_ok=True)
    results_path = os.path.join(folder, "results.json")
    write_json(results_path, results)
    report_path = os.path.join(folder, "report.md")
    target = AtomicOutputFile(report_path)
    try:
        with open(target.temp_path, "w", encoding="utf-8") as fh:
            fh.write(render_markdown(results).rstrip() + "\n")
        target.commit()
    finally:
        target.discard()
    charts = write_charts(results, os.path.join(folder, "charts"))
    return {"results": results_path, "report": report_path, "charts": charts}
