"""Decode ahead in a background thread, so that decoding overlaps the torch work and the encoder."""

import queue
import threading
import time
from typing import Generic, Iterable, Iterator, Optional, TypeVar

T = TypeVar("T")
_DONE = object()

#: longest wait for the producer on close (it checks for the stop between items, and while waiting for room)
CLOSE_TIMEOUT_S = 5.0


class Prefetcher(Generic[T]):
    """Produce ``items`` in a daemon thread, from construction on, up to ``depth`` of them ahead; iterate to
    get them in order.

    FFmpeg (PyAV), OpenCV and torch release the GIL, so a decoding thread runs alongside the caller. Memory
    grows by at most ``depth`` items. An exception in the producer is re-raised in the caller at the point it
    would have occurred. :meth:`close` (also at the end of the iteration) stops the producer; it closes
    ``items`` when that has a ``close`` (a reader generator closes its container).

    Raises:
        ValueError: ``depth < 1``.
    """

    def __init__(self, items: Iterable[T], depth: int = 2) -> None:
        if depth < 1:
            raise ValueError(f"depth must be >= 1, got {depth}")
        self._buffer: queue.Queue[object] = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self._produced_all = threading.Event()
        self._source = iter(items)
        self._thread = threading.Thread(target=self._produce, name="stn_stab-prefetch", daemon=True)
        self._thread.start()

    def _put(self, item: object) -> bool:
        # waits for room, but gives up once close() was called (there may be no consumer left)
        while not self._stop.is_set():
            try:
                self._buffer.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _produce(self) -> None:
        try:
            for item in self._source:
                if not self._put(item):
                    return
            self._produced_all.set()
            self._put(_DONE)
        except BaseException as err:  # noqa: BLE001 - handed to the consumer
            self._put(err)
        finally:
            close = getattr(self._source, "close", None)
            if close is not None:
                close()

    @property
    def produced_all(self) -> bool:
        """Whether the producer has produced every item (some may still wait in the buffer)."""
        return self._produced_all.is_set()

    def __iter__(self) -> Iterator[T]:
        try:
            while True:
                item = self._buffer.get()
                if item is _DONE:
                    return
                if isinstance(item, BaseException):
                    raise item
                yield item  # type: ignore[misc]
        except GeneratorExit:
            # closed, often by the garbage collector while an interrupt unwinds the caller: an exception raised
            # here could only be printed as "Exception ignored in: <generator ...>", so a second Ctrl-C or
            # SIGTERM that arrives while waiting for the producer is dropped (the first is already unwinding)
            self.close(interruptible=False)
            raise
        finally:
            self.close()

    def close(self, interruptible: bool = True) -> None:
        """Stop the producer and wait for it (at most :data:`CLOSE_TIMEOUT_S`); the items not taken are dropped.

        An exception a signal handler raises while waiting (``KeyboardInterrupt``, or a stop signal's) does not
        cut the wait short: the producer is still waited for, then the exception is re-raised, or dropped where
        ``interruptible`` is False (a generator being closed cannot raise). Safe to call more than once.
        """
        self._stop.set()
        deadline = time.monotonic() + CLOSE_TIMEOUT_S
        pending: Optional[BaseException] = None
        while self._thread.is_alive():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            try:
                self._thread.join(timeout=remaining)
            except BaseException as err:  # noqa: BLE001 - a signal's exception: re-raised after the wait
                pending = pending if pending is not None else err
        if pending is not None and interruptible:
            raise pending


def prefetch(items: Iterable[T], depth: int = 2) -> Iterator[T]:
    """Yield ``items`` in order while a daemon thread produces up to ``depth`` of them ahead.

    As :class:`Prefetcher`, but the thread starts only when the iteration does; closing the generator early
    stops the producer.
    """
    yield from Prefetcher(items, depth)
