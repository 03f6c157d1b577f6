"""Stabilise a dataset of video files on Lightning's distributed predict loop (``stn-stab batch``).

Each item of :class:`VideoFiles` is one whole video (its path and its output path); Lightning's distributed
sampler shards the items across ranks, and :meth:`BatchStabilizeModule.predict_step` stabilises one file and
returns its manifest row, which :class:`callbacks.batch_writer.ManifestWriter` records.

The manifest (JSON lines, one row per file) is what makes a run resumable:

- during a run each rank appends its rows to a part file of its own (``MANIFEST.part-rankN``), one ``write``
  per row, flushed and synced, so a killed run keeps every row it finished;
- at the end rank 0 merges the part files into the manifest (a temporary file renamed over it);
- a new run first merges what a killed run left, then skips every file whose row says ``done`` and whose output
  exists. Failed files are retried.

Predicting, Lightning's sampler (``UnrepeatedDistributedSamplerWrapper``) does not pad the dataset by repeating
items, as ``DistributedSampler`` does for training; it does require every rank to get at least one item, so
the pending files are padded with placeholders (:data:`PLACEHOLDER`) that ranks skip. A repeated item would in any
case be harmless: the video is written atomically with the same bytes, and the merge keeps one row per input.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
import warnings
from typing import Any, Dict, Iterable, List, Mapping, Optional, Sequence

import lightning as L
import torch
from torch.utils.data import DataLoader, Dataset

#: what :meth:`VideoFilesDataModule.predict_dataloader` pads the pending files with, so that every rank has an item
PLACEHOLDER: Dict[str, Any] = {"index": -1, "input": None, "output": None}
#: file name extensions read from a folder given as input
VIDEO_EXTENSIONS = (".mp4", ".mov", ".mkv", ".m4v", ".avi", ".webm", ".mpg", ".mpeg", ".ts", ".y4m")
#: containers the stabiliser writes; an input of another kind gets an ``.mp4`` output
OUTPUT_EXTENSIONS = (".mp4", ".mov", ".mkv", ".m4v")
DONE, FAILED = "done", "failed"
MANIFEST_NAME = "manifest.jsonl"


# ----------------------------------------------------------------------------------------------------------------
# the one call into the stabiliser


def stabilize_one(input: str, output: str, options: Mapping[str, Any]) -> Dict[str, Any]:
    """Stabilise the video file ``input`` into ``output``; every failure is returned, not raised.

    The single place where the batch command calls the stabiliser: the file API
    (:func:`stn_stab.pipeline.stabilize_file`), which writes ``output`` atomically.

    Args:
        input: the video to read.
        output: the video to write (replaced only on success).
        options: :class:`~stn_stab.pipeline.StabilizeOptions` fields by name (``method``, ``filter_name``,
            ``level``, ``crop``, ``crf``, ``device``, ``batch_size``...); ``None`` values are left out (the
            default), except where ``None`` is the field's own default.

    Returns:
        ``{"status": "done" | "failed", "frames": int | None, "seconds": float, "crop": {"size_in": [w, h],
        "size_out": [w, h]} | None, "warnings": [str], "error": str | None}``.

    Raises:
        KeyboardInterrupt: the run was interrupted: the batch stops.
    """
    from stn_stab.pipeline import StabilizeOptions, stabilize_file
    from stn_stab.pipeline.errors import one_line

    # overwrite: the batch owns its output folder; its manifest, not an output's existence, says what is done
    given = {"overwrite": True, **{name: value for name, value in options.items() if value is not None}}
    start = time.perf_counter()
    row: Dict[str, Any] = {"status": FAILED, "frames": None, "seconds": 0.0, "crop": None, "warnings": [],
                           "error": None}
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # the report carries them
            report = stabilize_file(input, output, StabilizeOptions.make(**given))
    except KeyboardInterrupt:
        raise
    except Exception as err:  # noqa: BLE001 - one file's failure, whatever it is, is recorded, never fatal
        row["error"] = one_line(err)
        row["seconds"] = round(time.perf_counter() - start, 3)
        return row
    row["seconds"] = round(time.perf_counter() - start, 3)
    row["warnings"] = list(report.warnings)
    if not report.ok:
        row["error"] = report.error
        return row
    row["status"] = DONE
    row["frames"] = report.frames
    row["crop"] = {"size_in": list(report.size_in), "size_out": list(report.size_out)}
    return row


# ----------------------------------------------------------------------------------------------------------------
# the manifest


def part_path(manifest: str, rank: int) -> str:
    """The file where rank ``rank`` appends its rows during a run."""
    return f"{manifest}.part-rank{rank}"


def part_paths(manifest: str) -> List[str]:
    """The part files next to ``manifest``, rank 0 first."""
    folder, name = os.path.split(os.path.abspath(manifest))
    if not os.path.isdir(folder):
        return []
    prefix = f"{name}.part-rank"
    ranks = sorted(int(f[len(prefix):]) for f in os.listdir(folder)
                   if f.startswith(prefix) and f[len(prefix):].isdigit())
    return [part_path(manifest, rank) for rank in ranks]


def read_rows(path: str) -> List[Dict[str, Any]]:
    """The rows of a JSON-lines file (none if it does not exist). A line that does not parse, such as the last
    one of a killed run, is dropped: that file counts as not done."""
    if not os.path.isfile(path):
        return []
    rows = []
    with open(path, encoding="utf-8") as handle:
        for line in handle:
            with contextlib.suppress(ValueError):
                row = json.loads(line)
                if isinstance(row, dict) and isinstance(row.get("input"), str):
                    rows.append(row)
    return rows


def merge_rows(*row_lists: Iterable[Dict[str, Any]]) -> List[Dict[str, Any]]:
    """One row per input, a later row replacing an earlier one, sorted by input path."""
    by_input: Dict[str, Dict[str, Any]] = {}
    for rows in row_lists:
        for row in rows:
            by_input[row["input"]] = row
    return [by_input[key] for key in sorted(by_input)]


def write_rows(path: str, rows: Sequence[Dict[str, Any]]) -> None:
    """Replace ``path`` by ``rows`` (JSON lines) atomically: a temporary file, synced, then renamed over it."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    temp = os.path.join(folder, f".{os.path.basename(path)}.tmp-{os.getpid()}")
    with open(temp, "w", encoding="utf-8") as handle:
        for row in rows:
            handle.write(json.dumps(row, sort_keys=True) + "\n")
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(temp, path)


def append_row(path: str, row: Dict[str, Any]) -> None:
    """Append one row to a part file with a single ``write``, flushed and synced before returning."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    data = (json.dumps(row, sort_keys=True) + "\n").encode("utf-8")
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    try:
        os.write(fd, data)
        os.fsync(fd)
    finally:
        os.close(fd)


def consolidate(manifest: str) -> List[Dict[str, Any]]:
    """Merge the part files into ``manifest`` (atomically), then delete them; returns the merged rows.

    Call it from one process only, while no rank is appending (rank 0 before or after a run). Idempotent: a
    crash between the rename and the deletions merges the same rows again next time.
    """
    parts = part_paths(manifest)
    rows = merge_rows(read_rows(manifest), *(read_rows(p) for p in parts))
    if parts or os.path.isfile(manifest):
        write_rows(manifest, rows)
    for part in parts:
        os.remove(part)
    return rows


def is_done(row: Optional[Mapping[str, Any]]) -> bool:
    """Whether a row says its file was stabilised and its output is still there."""
    return bool(row) and row.get("status") == DONE and isinstance(row.get("output"), str) \
        and os.path.isfile(row["output"])


# ----------------------------------------------------------------------------------------------------------------
# the files


def list_videos(inputs: Sequence[str], output_dir: str) -> List[Dict[str, Any]]:
    """The items ``{"index", "input", "output"}`` of ``inputs`` (files, or folders read recursively for
    :data:`VIDEO_EXTENSIONS`), in order; a folder's files keep their relative paths under ``output_dir``.

    Raises:
        FileNotFoundError: an input does not exist.
        ValueError: no inputs, or two inputs would be written to the same output.
    """
    pairs = []
    for name in inputs:
        if os.path.isdir(name):
            found = []
            for root, dirs, files in os.walk(name):
                dirs.sort()
                found += [os.path.join(root, f) for f in sorted(files) if f.lower().endswith(VIDEO_EXTENSIONS)]
            pairs += [(path, os.path.relpath(path, name)) for path in found]
        elif os.path.exists(name):
            pairs.append((name, os.path.basename(name)))
        else:
            raise FileNotFoundError(f"{name}: no such file or folder")
    if not pairs:
        raise ValueError("no input videos")
    items, taken = [], {}
    for path, relative in pairs:
        stem, ext = os.path.splitext(relative)
        output = os.path.abspath(os.path.join(output_dir, stem + (ext if ext.lower() in OUTPUT_EXTENSIONS else ".mp4")))
        source = os.path.abspath(path)
        if output in taken and taken[output] != source:
            raise ValueError(f"{taken[output]} and {source} would both be written to {output}; rename one")
        if output not in taken:
            taken[output] = source
            items.append({"index": len(items), "input": source, "output": output})
    return items


class VideoFiles(Dataset):
    """A dataset of whole videos: item ``i`` is ``{"index", "input", "output"}`` (paths, not frames)."""

    def __init__(self, items: Sequence[Dict[str, Any]]) -> None:
        self.items = list(items)

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, index: int) -> Dict[str, Any]:
        return self.items[index]


def first_item(batch: List[Dict[str, Any]]) -> Dict[str, Any]:
    """The collate function of one-item batches: the item itself (a module-level function: picklable)."""
    return batch[0]


def manifest_path(output_dir: str, manifest: Optional[str] = None) -> str:
    """``manifest`` if given, else ``OUTPUT_DIR/manifest.jsonl``."""
    return os.path.abspath(manifest if manifest is not None else os.path.join(output_dir, MANIFEST_NAME))


class VideoFilesDataModule(L.LightningDataModule):
    """The video files still to stabilise, one per batch.

    At ``setup``, rank 0 merges the manifest's part files (a killed run's rows), drops the files that are done,
    and broadcasts the list, so that every rank shards the same list.

    Args:
        inputs: video files, or folders (read recursively).
        output_dir: where the outputs go; a folder's files keep their relative paths.
        manifest: the manifest file (default ``OUTPUT_DIR/manifest.jsonl``).
        skip_done: skip the files the manifest says are done and whose output exists (resume); ``False``
            redoes every file.
    """

    def __init__(self, inputs: List[str], output_dir: str, manifest: Optional[str] = None,
                 skip_done: bool = True) -> None:
        super().__init__()
        self.inputs = list(inputs)
        self.output_dir = output_dir
        self.manifest = manifest_path(output_dir, manifest)
        self.skip_done = skip_done
        self.pending: Optional[List[Dict[str, Any]]] = None
        self.num_skipped = 0
        self.all_inputs: List[str] = []  # every input of the run, pending or done (after setup)

    def _pending(self) -> tuple:
        items = list_videos(self.inputs, self.output_dir)
        rows = {row["input"]: row for row in consolidate(self.manifest)}
        pending = [item for item in items if not (self.skip_done and is_done(rows.get(item["input"])))]
        return pending, len(items) - len(pending), [item["input"] for item in items]

    def setup(self, stage: str) -> None:
        if stage != "predict":
            raise ValueError(f"VideoFilesDataModule only predicts, not {stage}")
        trainer = self.trainer
        if trainer is None or trainer.world_size == 1:
            self.pending, self.num_skipped, self.all_inputs = self._pending()
            return
        found = self._pending() if trainer.global_rank == 0 else None
        self.pending, self.num_skipped, self.all_inputs = trainer.strategy.broadcast(found, src=0)

    def predict_dataloader(self) -> DataLoader:
        if self.pending is None:
            self.setup("predict")
        items = list(self.pending)
        world = self.trainer.world_size if self.trainer is not None else 1
        items += [dict(PLACEHOLDER) for _ in range(max(0, world - len(items)))]
        return DataLoader(VideoFiles(items), batch_size=1, shuffle=False, num_workers=0, collate_fn=first_item)


# ----------------------------------------------------------------------------------------------------------------
# the module


class BatchStabilizeModule(L.LightningModule):
    """Stabilise one video file per predict step; the step returns the file's manifest row.

    No weights of its own: the stabiliser is built per file (it depends on the video's frame rate and size).

    Args:
        method: the stabilisation system (``stn-stab stabilize --method``; ``None``: its default).
        filter_name: path filter of the ``*-filter`` methods, or ``auto`` (``--filter``).
        level: filter level (``--level``).
        crop: border crop ratio (``--crop``).
        crf: H.264 quality (``--crf``).
        lag_motion: ``direct`` or ``chained`` (``--lag-motion``).
        keyframe_interval: ``--keyframe-interval``.
        still_camera: ``auto``, ``on`` or ``off`` (``--still-camera``).
        full_frame: ``auto``, ``on`` or ``off`` (``--full-frame``).
        refine: network refinement steps (``--refine``).
        weights: localisation weights (``--weights``).
        frame_batch_size: frames per render batch (``--batch-size``).
        frame_cache_mb: ``--frame-cache-mb``.
        device: the stabiliser's torch device; ``None``: the rank's device (``cuda:LOCAL_RANK`` with
            ``accelerator: gpu``, else ``cpu``), so each rank estimates motion on its own GPU.
        torch_threads: torch intra-op threads per rank (``None``: Lightning's choice, cores / processes). The
            outputs are byte-identical across process counts only with the same value (``1`` is safe).
    """

    def __init__(self, method: Optional[str] = None, filter_name: Optional[str] = None, level: Optional[float] = None,
                 crop: Optional[float] = None, crf: Optional[int] = None, lag_motion: Optional[str] = None,
                 keyframe_interval: Optional[int] = None, still_camera: Optional[str] = None,
                 full_frame: Optional[str] = None, refine: Optional[int] = None, weights: Optional[str] = None,
                 frame_batch_size: Optional[int] = None, frame_cache_mb: Optional[int] = None,
                 device: Optional[str] = None, torch_threads: Optional[int] = None) -> None:
        super().__init__()
        if torch_threads is not None and torch_threads < 1:
            raise ValueError(f"torch_threads must be >= 1, got {torch_threads}")
        self.save_hyperparameters()
        self.options: Dict[str, Any] = {
            "method": method, "filter_name": filter_name, "level": level, "crop": crop, "crf": crf,
            "lag_motion": lag_motion, "keyframe_interval": keyframe_interval, "still_camera": still_camera,
            "full_frame": full_frame, "refine": refine, "weights": weights, "batch_size": frame_batch_size,
            "frame_cache_mb": frame_cache_mb}
        self.stabilizer_device = device
        self.torch_threads = torch_threads
        self.seen: set = set()

    def setup(self, stage: str) -> None:
        # after the strategy has set its own count (cores / processes on the CPU)
        if self.torch_threads is not None:
            torch.set_num_threads(self.torch_threads)

    def file_options(self) -> Dict[str, Any]:
        """The options of :func:`stabilize_one`, with the device of this rank."""
        device = self.stabilizer_device if self.stabilizer_device is not None else str(self.device)
        return dict(self.options, device=device)

    def predict_step(self, item: Dict[str, Any], batch_idx: int = 0) -> Optional[Dict[str, Any]]:
        """Stabilise ``item["input"]`` into ``item["output"]``; returns its manifest row (``None`` for a
        placeholder, or an item this process has done already)."""
        if item["input"] is None or item["index"] in self.seen:
            return None
        self.seen.add(item["index"])
        start = time.perf_counter()
        try:
            os.makedirs(os.path.dirname(os.path.abspath(item["output"])), exist_ok=True)  # subfolders too
            result = stabilize_one(item["input"], item["output"], self.file_options())
        except Exception as err:  # noqa: BLE001 - one file's failure is recorded, the others go on
            result = {"status": FAILED, "frames": None, "seconds": round(time.perf_counter() - start, 3),
                      "crop": None, "warnings": [], "error": f"{type(err).__name__}: {' '.join(str(err).split())}"}
        return {"input": item["input"], "output": item["output"], **result}
