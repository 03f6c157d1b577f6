"""Many files in one run: a folder or a list of files into an output folder, one report per file.

One process loads torch and the network once for all the files; ``jobs > 1`` runs that many worker processes,
each with its share of the cores. A failed file is reported in its :class:`~stn_stab.pipeline.file.StabilizeReport`
and the others go on.
"""

import concurrent.futures
import multiprocessing
import os
import sys
import time
from typing import Any, Callable, List, Optional, Sequence, Tuple, Union

from stn_stab.io.errors import VideoError
from stn_stab.io.paths import SUPPORTED_OUTPUT_EXTENSIONS
from stn_stab.pipeline.errors import StabilizeError, one_line
from stn_stab.pipeline.options import StabilizeOptions

__all__ = ["VIDEO_EXTENSIONS", "batch_outputs", "expand_inputs", "stabilize_files", "summary_table"]

PathLike = Union[str, os.PathLike]
#: the files of an input folder that are taken as videos (by extension, case-insensitive)
VIDEO_EXTENSIONS = (".mp4", ".m4v", ".mov", ".mkv", ".avi", ".webm", ".mpg", ".mpeg", ".ts", ".mts", ".y4m")
USER_ERRORS = (VideoError, StabilizeError, OSError, ValueError)

_worker_estimators: dict = {}  # a worker process's loaded estimators, kept across its files


def expand_inputs(inputs: Sequence[PathLike]) -> List[str]:
    """The input files: each file as given, each folder's videos (:data:`VIDEO_EXTENSIONS`, not recursive) sorted
    by name.

    Raises:
        StabilizeError: no inputs, or a folder without videos.
    """
    files: List[str] = []
    for item in map(os.fspath, inputs):
        if os.path.isdir(item):
            found = sorted(os.path.join(item, name) for name in os.listdir(item)
                           if os.path.splitext(name)[1].lower() in VIDEO_EXTENSIONS
                           and os.path.isfile(os.path.join(item, name)))
            if not found:
                raise StabilizeError(f"{item}: is a folder with no video files ({', '.join(VIDEO_EXTENSIONS)})")
            files.extend(found)
        else:
            files.append(item)
    if not files:
        raise StabilizeError("no input files")
    return files


def output_name(input: str) -> str:
    """The output's file name for ``input``: its name, with ``.mp4`` where its extension is not an output one."""
    stem, ext = os.path.splitext(os.path.basename(input))
    return stem + (ext if ext.lower() in SUPPORTED_OUTPUT_EXTENSIONS else ".mp4")


def batch_outputs(inputs: Sequence[PathLike], out_dir: PathLike) -> List[Tuple[str, str]]:
    """``(input, output)`` of every input file (:func:`expand_inputs`), the outputs in ``out_dir``.

    Raises:
        StabilizeError: ``out_dir`` is a file, or two inputs would write the same output.
    """
    out_dir = os.fspath(out_dir)
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise StabilizeError(f"{out_dir}: not a folder; with several inputs, -o names the output folder")
    pairs = [(item, os.path.join(out_dir, output_name(item))) for item in expand_inputs(inputs)]
    seen = {}
    for item, out in pairs:
        if out in seen:
            raise StabilizeError(f"{seen[out]} and {item} would both be written to {out}; rename one")
        seen[out] = item
    return pairs


def _stabilize_one(input: str, output: str, options: StabilizeOptions, estimators: Optional[dict]) -> Any:
    """One file's report; a failure is its report's error (``"input"`` or ``"internal"``), not an exception."""
    from stn_stab.pipeline.file import StabilizeReport, collect_warnings, run_stabilize

    start = time.perf_counter()
    try:
        report, _ = collect_warnings(lambda: run_stabilize(input, output, options, estimators=estimators))
        return report
    except USER_ERRORS as err:
        kind, message = "input", one_line(err)
    except Exception as err:  # noqa: BLE001 - reported in the file's report; the other files go on
        kind, message = "internal", f"{type(err).__name__}: {one_line(err)}"
    return StabilizeReport(input=input, output=output, crop=options.crop, time_s=time.perf_counter() - start,
                           error=message, error_kind=kind)


def _worker_init(threads: int) -> None:
    import torch

    torch.set_num_threads(threads)


def _worker_run(input: str, output: str, options: StabilizeOptions) -> Any:
    return _stabilize_one(input, output, options, _worker_estimators)


def stabilize_files(inputs: Sequence[PathLike], out_dir: PathLike, options: Optional[StabilizeOptions] = None,
                    jobs: int = 1, skip_existing: bool = False, progress: bool = False,
                    on_report: Optional[Callable[[Any], None]] = None, **overrides: Any) -> List[Any]:
    """Stabilise many files into ``out_dir``, each as :func:`~stn_stab.pipeline.file.stabilize_file` would.

    Args:
        inputs: video files and folders (a folder's videos, :func:`expand_inputs`).
        out_dir: the output folder (made if missing); each output has its input's name (:func:`output_name`).
        options: the options of every file (``transforms`` and ``plot`` are refused: they name one file).
        jobs: files stabilised at once, each in a worker process of its own with ``cores / jobs`` torch threads.
        skip_existing: keep an output file that exists already (its report says ``skipped``), so a re-run
            resumes. Otherwise an existing output is that file's error unless ``options.overwrite``.
        progress: a progress bar over the files on stderr (the per-file bars are off).
        on_report: called with each file's report as it finishes.
        **overrides: options to change, by name.

    Returns:
        One :class:`~stn_stab.pipeline.file.StabilizeReport` per input file, in the order of the inputs; a
        failed file's has :attr:`~stn_stab.pipeline.file.StabilizeReport.error` set.

    Raises:
        TypeError: an override that is not an option.
        StabilizeError: bad options, no inputs, clashing output names; nothing has been written then.
    """
    from stn_stab.pipeline.file import StabilizeReport

    options = StabilizeOptions.make(options, **overrides)
    options.validate()
    if options.transforms or options.plot:
        raise StabilizeError("--transforms and --plot write one file: give one input")
    if jobs < 1:
        raise StabilizeError(f"--jobs must be >= 1, got {jobs}")
    pairs = batch_outputs(inputs, out_dir)
    os.makedirs(os.fspath(out_dir), exist_ok=True)
    options = StabilizeOptions.make(options, progress=False)
    reports: List[Any] = [None] * len(pairs)
    todo = []
    for index, (item, out) in enumerate(pairs):
        if skip_existing and os.path.isfile(out) and os.path.getsize(out) > 0:
            reports[index] = StabilizeReport(input=item, output=out, crop=options.crop, skipped=True)
        else:
            todo.append(index)
    from tqdm import tqdm

    with tqdm(total=len(pairs), initial=len(pairs) - len(todo), desc="files", unit="file", disable=not progress,
              leave=False, file=sys.stderr, dynamic_ncols=True) as bar:
        def done(index: int, report: Any) -> None:
            reports[index] = report
            bar.update(1)
            if on_report is not None:
                on_report(report)

        if jobs == 1 or len(todo) <= 1:
            estimators: dict = {}
            for index in todo:
                done(index, _stabilize_one(*pairs[index], options, estimators))
        else:
            _run_pool(pairs, todo, options, jobs, done)
    return reports


def _run_pool(pairs: List[Tuple[str, str]], todo: List[int], options: StabilizeOptions, jobs: int,
              done: Callable[[int, Any], None]) -> None:
    """The files of ``todo`` in ``jobs`` worker processes (spawned: no torch state is forked)."""
    workers = min(jobs, len(todo))
    threads = max(1, (os.cpu_count() or 1) // workers)
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(workers, mp_context=context, initializer=_worker_init,
                                                initargs=(threads,)) as pool:
        futures = {pool.submit(_worker_run, *pairs[index], options): index for index in todo}
        try:
            for future in concurrent.futures.as_completed(futures):
                done(futures[future], future.result())
        except BaseException:
            for future in futures:
                future.cancel()
            raise


def _damage(report: Any) -> str:
    """The input's damage the run met: damaged packets skipped, frames missing ("-" for none)."""
    parts = []
    if getattr(report, "skipped_packets", 0):
        parts.append(f"{report.skipped_packets} skipped")
    if getattr(report, "missing_frames", 0):
        parts.append(f"{report.missing_frames} missing")
    return ", ".join(parts) or "-"


def summary_table(reports: Sequence[Any]) -> str:
    """One line per file: frames, wall time, output size (after the crop), the input's damage (packets skipped,
    frames missing), warnings or the error; then totals."""
    rows = [("file", "frames", "time (s)", "crop", "damage", "status")]
    for r in reports:
        if r.skipped:
            status = "skipped (exists)"
        elif r.error is not None:
            status = f"FAILED: {r.error}"
        else:
            status = "ok" if not r.warnings else f"ok, {len(r.warnings)} warning(s): {r.warnings[0]}"
        crop = f"{r.crop:g} -> {r.size_out[0]}x{r.size_out[1]}" if r.ok and not r.skipped else "-"
        rows.append((os.path.basename(r.input), str(r.frames) if r.ok and not r.skipped else "-",
                     f"{r.time_s:.2f}" if not r.skipped else "-", crop, _damage(r), status))
    failed = sum(1 for r in reports if not r.ok)
    skipped = sum(1 for r in reports if r.skipped)
    total = sum(r.time_s for r in reports)
    widths = [max(len(row[i]) for row in rows) for i in range(5)]
    lines = ["  ".join(cell.ljust(width) for cell, width in zip(row[:5], widths, strict=True)) + "  " + row[5]
             for row in rows]
    lines.append(f"{len(reports)} file(s): {len(reports) - failed - skipped} stabilised, {skipped} skipped, "
                 f"{failed} failed; {total:.2f} s of file work")
    return "\n".join(lines)
