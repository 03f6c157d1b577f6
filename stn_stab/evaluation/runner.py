"""Evaluate stabilisers on a dataset folder: run every method on every clip, score it, write the report.

For each clip of ``load_dataset(DIR)`` (at most ``max_videos``) and each method, in this order:

* ``input``: the unstabilised ``unstable.mp4`` itself (the lower bound);
* ``oracle``: the true shake undone (:func:`stn_stab.data.synthetic_video.undo_shake` with the clip's
  ``shaky_homo_stable``), border-cropped like our CLI (``--crop`` default) and encoded like every output (the
  upper bound of any stabiliser that crops that much);
* our systems (:mod:`stn_stab.evaluation.ours`), each through ``stn-stab stabilize``;
* the FFmpeg peers (:mod:`stn_stab.evaluation.external`) when available.

Each output is written to a scratch folder inside ``out``, scored streaming, a chunk of frames at a time, with
the clip's ``GT.mp4`` and ``unstable.mp4`` decoded beside it (:func:`score_files`, plus VMAF) and deleted (kept
under ``out/videos`` with ``keep_videos``): no video is ever held in memory whole. What only depends on the clip
(the ground truth's JPEG sizes, the input's features) is computed once per clip and cached under
``out/.clip-cache`` keyed by the clip's content hash (:mod:`stn_stab.evaluation.clip_reference`); the clip's
motion-estimation error is measured once (:mod:`stn_stab.evaluation.motion_error`). With ``jobs > 1`` the clips'
preparation and then the (clip, method) runs go to that many worker processes (one torch / OpenCV thread each).
The results go to ``out/results.json``, ``out/report.md`` and ``out/charts/*.png``
(:mod:`stn_stab.evaluation.report`), each written atomically.
"""

import concurrent.futures
import json
import math
import multiprocessing
import os
import platform
import shutil
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Dict, Iterator, List, Optional, Tuple

import torch
from torch import Tensor
from tqdm import tqdm

import stn_stab
from stn_stab.data.dataset import DatasetVideo, load_dataset, read_params
from stn_stab.data.synthetic_video import undo_shake
from stn_stab.evaluation.clip_reference import (
    CACHE_FOLDER,
    WORKING_SIZE,
    ClipReference,
    ScoringOptions,
    prepare_clip_reference,
)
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
from stn_stab.evaluation.scoring import score_files
from stn_stab.io import VideoReader, VideoWriter
from stn_stab.metrics.functional import find_vmaf_ffmpeg, vmaf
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
        jobs: worker processes scoring clips and methods in parallel (1: all in this process, in order).
            Parallel runs share the CPU, so their wall times and fps are not comparable with ``jobs=1`` ones.
        working_size: long side (pixels) of the working resolution of the feature-based metrics (None: full
            resolution); see :class:`~stn_stab.evaluation.clip_reference.ScoringOptions`.
        cache: keep the per-clip reference under ``out/.clip-cache`` for later runs (False: a scratch copy,
            still computed once per clip and run).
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
    jobs: int = 1
    working_size: Optional[int] = WORKING_SIZE
    cache: bool = True

    def scoring_options(self) -> ScoringOptions:
        """The :class:`ScoringOptions` of this evaluation."""
        return ScoringOptions(detector=self.detector, working_size=self.working_size,
                              decode_threads=self.threads)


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


def _unstable_batches(path: str, batch_size: int = READ_BATCH) -> Iterator[Tensor]:
    """``(N, 3, H, W)`` float batches of a video, decoded lazily."""
    for batch in VideoReader(path, batch_size=batch_size):
        yield batch.frames


class _Clip:
    """One dataset clip while its methods are evaluated: its parameters and the once-per-clip reference (no frames:
    every pass decodes the files again, a chunk at a time)."""

    def __init__(self, video: DatasetVideo, reference: ClipReference) -> None:
        self.video = video
        self.params = read_params(video)
        self.reference = reference


def _failure(stats: ProcessStats) -> str:
    lines = [line for line in stats.stderr.strip().splitlines() if line.strip()]
    return lines[-1] if lines else f"exit code {stats.returncode}"


class _Evaluation:
    def __init__(self, settings: EvaluationSettings, scratch: str) -> None:
        self.settings = settings
        self.ffmpeg = find_ffmpeg()
        availability = peer_availability(self.ffmpeg) if settings.peers else {}
        self.peers = [name for name, reason in availability.items() if reason is None]
        self.skipped = {name: reason for name, reason in availability.items() if reason is not None}
        self.vmaf_ffmpeg = find_vmaf_ffmpeg()
        self.vmaf_status = None if self.vmaf_ffmpeg else "no ffmpeg with libvmaf (imageio-ffmpeg's or on PATH)"
        self.crop_ratio = float(_cli_default("crop"))
        self.options = settings.scoring_options()
        self.cache_dir = os.path.join(settings.out, CACHE_FOLDER) if settings.cache else os.path.join(
            scratch, CACHE_FOLDER)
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
            self.write_oracle(clip, out)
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

    def write_oracle(self, clip: _Clip, out: str) -> None:
        """The true shake undone and border-cropped, streamed batch by batch into ``out``."""
        shaky_homo_stable = clip.params.shaky_homo_stable.float()
        writer: Optional[VideoWriter] = None
        start = 0
        try:
            for frames in _unstable_batches(clip.video.unstable_path):
                restored = undo_shake(frames, shaky_homo_stable[start:start + frames.shape[0]])
                cropped = border_crop(restored, self.crop_ratio, True)
                if writer is None:
                    writer = VideoWriter(out, fps=clip.video.fps, width=cropped.shape[-1], height=cropped.shape[-2],
                                         crf=18).__enter__()
                writer.write(cropped.clamp(0.0, 1.0))
                start += frames.shape[0]
        except BaseException:
            if writer is not None:
                writer.__exit__(*sys.exc_info())
            raise
        if writer is None:
            raise ValueError(f"{clip.video.unstable_path}: no decodable frames")
        writer.__exit__(None, None, None)

    def prepare(self, video: DatasetVideo) -> Tuple[ClipReference, Optional[Dict[str, Any]]]:
        """The clip's reference (cached) and motion-estimation error, each computed once per clip."""
        reference = prepare_clip_reference(video.ground_truth_path, video.unstable_path, self.options,
                                           self.cache_dir)
        estimated = estimate_prev_homo_cur(_unstable_batches(video.unstable_path, 8), self.estimator)
        error = motion_error(estimated, read_params(video).prev_homo_cur, video.height, video.width)
        return reference, error

    def score(self, path: str, clip: _Clip, progress: Optional[Callable[[int], None]] = None) -> Dict[str, Any]:
        metrics: Dict[str, Any] = score_files(path, clip.video.ground_truth_path, clip.video.unstable_path,
                                              self.options, clip.reference, progress)
        # None (JSON null, "unavailable" in the report) without libvmaf: never a made-up 0
        metrics["vmaf"] = None
        if self.vmaf_ffmpeg is not None:
            try:
                metrics["vmaf"] = vmaf(path, clip.video.ground_truth_path, self.vmaf_ffmpeg, self.settings.threads)
            except (RuntimeError, OSError, ValueError) as err:  # the other metrics stand; say why this one is missing
                metrics["vmaf_error"] = " ".join(str(err).split())[-500:]
        return metrics

    def run_one(self, name: str, kind: str, clip: _Clip, scratch: str,
                progress: Optional[Callable[[str, int], None]] = None) -> Dict[str, Any]:
        """Produce and score one method's output on one clip; its record in results.json."""
        video = clip.video
        out = os.path.join(scratch, f"{video.id}_{name}.mp4")
        record: Dict[str, Any] = {"kind": kind}
        try:
            if progress is not None:
                progress("run", 0)
            path, run = self.produce(name, kind, clip, out, scratch)
            record.update(run)
            if "error" not in record:
                record["metrics"] = self.score(path, clip, None if progress is None
                                               else (lambda frames: progress("metrics", frames)))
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
        return record

    def clip_entry(self, video: DatasetVideo, error: Optional[Dict[str, Any]]) -> Dict[str, Any]:
        return {
            "id": video.id, "category": video.category, "source": video.source, "num_frames": video.num_frames,
            "fps": video.fps, "width": video.width, "height": video.height,
            "motion_error": error,
            "motion_error_note": None if error is not None else "true motion unknown (real clip): n/a",
            "methods": {},
        }

    def describe_methods(self) -> Dict[str, Dict[str, str]]:
        described: Dict[str, Dict[str, str]] = {}
        for name, kind in self.rows():
            text = REFERENCES.get(name) or METHODS.get(name) or PEERS.get(name, "")
            if name == DEFAULT_METHOD:
                text += " (the CLI default)"
            described[name] = {"kind": kind, "description": text}
        return described


# the evaluation of a worker process (jobs > 1), made by its initializer
_WORKER: Optional[_Evaluation] = None


def _worker_init(settings: EvaluationSettings, scratch: str) -> None:
    """Set up a worker: one torch / OpenCV thread (the jobs are the parallelism), its own evaluation."""
    import warnings

    import cv2

    global _WORKER
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    warnings.simplefilter("ignore", UserWarning)  # library chatter, as the CLI does
    _WORKER = _Evaluation(settings, scratch)


def _worker() -> _Evaluation:
    if _WORKER is None:
        raise RuntimeError("not a worker of _evaluate_in_parallel (no _worker_init ran)")
    return _WORKER


def _worker_prepare(video: DatasetVideo) -> Tuple[ClipReference, Optional[Dict[str, Any]]]:
    return _worker().prepare(video)


def _worker_run(name: str, kind: str, video: DatasetVideo, reference: ClipReference, scratch: str) -> Dict[str, Any]:
    return _worker().run_one(name, kind, _Clip(video, reference), scratch)


def _evaluate_in_order(run: _Evaluation, chosen: List[DatasetVideo], scratch: str, quiet: bool) -> List[Dict[str, Any]]:
    """Every clip and method in this process, one after the other; a bar over the runs and one per scoring pass."""
    entries: List[Dict[str, Any]] = []
    rows = run.rows()
    with tqdm(total=len(chosen) * len(rows), desc="evaluate", unit="run", disable=quiet, file=sys.stderr,
              dynamic_ncols=True, leave=False, position=0) as bar:
        for video in chosen:
            bar.set_postfix_str(f"{video.id}: clip reference, motion error")
            reference, error = run.prepare(video)
            clip = _Clip(video, reference)
            entry = run.clip_entry(video, error)
            for name, kind in rows:
                with tqdm(total=video.num_frames, desc=f"{video.id} {name}", unit="frame", disable=quiet,
                          file=sys.stderr, dynamic_ncols=True, leave=False, position=1) as frames:
                    def progress(stage: str, count: int) -> None:
                        frames.set_postfix_str("scoring" if stage == "metrics" else "running", refresh=False)
                        frames.update(count)

                    bar.set_postfix_str(f"{video.id} {name}")
                    entry["methods"][name] = run.run_one(name, kind, clip, scratch, progress)
                bar.update(1)
            entries.append(entry)
    return entries


def _evaluate_in_parallel(run: _Evaluation, settings: EvaluationSettings, chosen: List[DatasetVideo],
                          scratch: str) -> List[Dict[str, Any]]:
    """The clips' preparation, then every (clip, method) run, on ``settings.jobs`` worker processes."""
    rows = run.rows()
    # spawn, not fork: a forked child inherits this process's FFmpeg / OpenMP threads in whatever state
    context = multiprocessing.get_context("spawn")
    entries: List[Dict[str, Any]] = []
    with concurrent.futures.ProcessPoolExecutor(settings.jobs, mp_context=context, initializer=_worker_init,
                                                initargs=(settings, scratch)) as pool, \
            tqdm(total=len(chosen) * (len(rows) + 1), desc="evaluate", unit="task", disable=settings.quiet,
                 file=sys.stderr, dynamic_ncols=True, leave=False) as bar:
        prepared: Dict[str, Tuple[ClipReference, Optional[Dict[str, Any]]]] = {}
        futures = {pool.submit(_worker_prepare, video): video for video in chosen}
        for future in concurrent.futures.as_completed(futures):
            video = futures[future]
            prepared[video.id] = future.result()
            bar.set_postfix_str(f"{video.id}: clip reference, motion error done")
            bar.update(1)
        runs = {pool.submit(_worker_run, name, kind, video, prepared[video.id][0], scratch): (video.id, name)
                for video in chosen for name, kind in rows}
        records: Dict[Tuple[str, str], Dict[str, Any]] = {}
        for future in concurrent.futures.as_completed(runs):
            records[runs[future]] = future.result()
            bar.set_postfix_str(f"{runs[future][0]} {runs[future][1]} done")
            bar.update(1)
    for video in chosen:
        entry = run.clip_entry(video, prepared[video.id][1])
        for name, _ in rows:  # report order, whatever order they finished in
            entry["methods"][name] = records[(video.id, name)]
        entries.append(entry)
    return entries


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
    if settings.jobs < 1:
        raise ValueError(f"--jobs must be >= 1, got {settings.jobs}")
    if settings.max_videos is not None and settings.max_videos < 1:
        raise ValueError(f"--max-videos must be >= 1, got {settings.max_videos}")
    settings.scoring_options()  # bad scoring settings fail here, before any work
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
        run = _Evaluation(settings, scratch)
        for name, reason in run.skipped.items():
            say(f"skipping {name}: {reason}")
        if run.vmaf_status is not None:
            say(f"VMAF unavailable: {run.vmaf_status}")
        started = time.time()
        if settings.jobs == 1:
            entries = _evaluate_in_order(run, chosen, scratch, settings.quiet)
        else:
            entries = _evaluate_in_parallel(run, settings, chosen, scratch)
        results: Dict[str, Any] = {
            "format": RESULTS_FORMAT, "version": RESULTS_VERSION,
            "command": settings.command,
            "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(started)),
            "elapsed_s": time.time() - started,
            "versions": _versions(run.ffmpeg),
            "machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
                        "threads": settings.threads, "jobs": settings.jobs},
            "dataset": _dataset_info(settings.dataset, len(chosen), len(videos)),
            "settings": {"methods": methods, "peers": settings.peers, "max_videos": settings.max_videos,
                         "threads": settings.threads, "jobs": settings.jobs, "in_process": settings.in_process,
                         "detector": settings.detector, "working_size": settings.working_size,
                         "crop_ratio": run.crop_ratio, "encode": ENCODE_DESCRIPTION, "ffmpeg": run.ffmpeg},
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
