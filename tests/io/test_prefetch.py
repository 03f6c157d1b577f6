import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from stn_stab.io.prefetch import Prefetcher, prefetch


def counting_to_1000(closed: threading.Event):
    """0..999, setting ``closed`` when the generator is closed or done."""
    try:
        yield from range(1000)
    finally:
        closed.set()


class TestPrefetch:
    def test_order_and_completeness(self):
        assert list(prefetch(range(50), depth=3)) == list(range(50))

    def test_runs_ahead_in_another_thread(self):
        threads = []

        def source():
            for i in range(4):
                threads.append(threading.current_thread().name)
                yield i

        assert list(prefetch(source())) == [0, 1, 2, 3]
        assert set(threads) == {"stn_stab-prefetch"}

    def test_producer_error_is_raised_in_order(self):
        def source():
            yield 1
            yield 2
            raise RuntimeError("decode failed")

        got = []
        with pytest.raises(RuntimeError, match="decode failed"):
            for item in prefetch(source()):
                got.append(item)
        assert got == [1, 2]

    def test_early_stop_closes_the_source(self):
        closed = threading.Event()
        source = counting_to_1000(closed)
        for item in prefetch(source, depth=2):
            if item == 3:
                break
        assert closed.wait(5.0)

    def test_bad_depth(self):
        with pytest.raises(ValueError):
            next(prefetch([1], depth=0))


class TestPrefetcher:
    def test_produces_before_the_iteration_starts(self):
        produced = threading.Event()

        def source():
            produced.set()
            yield from range(3)

        ahead = Prefetcher(source(), depth=4)
        assert produced.wait(5.0)  # nobody has iterated yet
        ahead._thread.join(5.0)
        assert ahead.produced_all
        assert list(ahead) == [0, 1, 2]

    def test_produced_all_is_false_while_items_remain(self):
        ahead = Prefetcher(iter(range(10)), depth=2)
        assert not ahead.produced_all  # 8 items cannot have been produced into a buffer of 2
        assert list(ahead) == list(range(10)) and ahead.produced_all

    def test_close_without_iterating_stops_and_closes_the_source(self):
        closed = threading.Event()
        source = counting_to_1000(closed)
        ahead = Prefetcher(source, depth=2)  # fills its buffer, then waits
        ahead.close()
        assert closed.wait(5.0)
        assert not ahead._thread.is_alive()

    def test_bad_depth(self):
        with pytest.raises(ValueError, match="depth"):
            Prefetcher([1], depth=0)


_INTERRUPTED_CONSUMER = """
import signal, sys, time
from stn_stab.io.prefetch import prefetch

class Stop(BaseException):  # what the CLI raises for SIGTERM (stn_stab.cli._command.Terminated)
    pass

def stop(signum, frame):
    raise Stop()

signal.signal(signal.SIGTERM, stop)

def slow():
    while True:
        time.sleep(1.0)  # a batch being decoded: closing waits for it
        yield 0

def run():
    frames = prefetch(slow(), depth=2)
    print("ready", flush=True)
    for _ in frames:
        time.sleep(10)  # the consumer's work: the first signal lands here, outside the generator

try:
    run()
except (KeyboardInterrupt, Stop):
    print("interrupted", flush=True)
time.sleep(0.3)  # the generator has been closed by now; a second signal went nowhere
print("done", flush=True)
"""


def _signal_twice(signum: int, gap_s: float) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    child = subprocess.Popen([sys.executable, "-c", _INTERRUPTED_CONSUMER], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert child.stdout.readline().strip() == "ready"
        time.sleep(1.3)  # the producer is inside its second item (1.0-2.0 s), the consumer in its work
        child.send_signal(signum)
        time.sleep(gap_s)  # the second signal comes while the prefetcher waits for its producer
        child.send_signal(signum)
        out, err = child.communicate(timeout=30)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    return subprocess.CompletedProcess(child.args, child.returncode, "ready\n" + out, err)


class TestSecondSignal:
    """A second SIGINT / SIGTERM shortly after the first does not escape from a prefetcher being closed."""

    @pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
    def test_twenty_ms_apart(self, signum):
        result = _signal_twice(signum, 0.02)
        assert result.stderr == "" and result.stdout == "ready\ninterrupted\ndone\n" and result.returncode == 0

    @pytest.mark.slow
    @pytest.mark.parametrize("gap_s", [0.0, 0.005, 0.05, 0.2, 0.6, 0.9])
    @pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
    def test_other_gaps(self, signum, gap_s):
        # a second signal that lands outside the prefetcher (before the script's except clause, or after the
        # close) is the script's to handle (the CLI's run_reporting_errors); the prefetcher never prints one
        result = _signal_twice(signum, gap_s)
        assert "Exception ignored" not in result.stderr and "prefetch" not in result.stderr

    def test_explicit_close_reraises_after_waiting(self, monkeypatch):
        # outside a generator's close, the interrupt is not lost: raised once the producer has stopped
        prefetcher = Prefetcher(iter(range(3)), depth=1)
        real_join = prefetcher._thread.join
        calls = []

        def interrupted_join(timeout=None):
            calls.append(timeout)
            if len(calls) == 1:
                raise KeyboardInterrupt
            real_join(timeout)

        monkeypatch.setattr(prefetcher._thread, "join", interrupted_join)
        with pytest.raises(KeyboardInterrupt):
            prefetcher.close()
        assert len(calls) >= 2 and not prefetcher._thread.is_alive()
