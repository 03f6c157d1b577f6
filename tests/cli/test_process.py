"""The command line's process-wide settings (:mod:`stn_stab.cli.process`), checked in fresh interpreters."""

import os
import subprocess
import sys

import pytest

from stn_stab.cli import process

_PROBE = """
import sys
from stn_stab.cli.process import tune_command_line_process
tune_command_line_process()
import numpy  # OpenBLAS starts its thread pool here unless told not to
status = dict(line.split(":", 1) for line in open("/proc/self/status") if ":" in line)
print(status.get("THP_enabled", "?").strip(), status["Threads"].strip(), sep=",")
"""


def _run_probe(helpers, **env_overrides: str) -> str:
    env = helpers.subprocess_env(**env_overrides)
    if "OPENBLAS_NUM_THREADS" not in env_overrides:
        env.pop("OPENBLAS_NUM_THREADS", None)
    proc = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.strip()


linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc and prctl are Linux's")


def _numpy_uses_openblas() -> bool:
    import numpy

    try:
        return "openblas" in numpy.__config__.CONFIG["Build Dependencies"]["blas"]["name"].lower()
    except (AttributeError, KeyError, TypeError):
        return False


class TestTuneCommandLineProcess:
    @linux_only
    def test_no_huge_pages_and_no_blas_threads(self, helpers):
        thp_enabled, threads = _run_probe(helpers).split(",")
        if thp_enabled != "?":  # the field exists since Linux 5.0
            assert thp_enabled == "0"
        assert threads == "1"

    @linux_only
    def test_the_users_blas_threads_win(self, helpers):
        if not _numpy_uses_openblas():  # another BLAS (MKL, ...) may start no threads at import
            pytest.skip("numpy is not built with OpenBLAS")
        _, threads = _run_probe(helpers, OPENBLAS_NUM_THREADS="2").split(",")
        assert int(threads) >= 2

    def test_sets_blas_threads_only_by_default(self, monkeypatch):
        monkeypatch.setattr(process, "disable_transparent_huge_pages", lambda: True)
        monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
        process.tune_command_line_process()
        assert os.environ["OPENBLAS_NUM_THREADS"] == "1"
        monkeypatch.setenv("OPENBLAS_NUM_THREADS", "3")
        process.tune_command_line_process()
        assert os.environ["OPENBLAS_NUM_THREADS"] == "3"


class TestDisableTransparentHugePages:
    def test_false_off_linux(self, monkeypatch):
        monkeypatch.setattr(process.sys, "platform", "darwin")
        assert process.disable_transparent_huge_pages() is False

    @linux_only
    def test_true_on_linux(self):
        # the flag is harmless for the test process: only new mappings are affected, and only their page size
        assert process.disable_transparent_huge_pages() is True
