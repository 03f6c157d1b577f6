"""Decode ahead in a background thread, so that decoding overlaps the torch work and the encoder."""

import queue
import threading
from typing import Iterable, Iterator, TypeVar

T = TypeVar("T")
_DONE = object()


def prefetch(items: Iterable[T], depth: int = 2) -> Iterator[T]:
    """Yield ``items`` in order while a daemon thread produces up to ``depth`` of them ahead.

    FFmpeg (PyAV) and torch both release the GIL, so a decoding thread runs alongside the caller.
    Memory grows by at most ``depth`` items. An exception in the producer is re-raised in the caller at the
    point it would have occurred; closing the generator early stops the producer.
    """
    if depth < 1:
        raise ValueError(f"depth must be >= 1, got {depth}")
    buffer: queue.Queue[object] = queue.Queue(maxsize=depth)
    stop = threading.Event()

    source = iter(items)

    def produce() -> None:
        try:
            for item in source:
                while not stop.is_set():
                    try:
                        buffer.put(item, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            buffer.put(_DONE)
        except BaseException as err:  # noqa: BLE001 - handed to the consumer
            buffer.put(err)
        finally:
            close = getattr(source, "close", None)
            if close is not None:
                close()  # e.g. a reader generator closes its container

    thread = threading.Thread(target=produce, name="stn_stab-prefetch", daemon=True)
    thread.start()
    try:
        while True:
            item = buffer.get()
            if item is _DONE:
                return
            if isinstance(item, BaseException):
                raise item
            yield item  # type: ignore[misc]
    finally:
        stop.set()
        thread.join(timeout=5.0)
