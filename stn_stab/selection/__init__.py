"""Filter selection (thesis Sec. 7.2): sweep Table 7.1, rank by Stab (Eq. 7.1), choose per video without GT."""

from stn_stab.selection.auto_select import (
    FilterSelector,
    NoReferenceScore,
    choose_filter,
    frequency_response,
    jitter_spectra,
    pick_from_scores,
    score_without_ground_truth,
)
from stn_stab.selection.border import border_excess
from stn_stab.selection.candidates import (
    SELECTION_SYSTEMS,
    Candidate,
    candidate_label,
    fixed_default,
    path_model,
    table_7_1_candidates,
)
from stn_stab.selection.output_path import output_path
from stn_stab.selection.ranking import DEFAULT_ALPHA, WinCounts, rank_results, stab_score
from stn_stab.selection.report import summarize_dataset, summarize_video, write_report
from stn_stab.selection.sweep import CandidateResult, VideoSweep, sweep_frames, sweep_video

__all__ = [
    "DEFAULT_ALPHA",
    "SELECTION_SYSTEMS",
    "Candidate",
    "CandidateResult",
    "FilterSelector",
    "NoReferenceScore",
    "VideoSweep",
    "WinCounts",
    "border_excess",
    "candidate_label",
    "choose_filter",
    "fixed_default",
    "frequency_response",
    "jitter_spectra",
    "output_path",
    "path_model",
    "pick_from_scores",
    "rank_results",
    "score_without_ground_truth",
    "stab_score",
    "summarize_dataset",
    "summarize_video",
    "sweep_frames",
    "sweep_video",
    "table_7_1_candidates",
    "write_report",
]
