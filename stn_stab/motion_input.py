"""What the motion pass reads, and reading it ahead: the luma plane shrunk by an integer factor, decoded in a
process (Linux) or a thread of its own, with the last decoded frames that fit a budget kept for the render pass.

Torch-free (PyAV, numpy, OpenCV), so the command line starts it before torch has loaded: ``import torch``
takes 1.3-1.8 s of a 2-core machine's time while the other core would idle, and a 10 s 720p clip decodes in
about 1 s. A forked process (:class:`ProcessMotionInput`) decodes beside the import without sharing its GIL;
a thread (:class:`MotionInput`) is the fallback where there is no ``fork``.
"""

from typing import Optional, Union

from stn_stab.io.decode_process import DecodingProcess, SharedFrameTail, fork_available
from stn_stab.io.decoding import FrameDecoder, PathLike
from stn_stab.io.formats import output_pixel_format
from stn_stab.io.frame_cache import FrameCache, frame_cache_budget
from stn_stab.io.prefetch import Prefetcher
from stn_stab.io.probe import VideoInfo, probe_video

#: frames decoded ahead at most: enough to hold a 10 s clip, so that its decoding ends while torch loads. About
#: 100 KB each for 720p shrunk by 3 (30 MB), at most ~460 KB for a frame just too small to shrink (140 MB).
MOTION_AHEAD_FRAMES = 320

#: frames per batch of the motion pass at least: its frames are small (a 720p frame shrunk by 3 is ~100 KB), and
#: fewer, larger batches cut the network's and the refinement's per-call overhead
MOTION_BATCH_FRAMES = 32


def motion_shrink_factor(height: int, width: int, min_height: int = 240, min_width: int = 320) -> int:
    """The largest integer factor that keeps a ``height x width`` frame at least ``min_height x min_width``.

    The motion estimator works at 120 px of height; frames shrunk first by this factor (``VideoReader``'s
    ``shrink``: block means in C on uint8) keep at least twice that, so the estimator's own antialiased resize
    still does the final reduction, on 1/9 of the pixels of a 720p frame. 1 for frames already that small.
    """
    return max(1, min(height // min_height, width // min_width))


def motion_decoder(path: PathLike, info: Optional[VideoInfo] = None, strict: bool = False) -> FrameDecoder:
    """The motion pass's decoder of ``path``: the stored luma plane as it is, shrunk by
    :func:`motion_shrink_factor`, FFmpeg single-threaded (it runs on a core of its own beside torch).
    ``strict``: damage is an error (:class:`~stn_stab.io.decoding.FrameDecoder`'s ``strict``).

    Raises:
        VideoError: as :func:`~stn_stab.io.probe.probe_video`, when ``info`` is not given.
    """
    info = info if info is not None else probe_video(path, min_frames=0)
    return FrameDecoder(path, "luma", motion_shrink_factor(info.height, info.width), decode_threads=1, info=info,
                        strict=strict)


class MotionInput:
    """The motion pass's frames, decoded ahead in a daemon thread from construction on.

    Iterate over :attr:`frames` (``(image, pts)`` as :class:`~stn_stab.io.decoding.FrameDecoder` gives) once;
    :meth:`close` stops the thread (also usable as a context manager). With ``cache_bytes``, the last decoded
    frames that fit are also kept in :attr:`cache`, so that the render pass need not decode them again.

    Args:
        decoder: usually :func:`motion_decoder`.
        ahead: most frames decoded ahead of the consumer.
        cache_bytes: most bytes :attr:`cache` may hold (0: no cache, :attr:`cache` is ``None``); the budget is
            sized from the input within it (:func:`~stn_stab.io.frame_cache.frame_cache_budget`: a few seconds of
            its frames), so that the peak memory does not grow with the video's length.
    """

    def __init__(self, decoder: FrameDecoder, ahead: int = MOTION_AHEAD_FRAMES, cache_bytes: int = 0) -> None:
        self.decoder = decoder
        cache_bytes = frame_cache_budget(decoder.info, cache_bytes) if cache_bytes > 0 else 0
        self.cache: Optional[FrameCache] = FrameCache(cache_bytes) if cache_bytes > 0 else None
        self.frames = Prefetcher(decoder.decode(self.cache), depth=ahead)

    @classmethod
    def start(cls, path: PathLike, cache_bytes: int = 0, in_process: Optional[bool] = None,
              strict: bool = False) -> Optional[Union["MotionInput", "ProcessMotionInput"]]:
        """Start reading ``path`` ahead, or ``None`` when it cannot be probed.

        A speculative start, before the arguments have been checked: whoever consumes it reports the
        problems with the input (probing it again), so none is raised here. Call it before any other thread
        has started: by default it forks (:class:`ProcessMotionInput`) where that is possible.

        Args:
            path: the video.
            cache_bytes: budget of the frames kept for the render pass.
            in_process: ``True``: a :class:`ProcessMotionInput`; ``False``: a :class:`MotionInput` (a thread);
                ``None``: a process where :func:`~stn_stab.io.decode_process.fork_available`.
            strict: damage is an error (:func:`motion_decoder`).
        """
        try:
            decoder = motion_decoder(path, strict=strict)
            if in_process if in_process is not None else fork_available():
                return ProcessMotionInput(decoder, cache_bytes=cache_bytes)
            return cls(decoder, cache_bytes=cache_bytes)
        except Exception:  # noqa: BLE001 - reported by the run that follows, with its own checks
            return None

    def decoded_frames(self) -> Optional[FrameCache]:
        """The cache, once the motion pass has read the whole video (it holds the video's last frames that fitted;
        :meth:`~stn_stab.io.decoding.FrameDecoder.replay` decodes the others); else ``None``."""
        return self.cache if self.cache is not None and self.cache.complete else None

    @property
    def decoded_all(self) -> bool:
        """Whether every frame has been decoded (some may not have been taken yet)."""
        return self.frames.produced_all

    def close(self) -> None:
        """Stop decoding and drop the frames not taken."""
        self.frames.close()

    def __enter__(self) -> "MotionInput":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def renders_packed_i420(info: VideoInfo) -> bool:
    """Whether the CLI's render pass on the CPU reads this video as packed I420 planes (``yuv420p``) and encodes
    them as they are: an even-sized one whose output is 4:2:0 at 8 bits (:func:`~stn_stab.io.formats.
    output_pixel_format`). An odd-sized one, or one whose output keeps a finer chroma or more bits, is read in
    RGB."""
    return info.width % 2 == 0 and info.height % 2 == 0 and output_pixel_format(info).pix_fmt == "yuv420p"


def render_decoder(path: PathLike, info: VideoInfo) -> Optional[FrameDecoder]:
    """The images of the CLI's render pass on the CPU, packed I420 (``yuv420p``); ``None`` where that pass reads
    RGB (:func:`renders_packed_i420`)."""
    if not renders_packed_i420(info):
        return None
    return FrameDecoder(path, "yuv420p", info=info)


class ProcessMotionInput:
    """:class:`MotionInput`'s frames, decoded ahead in a forked child process from construction on
    (:class:`~stn_stab.io.decode_process.DecodingProcess`), with the same interface.

    An image is a view of shared memory, valid until the next one is taken. With ``cache_bytes``, the child
    also keeps the video's last frames in the render pass's format (:func:`render_decoder`) as they fit.

    Args:
        decoder: usually :func:`motion_decoder`.
        ahead: most frames decoded ahead of the consumer.
        cache_bytes: most bytes the kept frames may hold (0: none); sized from the input within it, as
            :class:`MotionInput`'s (packed I420 frames: ``width * height * 3 // 2`` bytes each).

    Raises:
        OSError: the process cannot be started.
    """

    def __init__(self, decoder: FrameDecoder, ahead: int = MOTION_AHEAD_FRAMES, cache_bytes: int = 0) -> None:
        self.decoder = decoder
        tail = render_decoder(decoder.config.path, decoder.info) if cache_bytes > 0 else None
        if tail is not None:
            info = decoder.info
            cache_bytes = frame_cache_budget(info, cache_bytes, frame_size=info.width * info.height * 3 // 2)
        self.process = DecodingProcess(decoder, ahead, tail, cache_bytes if tail is not None else 0)
        self.frames = self.process

    def decoded_frames(self) -> Optional[SharedFrameTail]:
        """The kept last frames, once the motion pass has read the whole video; else ``None``."""
        return self.process.tail()

    @property
    def decoded_all(self) -> bool:
        """Whether every frame has been decoded (some may not have been taken yet)."""
        return self.process.produced_all

    def close(self) -> None:
        """End the decoding process."""
        self.process.close()

    def __enter__(self) -> "ProcessMotionInput":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
