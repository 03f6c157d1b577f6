"""Evaluate stabilisers on a dataset (``python -m stn_stab evaluate``): ours, the FFmpeg peers, the oracle.

* :mod:`~stn_stab.evaluation.runner`: :func:`evaluate_dataset` runs every method on every clip and scores it;
* :mod:`~stn_stab.evaluation.scoring`: the metrics of one output (:data:`METRICS`), streamed from the files;
* :mod:`~stn_stab.evaluation.clip_reference`: what scoring needs from a clip, computed once and cached;
* :mod:`~stn_stab.evaluation.motion_error`: the motion estimator against the true motion;
* :mod:`~stn_stab.evaluation.ours` / :mod:`~stn_stab.evaluation.external`: how our systems and the peers run;
* :mod:`~stn_stab.evaluation.process`: wall time and peak RSS of a child process;
* :mod:`~stn_stab.evaluation.report`: results.json, report.md and the charts.
"""

from stn_stab.evaluation.clip_reference import ClipReference, ScoringOptions, prepare_clip_reference
from stn_stab.evaluation.external import ENCODE_ARGS, PEERS, find_ffmpeg, peer_availability, peer_commands, run_peer
from stn_stab.evaluation.motion_error import estimate_prev_homo_cur, motion_error
from stn_stab.evaluation.ours import ours_command, run_ours
from stn_stab.evaluation.process import ProcessStats, run_measured
from stn_stab.evaluation.report import render_markdown, summarize, write_charts, write_report
from stn_stab.evaluation.runner import (
    DEFAULT_METHODS,
    REFERENCES,
    EvaluationSettings,
    evaluate_dataset,
    read_video,
    resolve_methods,
)
from stn_stab.evaluation.scoring import METRICS, MetricInfo, score_files, score_video

__all__ = [
    "ClipReference",
    "DEFAULT_METHODS",
    "ENCODE_ARGS",
    "METRICS",
    "PEERS",
    "REFERENCES",
    "EvaluationSettings",
    "MetricInfo",
    "ProcessStats",
    "ScoringOptions",
    "estimate_prev_homo_cur",
    "evaluate_dataset",
    "find_ffmpeg",
    "motion_error",
    "prepare_clip_reference",
    "ours_command",
    "peer_availability",
    "peer_commands",
    "read_video",
    "render_markdown",
    "resolve_methods",
    "run_measured",
    "run_ours",
    "run_peer",
    "score_files",
    "score_video",
    "summarize",
    "write_charts",
    "write_report",
]
