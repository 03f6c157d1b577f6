"""Run a command as a child process and measure it: wall time and peak resident memory (RSS).

The peak comes from the kernel's own accounting (``os.wait4``'s ``ru_maxrss``: the largest RSS of the process
or of any descendant it waited for), taken by a small launcher (``python -S``) that forks and executes the
command. Measuring the command from this process directly would be wrong: a child forked from a large
process (this one holds torch and the clips) starts with that process's pages mapped, and Linux carries
that high-water mark across ``exec``. The launcher's own few MiB are the floor of the measurement. The wall
time is taken inside the launcher too, from fork to exit, so its start-up is not counted.

Where ``os.fork`` does not exist (Windows) the command runs directly and the peak is NaN.
"""

import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from typing import Dict, NamedTuple, Optional, Sequence

__all__ = ["ProcessStats", "run_measured"]

# argv: RESULT_FILE COMMAND...; writes "wall_s max_rss exit_code" (max_rss in KiB, bytes on macOS)
_LAUNCHER = r"""
import os, signal, sys, time
result, command = sys.argv[1], sys.argv[2:]
start = time.perf_counter()
pid = os.fork()
if pid == 0:
    try:
        os.execvp(command[0], command)
    except OSError as err:
        os.write(2, ("cannot run %s: %s\n" % (command[0], err)).encode())
    os._exit(127)
signal.signal(signal.SIGTERM, lambda *_: os.kill(pid, signal.SIGTERM))
signal.signal(signal.SIGINT, lambda *_: os.kill(pid, signal.SIGINT))
while True:
    try:
        _, status, usage = os.wait4(pid, 0)
        break
    except InterruptedError:
        continue
wall = time.perf_counter() - start
with open(result, "w") as fh:
    fh.write("%r %d %d" % (wall, usage.ru_maxrss, os.waitstatus_to_exitcode(status)))
"""


class ProcessStats(NamedTuple):
    """What :func:`run_measured` measured about one command.

    Attributes:
        wall_s: seconds from start to exit.
        peak_rss_mb: peak resident memory in MiB (NaN where the platform cannot tell).
        returncode: exit status (negative: killed by that signal).
        stderr: what the command wrote to stderr (its last 20,000 characters).
    """

    wall_s: float
    peak_rss_mb: float
    returncode: int
    stderr: str


def run_measured(cmd: Sequence[str], env: Optional[Dict[str, str]] = None, cwd: Optional[str] = None) -> ProcessStats:
    """Run ``cmd`` to completion (stdin empty, stdout discarded) and measure it.

    Args:
        cmd: the program and its arguments.
        env: variables added to (or replacing those of) this process's environment.
        cwd: working folder of the command.

    Returns:
        :class:`ProcessStats`.

    Raises:
        FileNotFoundError: the program does not exist.
    """
    if not cmd:
        raise ValueError("empty command")
    if shutil.which(cmd[0], path=None if os.sep not in cmd[0] else "") is None and not os.path.isfile(cmd[0]):
        raise FileNotFoundError(f"{cmd[0]}: program not found")
    full_env = dict(os.environ)
    full_env.update(env or {})
    measured = hasattr(os, "fork") and hasattr(os, "wait4")
    with tempfile.TemporaryDirectory(prefix="stn_stab-run-") as folder:
        result = os.path.join(folder, "result")
        argv = [sys.executable, "-S", "-c", _LAUNCHER, result, *cmd] if measured else list(cmd)
        with open(os.path.join(folder, "stderr"), "w+b") as err:
            start = time.perf_counter()
            proc = subprocess.Popen(argv, env=full_env, cwd=cwd, stdin=subprocess.DEVNULL,
                                    stdout=subprocess.DEVNULL, stderr=err)
            try:
                proc.wait()
            except BaseException:  # Ctrl-C, a stop signal (stn_stab.cli._command.Terminated)...
                proc.terminate()  # the launcher passes it on to the command
                proc.wait()
                raise
            wall, peak, code = time.perf_counter() - start, math.nan, proc.returncode
            err.seek(0)
            stderr = err.read().decode("utf-8", errors="replace")[-20000:]
        if measured and os.path.isfile(result):
            with open(result) as fh:
                wall_text, rss_text, code_text = fh.read().split()
            wall, code = float(wall_text), int(code_text)
            peak = int(rss_text) / (2.0 ** 20 if sys.platform == "darwin" else 1024.0)  # bytes / KiB
    return ProcessStats(wall, peak, int(code), stderr)
