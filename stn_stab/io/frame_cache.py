"""The last decoded frames of one pass over a video, kept for the next pass within a memory budget (PyAV; no torch).

The CLI reads its input twice: the motion pass, then the render pass. Decoding is a sizeable part of a short clip's
run, so decoding it a second time is worth avoiding. The motion pass's decoder can instead keep each decoded
:class:`av.VideoFrame` (its buffers are reference-counted: keeping one copies nothing). The cache keeps the *last*
frames that fit the budget, dropping the oldest as new ones arrive. The render pass then decodes only the frames
before those again and converts the kept ones (:meth:`~stn_stab.io.decoding.FrameDecoder.replay`), with no seeking:
it stops decoding where the kept frames begin. A video that fits is decoded once; a longer one saves the decoding
of its last ``max_bytes`` of frames. The memory held is the budget (or the whole video, if smaller) whatever the
video's length; a budget sized from the input (:func:`frame_cache_budget`: a few seconds of its frames) is full for
every clip longer than that, so the peak memory does not grow with the length.
"""

import collections
import math
import threading
from typing import TYPE_CHECKING, Any, Deque, Iterator, Optional, Protocol, Tuple

import av
import av.error

from stn_stab.io.checks import check_int

if TYPE_CHECKING:
    import numpy as np

    from stn_stab.io.probe import VideoInfo


#: seconds of video the render pass's frame cache holds at most by default: short enough that a clip of ten
#: seconds fills it, so that the peak memory is the same for every length from there on
DEFAULT_CACHE_SECONDS = 5.0


def decoded_frame_bytes(info: "VideoInfo") -> int:
    """Bytes one decoded frame of ``info``'s video holds (its planes at the stored format; 2 bytes a sample
    above 8 bits), before row padding."""
    try:
        fmt = av.VideoFormat(info.pix_fmt, info.width, info.height)
        sample = 2 if info.bit_depth > 8 else 1
        # each component's samples, wherever they lie (planar, semi-planar NV12, packed RGB)
        return max(1, sample * sum(int(c.width) * int(c.height) for c in fmt.components))
    except (ValueError, av.error.FFmpegError):
        return info.width * info.height * 3


def frame_cache_budget(info: "VideoInfo", max_bytes: int, seconds: float = DEFAULT_CACHE_SECONDS,
                       frame_size: Optional[int] = None) -> int:
    """A frame cache's budget sized from the input: ``seconds`` of its frames, at most ``max_bytes``.

    A fixed budget makes the peak memory grow with the video's length until the cache is full (a short clip
    fills less of it than a long one); a budget of a few seconds of frames is full for every clip longer
    than that, so the peak is flat from there on, and smaller for small frames.

    Args:
        info: the input's :func:`~stn_stab.io.probe.probe_video`.
        max_bytes: the most the cache may hold (the user's limit).
        seconds: video time to hold, at ``info.fps`` (30 fps where it states none).
        frame_size: bytes of one kept frame, where the cache keeps another format than the decoded one (the
            decoding process keeps packed I420: ``width * height * 3 // 2``); default
            :func:`decoded_frame_bytes`.

    Returns:
        The budget in bytes, ``0 <= budget <= max_bytes``.

    Raises:
        ValueError: ``max_bytes`` or ``seconds`` is negative.
    """
    check_int("max_bytes", max_bytes, 0)
    if not seconds >= 0:
        raise ValueError(f"seconds must be >= 0, got {seconds}")
    fps = info.fps if 0 < info.fps <= 1000 else 30.0
    frames = max(1, math.ceil(fps * seconds))
    size = frame_size if frame_size is not None else decoded_frame_bytes(info)
    # row padding: FFmpeg pads each row of each plane (up to 64 bytes; much of a small frame's size)
    padding = size // 16 + 3 * 64 * info.height + 4096
    return min(max_bytes, frames * (size + padding))


class Replaying(Protocol):
    """A decoder that replays a cache (:class:`stn_stab.io.decoding.FrameDecoder`; named by its use, not
    imported: the decoder fills caches, so the cache module does not depend on it)."""

    def replay(self, cache: Any) -> Iterator[Tuple["np.ndarray", int]]: ...


def frame_bytes(frame: "av.VideoFrame") -> int:
    """Bytes of ``frame``'s planes (with their row padding): what keeping it holds in memory."""
    return sum(plane.buffer_size for plane in frame.planes)


class FrameCache:
    """The last decoded frames of one pass whose planes fit in ``max_bytes`` together.

    The decoding pass gives every frame in order to :meth:`add` and calls :meth:`finish` when it has decoded the
    whole video. Each added frame that does not fit pushes out the oldest kept ones, so the cache holds frames
    :attr:`first_index` .. end of the video. A later pass that finds the cache :attr:`complete` decodes frames
    ``0 .. first_index - 1`` and takes the rest (:meth:`take`) instead of decoding them again.

    ``add`` / ``finish`` (the decoding thread) and ``complete`` / ``take`` (the consumer) may run in different
    threads.

    Args:
        max_bytes: the budget; 0 keeps nothing.

    Raises:
        TypeError, ValueError: ``max_bytes`` is not an int >= 0.
    """

    def __init__(self, max_bytes: int) -> None:
        self.max_bytes = check_int("max_bytes", max_bytes, 0)
        self._frames: Deque[Tuple[av.VideoFrame, int]] = collections.deque()  # (frame, its bytes)
        self._nbytes = 0
        self._added = 0
        self._finished = False
        self._taken = False
        self._lock = threading.Lock()

    def add(self, frame: "av.VideoFrame") -> None:
        """Keep ``frame``, the next frame of the video, pushing out the oldest frames it has no room for."""
        with self._lock:
            if self._finished or self._taken:
                return
            self._added += 1
            size = frame_bytes(frame)
            self._frames.append((frame, size))
            self._nbytes += size
            while self._nbytes > self.max_bytes:
                self._nbytes -= self._frames.popleft()[1]  # the oldest is freed when nothing else holds it

    def finish(self) -> None:
        """Say that every frame of the video has been added."""
        with self._lock:
            self._finished = True

    @property
    def first_index(self) -> int:
        """Index in the video of the first kept frame: the frames before it were pushed out (or never fitted)."""
        with self._lock:
            return self._first_kept()

    @property
    def complete(self) -> bool:
        """Whether the whole video has been added (its tail is kept) and the frames have not been taken."""
        with self._lock:
            return self._holds_the_tail()

    def _first_kept(self) -> int:
        # with self._lock held
        return self._added - len(self._frames)

    def _holds_the_tail(self) -> bool:
        # with self._lock held
        return self._finished and not self._taken

    def _drop(self) -> None:
        # with self._lock held
        self._frames = collections.deque()
        self._nbytes = 0

    @property
    def nbytes(self) -> int:
        """Bytes held now."""
        return self._nbytes

    def __len__(self) -> int:
        return len(self._frames)

    def can_replay(self, decoder: Replaying) -> bool:
        """Whether :meth:`replay` can give ``decoder``'s images: always (the kept frames convert to any format)."""
        return True

    def replay(self, decoder: Replaying) -> Iterator[Tuple["np.ndarray", int]]:
        """``decoder``'s ``(image, pts)`` of the whole video again (:meth:`FrameDecoder.replay
        <stn_stab.io.decoding.FrameDecoder.replay>`); takes the kept frames."""
        return decoder.replay(self)

    def take(self) -> Tuple[int, Iterator["av.VideoFrame"]]:
        """Hand the kept frames over in order, once: each is released by the cache as it is yielded.

        Returns:
            :attr:`first_index` and the kept frames, the video's frames from that index to its end.

        Raises:
            RuntimeError: the cache is not :attr:`complete` (still filling, or taken already).
        """
        with self._lock:
            if not self._holds_the_tail():
                raise RuntimeError("the frame cache is not complete: decode the video instead")
            self._taken = True
            first, frames = self._first_kept(), self._frames
            self._drop()
        return first, _release_as_yielded(frames)

    def clear(self) -> None:
        """Drop every kept frame (the cache is no longer complete)."""
        with self._lock:
            self._drop()
            self._taken = True


def _release_as_yielded(frames: Deque[Tuple["av.VideoFrame", int]]) -> Iterator["av.VideoFrame"]:
    # popleft: the deque lets go of each frame as it is handed over, so the render pass frees the cache
    # progressively instead of holding all of it to the end
    while frames:
        yield frames.popleft()[0]
