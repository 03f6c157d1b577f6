"""Evaluate stabilisers on a dataset folder: run every method on every clip, score it, write the report.

For each clip of ``load_dataset(DIR)`` (at most ``max_videos``) and each method, in this order:

* ``input``: the unstabilised ``unstable.mp4`` itself (the lower bound);
* ``oracle``: the true shake undone (:func:`stn_stab.data.synthetic_video.undo_shake` with the clip's
  ``shaky_homo_stable``), border-cropped like our CLI (``--crop`` default) and encoded like every output (the
  upper bound of any stabiliser that crops that much);
* our systems (:mod:`stn_stab.evaluation.ours`), each through ``stn-stab stabilize``;
* the FFmpeg peers (:mod:`stn_stab.evaluation.external`) when available.

Each output is written to a scratch folder inside ``out``, read back, scored (:func:`score_video` plus
ResPrev and VMAF) and deleted (kept under ``out/videos`` with ``keep_videos``), so at most one method's output
is in memory or on disk at a time. The clip's motion-estimation error is measured once
(:mod:`stn_stab.evaluation.motion_error`). The results go to ``out/results.json``, ``out/report.md`` and
``out/charts/*.png`` (:mod:`stn_stab.evaluation.report`), each written atomically.
"""

import json
import math
import os
import platform
import shutil
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Dict, List, Optional, Tuple

import torch
from torch import Tensor
from tqdm import tqdm

import stn_stab
from stn_stab.data.dataset import DatasetVideo, load_dataset, read_params
from stn_stab.data.synthetic_video import undo_shake
from stn_stab.evaluation.external import (
    ENCODE_DESCRIPTION,
    PEERS,
    ffmpeg_version,
    find_ffmpeg,
    peer_availability,
    peer_commands,
    run_peer,
)
from stn_stab.evaluation.motion_error import estimate_prev_homo_cur, motion_error
from stn_stab.evaluation.ours import ours_command, run_ours
from stn_stab.evaluation.process import ProcessStats
from stn_stab.evaluation.report import summarize, write_report
from stn_stab.evaluation.scoring import score_video
from stn_stab.io import VideoReader, VideoWriter
from stn_stab.metrics.functional import find_vmaf_ffmpeg, resolution_preservation, vmaf
from stn_stab.motion.estimator import MotionEstimator
from stn_stab.synthesis.crop import border_crop
from stn_stab.systems import DEFAULT_METHOD, METHODS, uses_full_frame

__all__ = ["DEFAULT_METHODS", "REFERENCES", "RESULTS_FORMAT", "EvaluationSettings", "evaluate_dataset",
           "read_video", "resolve_methods"]

RESULTS_FORMAT = "stn_stab-evaluation"
RESULTS_VERSION = 1
#: our systems evaluated when none are named: the CLI default and one of each family
DEFAULT_METHODS: Tuple[str, ...] = tuple(dict.fromkeys(
    [DEFAULT_METHOD, "homography-filter", "translation-filter", "similarity-filter", "translation-ewma",
     "homography-ma"]))
#: the reference rows: name -> description
REFERENCES: Dict[str, str] = {
    "input": "the unstabilised input (unstable.mp4 as it is)",
    "oracle": "the true shake undone, border-cropped like our CLI (the upper bound)",
}
READ_BATCH = 32


def _cli_default(name: str) -> Any:
    """A default of ``stn-stab stabilize`` (our runs use the defaults; the oracle and the estimator follow them):
    :class:`~stn_stab.pipeline.options.StabilizeOptions`'s."""
    from stn_stab.pipeline.options import StabilizeOptions

    return getattr(StabilizeOptions(), name)


@dataclass
class EvaluationSettings:
    """What :func:`evaluate_dataset` runs.

    Attributes:
        dataset: the dataset folder (``manifest.json`` and one folder per clip).
        out: the report folder (created if needed; results.json, report.md and charts/ in it are replaced).
        methods: our systems (names of :data:`stn_stab.systems.METHODS`).
        peers: also run the FFmpeg peers that the available ffmpeg supports.
        max_videos: evaluate only the first clips of the manifest (None: all).
        threads: threads of torch and OpenCV here and of every system run (OMP / FFmpeg threads).
        in_process: run our systems inside this process (faster; wall time without the start-up, no RSS).
        keep_videos: keep every output under ``out/videos/<clip>/<method>.mp4``.
        quiet: no progress bar and no summary (the skipped peers' reasons are still printed).
        detector: feature detector of the homography-based metrics (``auto``: SIFT when OpenCV has it).
        command: the command line that made this run (recorded in the report; None: not recorded).
    """

    dataset: str
    out: str
    methods: List[str] = field(default_factory=lambda: list(DEFAULT_METHODS))
    peers: bool = True
    max_videos: Optional[int] = None
    threads: int = 1
    in_process: bool = False
    keep_videos: bool = False
    quiet: bool = False
    detector: str = "auto"
    command: Optional[str] = None


def resolve_methods(names: List[str]) -> List[str]:
    """``["all"]`` -> every method of :data:`METHODS`; otherwise the names, checked, duplicates dropped.

    Raises:
        ValueError: an unknown name.
    """
    if names == ["all"]:
        return list(METHODS)
    unknown = [n for n in names if n not in METHODS]
    if unknown:
        raise ValueError(f"unknown method {unknown[0]!r}; choose from {', '.join(METHODS)} or all")
    return list(dict.fromkeys(names))


def read_video(path: str, max_frames: Optional[int] = None) -> Tensor:
    """All frames of a video ``(T, 3, H, W)`` float in ``[0, 1]``, decoded in batches."""
    batches = [batch.frames for batch in VideoReader(path, batch_size=READ_BATCH, max_frames=max_frames)]
    if not batches:
        raise ValueError(f"{path}: no decodable frames")
    return torch.cat(batches)


def write_video(path: str, frames: Tensor, fps: float) -> None:
    """Encode ``(T, 3, H, W)`` float frames as every output is: libx264 veryfast CRF 18, yuv420p."""
    with VideoWriter(path, fps=fps, width=frames.shape[-1], height=frames.shape[-2], crf=18) as writer:
        for start in range(0, frames.shape[0], READ_BATCH):
            writer.write(frames[start:start + READ_BATCH].clamp(0.0, 1.0))


def _versions(ffmpeg: Optional[str]) -> Dict[str, str]:
    import cv2
    import kornia

    return {"stn_stab": stn_stab.__version__, "python": platform.python_version(), "torch": torch.__version__,
            "kornia": kornia.__version__, "opencv": cv2.__version__,
            "ffmpeg": ffmpeg_version(ffmpeg) if ffmpeg else "none", "platform": platform.platform()}


def _dataset_info(directory: str, num_evaluated: int, num_total: int) -> Dict[str, Any]:
    with open(os.path.join(directory, "manifest.json"), encoding="utf-8") as fh:
        manifest = json.load(fh)
    return {"directory": os.path.abspath(directory), "format": manifest.get("format"),
            "version": manifest.get("version"), "seed": manifest.get("seed"),
            "settings": manifest.get("settings"), "num_videos": num_total, "num_evaluated": num_evaluated}


def _resolution_preservation(output: Tensor, ground_truth: Tensor) -> Optional[float]:
    value = float(resolution_preservation(output, ground_truth))
    return value if math.isfinite(value) else None


class _Clip:
    """One dataset clip in memory (ground truth, input, true motion) while its methods are evaluated."""

    def __init__(self, video: DatasetVideo) -> None:
        self.video = video
        self.params = read_params(video)
        self.ground_truth = read_video(video.ground_truth_path)
        self.unstable = read_video(video.unstable_path)
        if self.ground_truth.shape != self.unstable.shape:
            raise ValueError(f"dataset video {video.id}: GT.mp4 {tuple(self.ground_truth.shape)} and unstable.mp4 "
                             f"{tuple(self.unstable.shape)} differ")


def _failure(stats: ProcessStats) -> str:
    lines = [line for line in stats.stderr.strip().splitlines() if line.strip()]
    return lines[-1] if lines else f"exit code {stats.returncode}"


class _Evaluation:
    def __init__(self, settings: EvaluationSettings) -> None:
        self.settings = settings
        self.ffmpeg = find_ffmpeg()
        availability = peer_availability(self.ffmpeg) if settings.peers else {}
        self.peers = [name for name, reason in availability.items() if reason is None]
        self.skipped = {name: reason for name, reason in availability.items() if reason is not None}
        self.vmaf_ffmpeg = find_vmaf_ffmpeg()
        self.vmaf_status = None if self.vmaf_ffmpeg else "no ffmpeg with libvmaf (imageio-ffmpeg's or on PATH)"
        self.crop_ratio = float(_cli_default("crop"))
        # the default system's estimator (full-frame refinement for the warp systems, see uses_full_frame)
        self.estimator = MotionEstimator.pretrained(refine_iterations=int(_cli_default("refine")),
                                                    full_frame=uses_full_frame(DEFAULT_METHOD)).eval()

    def rows(self) -> List[Tuple[str, str]]:
        """``(method, kind)`` in report order."""
        return ([(name, "reference") for name in REFERENCES] + [(name, "ours") for name in self.settings.methods]
                + [(name, "peer") for name in self.peers])

    def produce(self, name: str, kind: str, clip: _Clip, out: str, workdir: str) -> Tuple[str, Dict[str, Any]]:
        """Make the output of one method; returns its path and the run record (timing, command, error)."""
        video = clip.video
        if name == "input":
            return video.unstable_path, {}
        if name == "oracle":
            restored = undo_shake(clip.unstable, clip.params.shaky_homo_stable.float())
            write_video(out, border_crop(restored, self.crop_ratio, True), video.fps)
            return out, {}
        threads = self.settings.threads
        if kind == "ours":
            command = [" ".join(["python", "-m", "stn_stab", *ours_command(name, video.unstable_path, out)])]
            stats = run_ours(name, video.unstable_path, out, threads, self.settings.in_process)
        else:
            command = [" ".join(c) for c in peer_commands(name, self.ffmpeg, video.unstable_path, out, threads)]
            stats = run_peer(name, self.ffmpeg, video.unstable_path, out, workdir, threads)
        record: Dict[str, Any] = {
            "wall_s": stats.wall_s, "fps": video.num_frames / stats.wall_s if stats.wall_s > 0 else None,
            "peak_rss_mb": stats.peak_rss_mb if math.isfinite(stats.peak_rss_mb) else None,
            "in_process": kind == "ours" and self.settings.in_process, "command": command,
        }
        if stats.returncode != 0 or not os.path.isfile(out):
            record["error"] = _failure(stats)
        return out, record

    def score(self, path: str, clip: _Clip) -> Dict[str, Any]:
        output = clip.unstable if path == clip.video.unstable_path else read_video(path)
        num = min(output.shape[0], clip.ground_truth.shape[0])
        metrics: Dict[str, Any] = score_video(output[:num], clip.ground_truth[:num], clip.unstable[:num],
                                              self.settings.detector)
        metrics["frames_out"] = output.shape[0]
        metrics["res_prev"] = _resolution_preservation(output[:num], clip.ground_truth[:num])
        del output
        # None (JSON null, "unavailable" in the report) without libvmaf: never a made-up 0
        metrics["vmaf"] = None
        if self.vmaf_ffmpeg is not None:
            try:
                metrics["vmaf"] = vmaf(path, clip.video.ground_truth_path, self.vmaf_ffmpeg, self.settings.threads)
            except (RuntimeError, OSError, ValueError) as err:  # the other metrics stand; say why this one is missing
                metrics["vmaf_error"] = " ".join(str(err).split())[-500:]
        return metrics

    def evaluate_clip(self, clip: _Clip, scratch: str, bar: tqdm) -> Dict[str, Any]:
        video = clip.video
        estimated = estimate_prev_homo_cur(
            (clip.unstable[s:s + 8] for s in range(0, clip.unstable.shape[0], 8)), self.estimator)
        error = motion_error(estimated, clip.params.prev_homo_cur, video.height, video.width)
        entry: Dict[str, Any] = {
            "id": video.id, "category": video.category, "source": video.source, "num_frames": video.num_frames,
            "fps": video.fps, "width": video.width, "height": video.height,
            "motion_error": error,
            "motion_error_note": None if error is not None else "true motion unknown (real clip): n/a",
            "methods": {},
        }
        for name, kind in self.rows():
            bar.set_postfix_str(f"{video.id} {name}")
            out = os.path.join(scratch, f"{video.id}_{name}.mp4")
            record: Dict[str, Any] = {"kind": kind}
            try:
                path, run = self.produce(name, kind, clip, out, scratch)
                record.update(run)
                if "error" not in record:
                    record["metrics"] = self.score(path, clip)
            except (OSError, ValueError, RuntimeError) as err:  # one failure must not end a long evaluation
                record["error"] = f"{type(err).__name__}: {' '.join(str(err).split())}"
            record["status"] = "failed" if "error" in record else "ok"
            if os.path.isfile(out):
                if self.settings.keep_videos:
                    keep = os.path.join(self.settings.out, "videos", video.id)
                    os.makedirs(keep, exist_ok=True)
                    os.replace(out, os.path.join(keep, f"{name}.mp4"))
                else:
                    os.remove(out)
            entry["methods"][name] = record
            bar.update(1)
        return entry

    def describe_methods(self) -> Dict[str, Dict[str, str]]:
        described: Dict[str, Dict[str, str]] = {}
        for name, kind in self.rows():
            text = REFERENCES.get(name) or METHODS.get(name) or PEERS.get(name, "")
            if name == DEFAULT_METHOD:
                text += " (the CLI default)"
            described[name] = {"kind": kind, "description": text}
        return described


def evaluate_dataset(settings: EvaluationSettings,
                     on_message: Optional[Callable[[str], None]] = None) -> Dict[str, Any]:
    """Run the evaluation described by ``settings`` and write its report into ``settings.out``.

    Args:
        settings: what to run (:class:`EvaluationSettings`).
        on_message: called with each one-line note (a skipped peer, VMAF unavailable); default: stderr.

    Returns:
        The results (the content of ``results.json``).

    Raises:
        FileNotFoundError, ValueError: a missing or invalid dataset, an unknown method, bad settings.
    """
    say = on_message if on_message is not None else (lambda text: print(f"stn-stab: {text}", file=sys.stderr))
    methods = resolve_methods(list(settings.methods))
    if settings.threads < 1:
        raise ValueError(f"--threads must be >= 1, got {settings.threads}")
    if settings.max_videos is not None and settings.max_videos < 1:
        raise ValueError(f"--max-videos must be >= 1, got {settings.max_videos}")
    videos = load_dataset(settings.dataset)
    if not videos:
        raise ValueError(f"{settings.dataset}: the dataset has no videos")
    chosen = videos if settings.max_videos is None else videos[:settings.max_videos]
    if os.path.exists(settings.out) and not os.path.isdir(settings.out):
        raise ValueError(f"--out {settings.out}: exists and is not a folder")
    os.makedirs(settings.out, exist_ok=True)
    settings = EvaluationSettings(**{**asdict(settings), "methods": methods})

    import cv2

    previous_threads, previous_cv2 = torch.get_num_threads(), cv2.getNumThreads()
    torch.set_num_threads(settings.threads)
    cv2.setNumThreads(settings.threads)
    scratch = tempfile.mkdtemp(prefix=".evaluate-", dir=settings.out)
    try:
        run = _Evaluation(settings)
        for name, reason in run.skipped.items():
            say(f"skipping {name}: {reason}")
        if run.vmaf_status is not None:
            say(f"VMAF unavailable: {run.vmaf_status}")
        started = time.time()
        entries: List[Dict[str, Any]] = []
        rows = run.rows()
        with tqdm(total=len(chosen) * len(rows), desc="evaluate", unit="run", disable=settings.quiet,
                  file=sys.stderr, dynamic_ncols=True, leave=False) as bar:
            for video in chosen:
                entries.append(run.evaluate_clip(_Clip(video), scratch, bar))
        results: Dict[str, Any] = {
            "format": RESULTS_FORMAT, "version": RESULTS_VERSION,
            "command": settings.command,
            "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(started)),
            "elapsed_s": time.time() - started,
            "versions": _versions(run.ffmpeg),
            "machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
                        "threads": settings.threads},
            "dataset": _dataset_info(settings.dataset, len(chosen), len(videos)),
            "settings": {"methods": methods, "peers": settings.peers, "max_videos": settings.max_videos,
                         "threads": settings.threads, "in_process": settings.in_process,
                         "detector": settings.detector, "crop_ratio": run.crop_ratio,
                         "encode": ENCODE_DESCRIPTION, "ffmpeg": run.ffmpeg},
            "methods": run.describe_methods(),
            "skipped": run.skipped,
            "vmaf": "available" if run.vmaf_status is None else f"unavailable: {run.vmaf_status}",
            "videos": entries,
        }
        results["summary"] = summarize(results)
        write_report(results, settings.out)
    finally:
        torch.set_num_threads(previous_threads)
        cv2.setNumThreads(previous_cv2)
        shutil.rmtree(scratch, ignore_errors=True)
    return results
