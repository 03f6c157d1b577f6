import os
import sys

import pytest
import torch

from stn_stab.evaluation.process import ProcessStats, run_measured


class TestRunMeasured:
    def test_exit_code_and_stderr(self):
        stats = run_measured([sys.executable, "-c", "import sys; sys.stderr.write('boom\\n'); sys.exit(3)"])
        assert isinstance(stats, ProcessStats)
        assert stats.returncode == 3
        assert stats.stderr.strip() == "boom"
        assert stats.wall_s > 0

    def test_peak_rss_is_the_commands_not_this_processes(self):
        ballast = torch.ones(50_000_000)  # 200 MB here: must not show in the child's peak
        small = run_measured(["true"])
        touch_120_mb = "b = bytearray(120 * 2 ** 20); b[::4096] = b'x' * len(b[::4096])"
        big = run_measured([sys.executable, "-S", "-c", touch_120_mb])
        del ballast
        assert small.peak_rss_mb < 50
        assert 120 <= big.peak_rss_mb < 180

    def test_a_stop_signal_stops_the_command_too(self, tmp_path):
        # SIGTERM to the evaluation (stn_stab.cli._command.Terminated) must not leave a peer running
        import signal
        import threading
        import time

        from stn_stab.cli._command import Terminated, stop_signals_raise

        marker = tmp_path / "still running"
        code = f"import time; time.sleep(3); open({str(marker)!r}, 'w').close()"
        timer = threading.Timer(0.5, lambda: os.kill(os.getpid(), signal.SIGTERM))
        start = time.perf_counter()
        with stop_signals_raise(), pytest.raises(Terminated):
            timer.start()
            run_measured([sys.executable, "-S", "-c", code])
        assert time.perf_counter() - start < 2.5
        time.sleep(3.5)
        assert not marker.exists()

    def test_cwd_and_env(self, tmp_path):
        code = "import os; open('here.txt', 'w').write(os.environ['STN_TEST_VALUE'])"
        stats = run_measured([sys.executable, "-c", code], env={"STN_TEST_VALUE": "42"}, cwd=str(tmp_path))
        assert stats.returncode == 0
        assert (tmp_path / "here.txt").read_text() == "42"

    def test_missing_program(self, tmp_path):
        with pytest.raises(FileNotFoundError):
            run_measured([os.path.join(str(tmp_path), "no-such-program")])
        with pytest.raises(ValueError):
            run_measured([])
