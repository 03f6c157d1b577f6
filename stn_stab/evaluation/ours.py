"""Run one of the project's stabilisers (:data:`stn_stab.systems.METHODS`) the way a user does: through
``stn-stab stabilize``.

By default each run is its own process (``python -m stn_stab stabilize IN -o OUT --method M --quiet``), so
its wall time covers what a user waits for (Python start-up, model load, both passes, encoding) and its
peak RSS is its own, like the FFmpeg peers'. ``in_process=True`` calls the same pipeline
(:func:`stn_stab.pipeline.stabilize_file`, with the command line's defaults) inside this process instead: faster
(no start-up), but the time then excludes the start-up and no peak RSS is measured.
"""

import math
import os
import sys
import time
import warnings
from typing import Dict, List

import torch

import stn_stab
from stn_stab.evaluation.process import ProcessStats, run_measured

__all__ = ["ours_command", "run_ours", "thread_env"]

_PACKAGE_PARENT = os.path.dirname(os.path.dirname(os.path.abspath(stn_stab.__file__)))


def ours_command(method: str, inp: str, out: str) -> List[str]:
    """The ``stn-stab stabilize`` arguments (without the program) of one run; defaults for everything else
    (``--crop 0.1``, ``--crf 18``, ``--refine 0``, CPU). ``-y``: the evaluation owns its output folder, and a
    re-run replaces its outputs."""
    return ["stabilize", inp, "-o", out, "--method", method, "--quiet", "-y"]


def thread_env(threads: int) -> Dict[str, str]:
    """Environment of a child run: ``threads`` for torch / OpenMP / MKL, and this very ``stn_stab`` importable."""
    python_path = os.environ.get("PYTHONPATH", "")
    return {"OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads),
            "PYTHONPATH": _PACKAGE_PARENT + (os.pathsep + python_path if python_path else "")}


def run_ours(method: str, inp: str, out: str, threads: int = 1, in_process: bool = False) -> ProcessStats:
    """Stabilise ``inp`` into ``out`` with ``method``; wall time, peak RSS, exit code and error text.

    Args:
        method: a name of :data:`stn_stab.systems.METHODS`.
        inp: input video.
        out: output video.
        threads: torch / OpenMP threads of the run.
        in_process: call the CLI code in this process (no peak RSS, NaN) instead of a child process.
    """
    if not in_process:
        args = ours_command(method, inp, out)
        return run_measured([sys.executable, "-m", "stn_stab", *args], env=thread_env(threads))
    from stn_stab.io.errors import VideoError
    from stn_stab.pipeline import StabilizeError, stabilize_file
    from stn_stab.pipeline.errors import one_line

    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    start = time.perf_counter()
    # exit codes and messages as the command line's (stn_stab.cli._command): 2 bad input, 1 internal error
    code, err = 0, ""
    try:
        with warnings.catch_warnings(record=True):  # the report has them
            report = stabilize_file(inp, out, method=method, overwrite=True)  # as ours_command's -y
        err = "".join(f"stn-stab: warning: {text}\n" for text in report.warnings)
    except (VideoError, StabilizeError, OSError, ValueError) as error:
        code, err = 2, f"stn-stab: error: {one_line(error)}"
    except Exception as error:  # noqa: BLE001 - a failed run is a result of the evaluation, not its end
        code, err = 1, f"stn-stab: internal error: {type(error).__name__}: {one_line(error)}"
    finally:
        torch.set_num_threads(previous)
    return ProcessStats(time.perf_counter() - start, math.nan, code, err)
