"""Run one of the project's stabilisers (:data:`stn_stab.systems.METHODS`) the way a user does: through
``stn-stab stabilize``.

By default each run is its own process (``python -m stn_stab stabilize IN -o OUT --method M --quiet``), so
its wall time covers what a user waits for (Python start-up, model load, both passes, encoding) and its
peak RSS is its own, like the FFmpeg peers'. ``in_process=True`` calls the same CLI code
(:func:`stn_stab.cli.stabilize.main`) inside this process instead: faster (no start-up), but the time then
excludes the start-up and no peak RSS is measured.
"""

import contextlib
import io
import math
import os
import sys
import time
from typing import Dict, List

import torch

import stn_stab
from stn_stab.evaluation.process import ProcessStats, run_measured

__all__ = ["ours_command", "run_ours", "thread_env"]

_PACKAGE_PARENT = os.path.dirname(os.path.dirname(os.path.abspath(stn_stab.__file__)))


def ours_command(method: str, inp: str, out: str) -> List[str]:
    """The ``stn-stab stabilize`` arguments (without the program) of one run; defaults for everything else
    (``--crop 0.1``, ``--crf 18``, ``--refine 0``, CPU)."""
    return ["stabilize", inp, "-o", out, "--method", method, "--quiet"]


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
    args = ours_command(method, inp, out)
    if not in_process:
        return run_measured([sys.executable, "-m", "stn_stab", *args], env=thread_env(threads))
    from stn_stab.cli import stabilize

    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    err = io.StringIO()
    start = time.perf_counter()
    try:
        with contextlib.redirect_stderr(err):
            code = stabilize.main(args[1:])
    finally:
        torch.set_num_threads(previous)
    return ProcessStats(time.perf_counter() - start, math.nan, code, err.getvalue()[-20000:])
