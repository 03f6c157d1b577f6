"""Decoded frames kept between two passes over a video, up to a memory budget (PyAV; no torch).

The CLI reads its input twice: the motion pass, then the render pass. Decoding a 720p H.264 frame costs about
3 ms of a core, so a short clip's second decode is ~0.9 s of a 10 s 720p clip's ~6.5 s on 2 cores. The
motion pass's decoder can instead keep each decoded :class:`av.VideoFrame` (its buffers are reference-counted:
keeping one copies nothing) and the render pass converts those. A video that does not fit the budget is
decoded twice as before: the cache drops everything the moment it would exceed ``max_bytes``, so memory is
bounded by the budget whatever the video's length.
"""

import threading
from typing import Iterator, List, Optional

import av

from stn_stab.io.decoding import check_int


def frame_bytes(frame: "av.VideoFrame") -> int:
    """Bytes of ``frame``'s planes (with their row padding): what keeping it holds in memory."""
    return sum(plane.buffer_size for plane in frame.planes)


class FrameCache:
    """Decoded frames of one pass, kept while their planes fit in ``max_bytes`` together.

    The decoding pass gives every frame in order to :meth:`add` and calls :meth:`finish` when it has decoded the
    whole video; a later pass that finds the cache :attr:`complete` takes the frames (:meth:`take`) instead of
    decoding them again. Adding a frame that would exceed the budget drops every kept frame (their memory is freed when
    nothing else holds them) and the cache stays empty from then on: :attr:`overflowed`.

    ``add`` / ``finish`` (the decoding thread) and ``complete`` / ``take`` (the consumer) may run in different
    threads.

    With ``expected_frames`` (the header's frame count), a video whose first frame says that it will not fit
    is not kept at all: a long video then holds no memory for a cache that would overflow anyway.

    Args:
        max_bytes: the budget; 0 keeps nothing.
        expected_frames: the video's frame count as far as it is known (``None``: unknown).

    Raises:
        TypeError, ValueError: ``max_bytes`` is not an int >= 0, ``expected_frames`` not an int >= 0.
    """

    def __init__(self, max_bytes: int, expected_frames: Optional[int] = None) -> None:
        self.max_bytes = check_int("max_bytes", max_bytes, 0)
        self.expected_frames = None if expected_frames is None else check_int("expected_frames", expected_frames, 0)
        self._frames: List[av.VideoFrame] = []
        self._nbytes = 0
        self._overflowed = False
        self._finished = False
        self._taken = False
        self._lock = threading.Lock()

    def add(self, frame: "av.VideoFrame") -> None:
        """Keep ``frame``, the next frame of the video, or overflow."""
        with self._lock:
            if self._overflowed or self._finished:
                return
            size = frame_bytes(frame)
            expected = size * self.expected_frames if self.expected_frames and not self._frames else 0
            if self._nbytes + size > self.max_bytes or expected > self.max_bytes:
                self._drop()
                self._overflowed = True
                return
            self._frames.append(frame)
            self._nbytes += size

    def finish(self) -> None:
        """Say that every frame of the video has been added."""
        with self._lock:
            self._finished = True

    @property
    def overflowed(self) -> bool:
        """Whether the frames exceeded the budget (nothing is kept then)."""
        return self._overflowed

    @property
    def complete(self) -> bool:
        """Whether the cache holds the whole video and has not been taken."""
        with self._lock:
            return self._holds_the_video()

    def _holds_the_video(self) -> bool:
        # with self._lock held
        return self._finished and not self._overflowed and not self._taken

    def _drop(self) -> None:
        # with self._lock held
        self._frames = []
        self._nbytes = 0

    @property
    def nbytes(self) -> int:
        """Bytes held now."""
        return self._nbytes

    def __len__(self) -> int:
        return len(self._frames)

    def take(self) -> Iterator["av.VideoFrame"]:
        """Hand the frames over in order, once: each is released by the cache as it is yielded.

        Raises:
            RuntimeError: the cache is not :attr:`complete` (still filling, overflowed, or taken already).
        """
        with self._lock:
            if not self._holds_the_video():
                raise RuntimeError("the frame cache is not complete: decode the video instead")
            self._taken = True
            frames, self._frames, self._nbytes = self._frames, [], 0
        return _release_as_yielded(frames)

    def clear(self) -> None:
        """Drop every kept frame (the cache is no longer complete)."""
        with self._lock:
            self._drop()
            self._taken = True


def _release_as_yielded(frames: List["av.VideoFrame"]) -> Iterator["av.VideoFrame"]:
    # reversed + pop: the list lets go of each frame as it is handed over, so the render pass frees the
    # cache progressively instead of holding all of it to the end
    frames.reverse()
    while frames:
        yield frames.pop()
