"""The Sec. 7.2 sweep: every Table 7.1 filter-level of each filter system on one video, scored against its GT.

The motion is estimated once per video (it does not depend on the filter); each candidate then only plans (a
filter over a ``(T, P)`` path) and renders in-process, and its output is compared with the ground truth:
D_f(x), D_f(y) (:class:`~stn_stab.metrics.FeatureDisplacement`, the ground truth centre-cropped to the output
size), SSIM, and ``En_low`` of the smoothed camera path in the filtered parameters (the terms of Eq. 7.1; the
ranking in :mod:`stn_stab.selection.ranking` combines them with a chosen ``alpha``).
"""

import math
import time
from typing import Callable, Dict, Iterator, List, NamedTuple, Optional, Sequence, Tuple

import torch
from torch import Tensor

from stn_stab.io import VideoReader
from stn_stab.metrics import FeatureDisplacement, VideoSSIM
from stn_stab.metrics.functional import center_crop_to_match
from stn_stab.motion.estimator import MotionEstimator
from stn_stab.selection.auto_select import DEFAULT_ALPHA, pick_from_scores, score_without_ground_truth
from stn_stab.selection.border import border_excess
from stn_stab.selection.candidates import (
    SELECTION_SYSTEMS,
    Candidate,
    CandidateResult,
    check_system,
    fixed_default,
    path_model,
    table_7_1_candidates,
)
from stn_stab.selection.output_path import output_path, path_en_low
from stn_stab.selection.ranking import rank_results
from stn_stab.streaming import estimate_stream, render_stream
from stn_stab.systems import build_stabilizer


class VideoSweep(NamedTuple):
    """A video's sweep: its results, the estimated motion (for GT-free selection) and timings (s)."""

    results: List[CandidateResult]
    prev_homo_cur: Tensor
    height: int
    width: int
    fps: float
    estimate_seconds: float
    sweep_seconds: float


#: which candidates get an SSIM (on a CPU it costs several times the rest of a candidate's scoring)
SSIM_MODES: Tuple[str, ...] = ("picks", "all", "none")


def _batches(frames: Tensor, batch_size: int) -> Iterator[Tensor]:
    for start in range(0, frames.shape[0], batch_size):
        yield frames[start:start + batch_size]


def _as_float(frames: Tensor) -> Tensor:
    return frames.float() / 255.0 if frames.dtype == torch.uint8 else frames.float()


def _render_and_score(unstable: Tensor, ground_truth: Tensor, module, corrections: Tensor, batch_size: int,
                      features: bool, ssim: bool) -> Tuple[dict, float]:
    feature_metric, ssim_metric = FeatureDisplacement(), VideoSSIM()
    # whole-pixel shifts copy pixels: uint8 is exact there; the bilinear warp needs floats
    inputs = _batches(unstable, batch_size)
    if module.synthesis != "translate":
        inputs = (_as_float(b) for b in inputs)
    with torch.no_grad():
        for rendered, gt in zip(render_stream(inputs, module, corrections), _batches(ground_truth, batch_size),
                                strict=True):
            out, ref = center_crop_to_match(_as_float(rendered), _as_float(gt))
            if features:
                feature_metric.update(out, ref)
            if ssim:
                ssim_metric.update(out, ref)
    return (feature_metric.compute() if features else {}), (float(ssim_metric.compute()) if ssim else math.nan)


def selection_picks(results: Sequence[CandidateResult], system: str, prev_homo_cur: Tensor, height: int, width: int,
                    fps: float, crop_ratio: float, alpha: float = DEFAULT_ALPHA) -> Dict[str, Candidate]:
    """The three choices compared in the report: ``oracle`` (best Stab), ``default`` (Tables 7.2 / 7.3) and
    ``auto`` (:func:`~stn_stab.selection.auto_select.choose_filter`'s rule, no ground truth)."""
    best = rank_results([r for r in results if r.system == system], alpha)[0][0]
    auto = pick_from_scores(score_without_ground_truth(prev_homo_cur, system, height, width, fps, crop_ratio,
                                                       alpha=alpha))
    return {"oracle": Candidate(best.filter_name, best.level), "default": fixed_default(system),
            "auto": Candidate(auto.filter_name, auto.level)}


def sweep_frames(unstable: Tensor, ground_truth: Tensor, past_homo_cur: Tensor, valid: Tensor, fps: float,
                 systems: Sequence[str] = SELECTION_SYSTEMS, candidates: Optional[Sequence[Candidate]] = None,
                 crop_ratio: float = 0.1, estimator: Optional[MotionEstimator] = None, batch_size: int = 16,
                 ssim: str = "picks", alpha: float = DEFAULT_ALPHA,
                 on_candidate: Optional[Callable[[int], None]] = None) -> List[CandidateResult]:
    """Score every ``system x candidate`` on one video whose motion is already known.

    Args:
        unstable: ``(T, C, H, W)`` input frames, uint8 or float in ``[0, 1]``.
        ground_truth: ``(T, C, H_gt, W_gt)`` stable frames of the same length (centre-cropped to the output).
        past_homo_cur: ``(T, L, 3, 3)`` motion whose first lag is 1 (:func:`~stn_stab.streaming.estimate_stream`).
        valid: ``(T, L)`` its validity.
        fps: frame rate (the frequency cut-offs depend on it).
        systems: systems to sweep.
        candidates: filter-levels; default Table 7.1's 20 (:func:`table_7_1_candidates`).
        crop_ratio: the stabilisers' border crop.
        estimator: passed to the stabilisers (not run here); default the shipped one.
        batch_size: frames rendered and scored at a time.
        ssim: ``"picks"``: SSIM only for the :func:`selection_picks` (re-rendered after the sweep), ``"all"``,
            or ``"none"``; the others get NaN.
        alpha: ``alpha`` of Stab, for the ``oracle`` and ``auto`` picks.
        on_candidate: called with 1 after each candidate (progress bars).

    Returns:
        One :class:`CandidateResult` per system and candidate, systems outer.

    Raises:
        ValueError: an unknown system or ``ssim`` mode, mismatched lengths, fewer than 3 frames.
    """
    for system in systems:
        check_system(system)
    if ssim not in SSIM_MODES:
        raise ValueError(f"ssim must be one of {SSIM_MODES}, got {ssim!r}")
    if unstable.dim() != 4 or ground_truth.dim() != 4:
        raise ValueError(f"frames must be (T, C, H, W), got {list(unstable.shape)} and {list(ground_truth.shape)}")
    num, height, width = unstable.shape[0], unstable.shape[-2], unstable.shape[-1]
    if ground_truth.shape[0] != num or past_homo_cur.shape[0] != num:
        raise ValueError(f"unstable ({num}), ground truth ({ground_truth.shape[0]}) and motion "
                         f"({past_homo_cur.shape[0]}) must have the same number of frames")
    if num < 3:
        raise ValueError(f"need at least 3 frames, got {num}")
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    if candidates is None:
        candidates = table_7_1_candidates()
    if estimator is None:
        estimator = MotionEstimator.pretrained()
    prev_homo_cur = past_homo_cur[1:, 0].double()
    results: List[CandidateResult] = []
    for system in systems:
        model = path_model(system)
        modules = {}
        for cand in candidates:
            module = build_stabilizer(system, cand.filter_name, cand.level, fps=fps, estimator=estimator,
                                      crop_ratio=crop_ratio).eval()
            with torch.no_grad():
                corrections = module.plan(past_homo_cur, valid, height, width)
            modules[cand] = (module, corrections)
            displacement, value = _render_and_score(unstable, ground_truth, module, corrections, batch_size, True,
                                                    ssim == "all")
            smooth = output_path(prev_homo_cur, corrections.double(), model, height, width)
            results.append(CandidateResult(
                system, cand.filter_name, float(cand.level), float(displacement["dx"]), float(displacement["dy"]),
                path_en_low(smooth), value, float(border_excess(corrections.double(), height, width, crop_ratio).max()),
                int(displacement["num_skipped_frames"])))
            if on_candidate is not None:
                on_candidate(1)
        if ssim == "picks":
            picks = selection_picks(results, system, prev_homo_cur, height, width, fps, crop_ratio, alpha)
            for cand in dict.fromkeys(picks.values()):
                if cand not in modules:  # candidates outside the sweep are not compared
                    continue
                _, value = _render_and_score(unstable, ground_truth, *modules[cand], batch_size, False, True)
                for i, r in enumerate(results):
                    if r.system == system and r.filter_name == cand.filter_name and r.level == cand.level:
                        results[i] = r._replace(ssim=value)
    return results


def read_frames(path: str, max_frames: Optional[int] = None, batch_size: int = 16) -> Tuple[Tensor, float]:
    """All frames of a video file as uint8 ``(T, 3, H, W)`` (the sweep renders them 40 times) and its fps."""
    reader = VideoReader(path, batch_size=batch_size, max_frames=max_frames, dtype=torch.uint8)
    batches = [batch.frames for batch in reader]
    if not batches:
        raise ValueError(f"{path}: no decodable frames")
    return torch.cat(batches, dim=0), float(reader.info.fps)


def _with_first_row(prev_homo_cur: Tensor) -> Tuple[Tensor, Tensor]:
    """``(T - 1, 3, 3)`` frame-to-frame motion as ``past_homo_cur`` ``(T, 1, 3, 3)`` and ``valid`` ``(T, 1)``."""
    eye = torch.eye(3, dtype=torch.float64, device=prev_homo_cur.device)
    past_homo_cur = torch.cat([eye[None], prev_homo_cur.double()], dim=0)[:, None]
    valid = torch.ones(past_homo_cur.shape[0], 1, dtype=torch.bool, device=prev_homo_cur.device)
    valid[0] = False
    return past_homo_cur, valid


def sweep_video(unstable_path: str, ground_truth_path: str, estimator: MotionEstimator,
                systems: Sequence[str] = SELECTION_SYSTEMS, candidates: Optional[Sequence[Candidate]] = None,
                crop_ratio: float = 0.1, fps: Optional[float] = None, max_frames: Optional[int] = None,
                batch_size: int = 16, prev_homo_cur: Optional[Tensor] = None, ssim: str = "picks",
                alpha: float = DEFAULT_ALPHA, on_candidate: Optional[Callable[[int], None]] = None) -> VideoSweep:
    """Estimate the motion of ``unstable_path`` once, then :func:`sweep_frames` against ``ground_truth_path``.

    Args:
        unstable_path: the shaky video.
        ground_truth_path: its stable ground truth, same frames (a longer file is cut to the shorter one).
        estimator: the motion estimator, e.g. ``MotionEstimator.pretrained()``.
        systems: systems to sweep.
        candidates: filter-levels (default Table 7.1).
        crop_ratio: the stabilisers' border crop.
        fps: frame rate of the filters; default the file's.
        max_frames: use only the first frames (both videos are held in memory as uint8).
        batch_size: frames per estimation / rendering batch.
        prev_homo_cur: ``(>= T - 1, 3, 3)`` known motion to use instead of estimating it (e.g. a synthetic
            dataset's true motion, to take estimation errors out of the comparison).
        ssim: which candidates get an SSIM, see :func:`sweep_frames`.
        alpha: ``alpha`` of Stab, for the SSIM picks.
        on_candidate: progress callback, see :func:`sweep_frames`.

    Returns:
        :class:`VideoSweep` (``estimate_seconds`` is 0 with a given ``prev_homo_cur``).

    Raises:
        ValueError: fewer than 3 frames, too short a ``prev_homo_cur``, see :func:`sweep_frames`.
    """
    unstable, file_fps = read_frames(unstable_path, max_frames, batch_size)
    ground_truth, _ = read_frames(ground_truth_path, max_frames, batch_size)
    num = min(unstable.shape[0], ground_truth.shape[0])
    if num < 3:
        raise ValueError(f"{unstable_path}: only {num} frame(s) with ground truth; need at least 3")
    unstable, ground_truth = unstable[:num], ground_truth[:num]
    fps = float(fps) if fps is not None else file_fps
    start = time.perf_counter()
    if prev_homo_cur is not None:
        if prev_homo_cur.shape[0] < num - 1:
            raise ValueError(f"prev_homo_cur has {prev_homo_cur.shape[0]} motions; {num} frames need {num - 1}")
        past_homo_cur, valid = _with_first_row(prev_homo_cur[:num - 1])
    else:
        motion = estimate_stream((_as_float(b) for b in _batches(unstable, batch_size)), estimator, [1])
        past_homo_cur, valid = motion.past_homo_cur, motion.valid
    estimated = time.perf_counter()
    results = sweep_frames(unstable, ground_truth, past_homo_cur, valid, fps, systems, candidates, crop_ratio,
                           estimator, batch_size, ssim, alpha, on_candidate)
    return VideoSweep(results, past_homo_cur[1:, 0].double(), unstable.shape[-2], unstable.shape[-1], fps,
                      estimated - start, time.perf_counter() - estimated)
