import threading

import pytest

from stn_stab.io.prefetch import prefetch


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

        def source():
            try:
                yield from range(1000)
            finally:
                closed.set()

        for item in prefetch(source(), depth=2):
            if item == 3:
                break
        assert closed.wait(5.0)

    def test_bad_depth(self):
        with pytest.raises(ValueError):
            next(prefetch([1], depth=0))
