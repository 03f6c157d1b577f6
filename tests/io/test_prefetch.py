import threading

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
