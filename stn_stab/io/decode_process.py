"""Decode a video in a forked child process into shared memory: reading ahead without sharing the GIL (Linux).

The CLI decodes the motion pass's frames while torch loads (:mod:`stn_stab.motion_input`). In a thread of the
same process, the import and the decoding take turns at the GIL: the import slows down and only part of the
clip is decoded by the time it ends. In a child process, both run at full speed: the whole clip is decoded
before the import ends, and torch then has both cores from the motion pass's first batch.

The child writes each frame into a ring of slots in an anonymous shared mapping (not ``/dev/shm``, which
containers often keep small) and announces it on a pipe; the parent acknowledges each frame it is done with
on a second pipe, so the child is never more than ``ahead`` frames ahead. Optionally the child also keeps the
video's last frames in a second format, as many as fit ``tail_bytes``: the render pass's images, which it
then need not decode again (:class:`SharedFrameTail`, the role :class:`~stn_stab.io.frame_cache.FrameCache`
has within one process). Errors and warnings of the decoding reach the parent as if raised there.

A forked child has only the forking thread, so fork while no other thread holds a lock the child needs: the
CLI forks before torch loads and before any thread has started. OpenCV's thread pool is emptied around the
fork (the child would otherwise wait for workers it does not have), and each conversion uses a scaler of its
own (:class:`~stn_stab.io.decoding.FrameDecoder`), not PyAV's shared one. Where ``os.fork`` does not exist,
:func:`fork_available` is ``False`` and callers use a thread.
"""

import gc
import itertools
import mmap
import os
import pickle
import signal
import struct
import sys
import warnings
from typing import BinaryIO, Iterator, List, Optional, Tuple

import cv2
import numpy as np
from av.video.reformatter import VideoReformatter

from stn_stab.io.decoding import FrameDecoder

_FRAME, _DONE, _WARNING, _ERROR, _REPORT = b"f", b"d", b"w", b"e", b"r"
_ACK = b"a"
_HEADER = 16  # bytes: done flag, then the number of frames decoded (int64)
_PTS = 8  # bytes of each slot's timestamp (int64), before its image


def fork_available() -> bool:
    """Whether :class:`DecodingProcess` can run here (Linux: ``os.fork`` with the usual semantics)."""
    return hasattr(os, "fork") and sys.platform.startswith("linux")


def same_images(a: FrameDecoder, b: FrameDecoder) -> bool:
    """Whether two decoders give equal images and timestamps (their thread counts do not matter)."""
    return (a.config.path, a.config.pixel_format, a.config.shrink, a.config.max_frames) == \
        (b.config.path, b.config.pixel_format, b.config.shrink, b.config.max_frames)


class _Slots:
    """``count`` slots of ``(pts, image)`` in ``memory`` from byte ``offset`` on."""

    def __init__(self, memory: memoryview, offset: int, count: int, shape: Tuple[int, ...]) -> None:
        self.memory, self.offset, self.count, self.shape = memory, offset, count, shape
        self.image_bytes = int(np.prod(shape))
        self.stride = self.slot_bytes(shape)

    @staticmethod
    def slot_bytes(shape: Tuple[int, ...]) -> int:
        """Bytes of one slot holding an image of ``shape`` and its timestamp."""
        return _PTS + int(np.prod(shape))

    def write(self, index: int, image: np.ndarray, pts: int) -> None:
        start = self.offset + (index % self.count) * self.stride
        struct.pack_into("q", self.memory, start, pts)
        np.frombuffer(self.memory, np.uint8, self.image_bytes, start + _PTS).reshape(self.shape)[...] = image

    def read(self, index: int) -> Tuple[np.ndarray, int]:
        start = self.offset + (index % self.count) * self.stride
        image = np.frombuffer(self.memory, np.uint8, self.image_bytes, start + _PTS).reshape(self.shape)
        return image, struct.unpack_from("q", self.memory, start)[0]


class SharedFrameTail:
    """The last frames of a :class:`DecodingProcess`'s video in its ``tail_decoder``'s format.

    Frames :attr:`first_index` .. end of the video; :meth:`replay` gives the whole video's images again,
    decoding only the frames before those.
    """

    def __init__(self, decoder: FrameDecoder, slots: _Slots, num_frames: int) -> None:
        self.decoder = decoder
        self._slots = slots
        self.first_index = max(0, num_frames - slots.count)
        self._num_frames = num_frames

    def __len__(self) -> int:
        return self._num_frames - self.first_index

    def can_replay(self, decoder: FrameDecoder) -> bool:
        """Whether the kept images are those ``decoder`` gives."""
        return same_images(self.decoder, decoder)

    def replay(self, decoder: FrameDecoder) -> Iterator[Tuple[np.ndarray, int]]:
        """``(image, pts)`` of every frame, as iterating ``decoder`` gives them: the frames before the kept ones
        decoded (no seeking), then the kept ones (views of the shared memory: copy them to keep them).

        Raises:
            ValueError: ``decoder`` gives other images (:meth:`can_replay`).
        """
        if not self.can_replay(decoder):
            raise ValueError(f"the kept frames are {self.decoder.config}, not {decoder.config}")
        kept = (self._slots.read(index) for index in range(self.first_index, self._num_frames))
        return itertools.chain(decoder.decode_head(self.first_index), kept)


class DecodingProcess:
    """Iterate over ``decoder``'s ``(image, pts)``, decoded ahead in a forked child from construction on.

    An image is a view of the shared memory, valid until the next one is taken (copy it to keep it). An error
    of the decoding (e.g. :class:`~stn_stab.io.errors.CorruptVideoError`) is raised in the parent where the
    frame it concerns would have come, and its warnings are issued there too; the child's
    :class:`~stn_stab.io.decoding.DecodeReport` becomes ``decoder.last_report`` at the end. :meth:`close` (also at
    the end of the iteration, and as a context manager) ends the child.

    Args:
        decoder: the frames to give.
        ahead: slots of the ring: the child waits when the consumer is that many frames behind.
        tail_decoder: the same video in another format, of which the last frames are kept
            (:meth:`tail`); ``None``: keep none.
        tail_bytes: budget of the kept frames.

    Raises:
        ValueError: ``ahead < 1``, or a ``tail_decoder`` of another file.
        OSError: the child cannot be forked or the memory not mapped.
    """

    def __init__(self, decoder: FrameDecoder, ahead: int, tail_decoder: Optional[FrameDecoder] = None,
                 tail_bytes: int = 0) -> None:
        if ahead < 1:
            raise ValueError(f"ahead must be >= 1, got {ahead}")
        if tail_decoder is not None and tail_decoder.config.path != decoder.config.path:
            raise ValueError("the tail_decoder must read the same file")
        self.decoder = decoder
        self._tail_decoder = tail_decoder
        # the mapping is sized by the images: the motion slots at their shrunk size, plus the tail budget
        tail_shape = tail_decoder.image_shape if tail_decoder is not None else (0,)
        num_tail = tail_bytes // _Slots.slot_bytes(tail_shape) if tail_decoder is not None else 0
        frames_bytes = ahead * _Slots.slot_bytes(decoder.image_shape)
        self._mapping = mmap.mmap(-1, _HEADER + frames_bytes + num_tail * _Slots.slot_bytes(tail_shape))
        memory = memoryview(self._mapping)
        self._frames = _Slots(memory, _HEADER, ahead, decoder.image_shape)
        self._tail = _Slots(memory, _HEADER + frames_bytes, num_tail, tail_shape)
        notify_r, notify_w = os.pipe()
        ack_r, ack_w = os.pipe()
        # OpenCV's thread pool, once used, would be copied without its threads, and the child's first resize
        # (or reconfiguring the pool there) would wait for them forever: the parent empties it before forking
        # and the child, left with one thread, resizes on its own thread (one core: torch has the other)
        opencv_threads = cv2.getNumThreads()
        cv2.setNumThreads(1)
        self.pid = -1
        try:
            self.pid = os.fork()
        finally:
            if self.pid != 0:
                cv2.setNumThreads(opencv_threads)
        if self.pid == 0:  # the child: it never returns
            os.close(notify_r)
            os.close(ack_w)
            self._run_child(notify_w, ack_r)
        os.close(notify_w)
        os.close(ack_r)
        self._notices: BinaryIO = os.fdopen(notify_r, "rb")
        self._acks: BinaryIO = os.fdopen(ack_w, "wb", buffering=0)
        self._taken = 0
        self._ended = False

    # the child ----------------------------------------------------------------------------------------------

    def _run_child(self, notify_w: int, ack_r: int) -> None:
        # Garbage the parent had not collected yet is copied too. Collected here, a PyAV codec context in it would
        # join its decoding threads, which the child does not have, and wait forever (seen in the test suite):
        # the objects inherited are left to the parent, the child collects only its own.
        gc.freeze()
        code = 1
        try:
            signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and ends the child
            notices = os.fdopen(notify_w, "wb", buffering=0)
            acks = os.fdopen(ack_r, "rb")
            try:
                with warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always")
                    count = self._decode_into_memory(notices, acks)
                struct.pack_into("q", self._frames.memory, 8, count)
                self._frames.memory[0] = 1
                for warning in caught:
                    self._send(notices, _WARNING, (warning.category, str(warning.message)))
                self._send(notices, _REPORT, self.decoder.last_report)
                notices.write(_DONE)
                code = 0
            except BrokenPipeError:  # the parent is gone or stopped reading
                pass
            except BaseException as err:  # noqa: BLE001 - handed to the parent
                self._send(notices, _REPORT, self.decoder.last_report)
                self._send(notices, _ERROR, err)
        except BaseException:  # noqa: BLE001, S110 - nothing can be reported any more
            pass
        finally:
            os._exit(code)

    def _decode_into_memory(self, notices: BinaryIO, acks: BinaryIO) -> int:
        tail = _TailWriter(self._tail_decoder, self._tail) if self._tail.count else None
        count = 0
        for image, pts in self.decoder.decode(tail):  # type: ignore[arg-type] - add / finish, as a FrameCache
            if count >= self._frames.count and acks.read(1) != _ACK:  # wait for a free slot
                raise BrokenPipeError
            self._frames.write(count, image, pts)
            count += 1
            notices.write(_FRAME)
        return count

    @staticmethod
    def _send(notices: BinaryIO, kind: bytes, value: object) -> None:
        try:
            data = pickle.dumps(value)
        except Exception:  # noqa: BLE001 - an exception that does not pickle still reaches the parent
            data = pickle.dumps(RuntimeError(f"{type(value).__name__}: {value}"))
        notices.write(kind + struct.pack("q", len(data)) + data)

    # the parent ---------------------------------------------------------------------------------------------

    def __iter__(self) -> Iterator[Tuple[np.ndarray, int]]:
        try:
            while True:
                kind = self._notices.read(1)
                if kind == _FRAME:
                    image, pts = self._frames.read(self._taken)
                    self._taken += 1
                    yield image, pts
                    if not self._acks.closed:
                        self._release_slot()  # the consumer is back for the next one: this slot is free
                elif kind == _WARNING:
                    category, message = self._receive()
                    warnings.warn(message, category, stacklevel=2)
                elif kind == _REPORT:
                    self.decoder.last_report = self._receive()  # what the child's decoding found
                elif kind == _ERROR:
                    raise self._receive()
                elif kind == _DONE:
                    self._ended = True
                    return
                else:
                    raise RuntimeError(f"{self.decoder.config.path}: the decoding process ended unexpectedly")
        except GeneratorExit:  # closed by the garbage collector, maybe while an interrupt unwinds: cannot raise
            self.close(interruptible=False)
            raise
        finally:
            self.close()

    def _release_slot(self) -> None:
        try:
            self._acks.write(_ACK)
        except BrokenPipeError:  # the child has decoded everything and ended: it needs no more slots
            self._acks.close()

    def _receive(self):
        (size,) = struct.unpack("q", self._notices.read(8))
        return pickle.loads(self._notices.read(size))  # noqa: S301 - written by our own child

    @property
    def produced_all(self) -> bool:
        """Whether the child has decoded every frame (some may not have been taken yet)."""
        return bool(self._frames.memory[0])

    def tail(self) -> Optional[SharedFrameTail]:
        """The kept last frames, once the iteration has ended with the video's end; else ``None``."""
        if not (self._ended and self._tail.count):
            return None
        (count,) = struct.unpack_from("q", self._frames.memory, 8)
        return SharedFrameTail(self._tail_decoder, self._tail, count)

    def close(self, interruptible: bool = True) -> None:
        """End the child (at once, if it is still decoding) and wait for it; the images given stay valid.

        A signal's exception (a second Ctrl-C) while waiting does not leave the child unreaped: it is raised
        once the child is gone, or dropped where ``interruptible`` is False (a generator being closed).
        """
        if self.pid <= 0:
            return
        pending: Optional[BaseException] = None
        try:
            os.kill(self.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        while True:
            try:
                os.waitpid(self.pid, 0)
                break
            except ChildProcessError:
                break
            except BaseException as err:  # noqa: BLE001 - a signal's exception: raised once the child is reaped
                pending = pending if pending is not None else err
        self.pid = 0
        self._notices.close()
        try:
            self._acks.close()
        except BrokenPipeError:
            pass
        if pending is not None and interruptible:
            raise pending

    def __enter__(self) -> "DecodingProcess":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _TailWriter:
    """In the child: each decoded frame, as ``decoder`` converts it, into the ring of ``slots``
    (``FrameDecoder.decode``'s ``cache`` protocol: ``add`` each frame, ``finish``)."""

    def __init__(self, decoder: FrameDecoder, slots: _Slots) -> None:
        self.decoder, self.slots = decoder, slots
        self.count = 0
        self.previous: Optional[int] = None
        self.scaler = VideoReformatter()

    def add(self, frame) -> None:
        image, self.previous = self.decoder.convert_one(frame, self.previous, self.count, self.scaler)
        self.slots.write(self.count, image, self.previous)
        self.count += 1

    def finish(self) -> None:
        pass


__all__: List[str] = ["DecodingProcess", "SharedFrameTail", "fork_available", "same_images"]
