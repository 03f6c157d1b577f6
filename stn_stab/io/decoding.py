"""Decode a video file frame by frame into numpy arrays, with its timestamps (PyAV; no torch).

:class:`~stn_stab.io.video.VideoReader` batches these frames into tensors. The decoder itself needs only
PyAV, numpy and OpenCV, so it can start before torch has loaded (the CLI's motion pass does:
:mod:`stn_stab.motion_input`).
"""

import itertools
import math
import os
import warnings
from fractions import Fraction
from typing import TYPE_CHECKING, Iterable, Iterator, NamedTuple, Optional, Tuple, Union

import av
import av.error
import cv2
import numpy as np
from av.video.reformatter import VideoReformatter

from stn_stab.io.checks import check_int
from stn_stab.io.errors import CorruptVideoError
from stn_stab.io.probe import VideoInfo, ffmpeg_reason, open_input, probe_video, select_video_stream

if TYPE_CHECKING:
    from stn_stab.io.frame_cache import FrameCache

PathLike = Union[str, "os.PathLike[str]"]

#: What the decoder can give: ``rgb24`` (RGB frames), ``gray`` (FFmpeg's full-range grey),
#: ``luma`` (the stored luma plane as it is, no range conversion: the cheapest input of the motion pass) and
#: ``yuv420p`` (packed I420 planes ``(H * 3 // 2, W)``, see :mod:`stn_stab.synthesis.yuv420_render`).
PIXEL_FORMATS = ("rgb24", "gray", "luma", "yuv420p")
# 8-bit formats whose first plane is the full-resolution luma
_LUMA_FIRST_FORMATS = ("yuv420p", "yuvj420p", "yuv422p", "yuvj422p", "yuv444p", "yuvj444p", "nv12", "nv21",
                       "yuva420p", "gray")


class DecoderConfig(NamedTuple):
    """What a :class:`FrameDecoder` decodes, and how: two decoders with equal configs give equal frames."""

    path: str
    pixel_format: str
    shrink: int
    decode_threads: int
    max_frames: Optional[int]


class FrameDecoder:
    """Iterate over a video's frames as ``(image, pts)``: ``image`` a uint8 numpy array, ``pts`` an int.

    ``image`` is ``(H, W, 3)`` for ``rgb24``, ``(H, W)`` for ``gray`` / ``luma`` (``(H // shrink, W // shrink)``
    when shrunk) and ``(H * 3 // 2, W)`` for ``yuv420p``; it may be a view of FFmpeg's frame, valid until the
    next frame is decoded only when ``pixel_format`` is ``luma`` without shrinking (copy it to keep it).
    Each ``iter()`` opens the file anew. See :class:`~stn_stab.io.video.VideoReader` for the conversions,
    the damage handling and the timestamps; its arguments of the same names mean the same.

    Args:
        path: the video file.
        pixel_format: one of :data:`PIXEL_FORMATS`.
        shrink: ``gray`` / ``luma`` only: block means over ``shrink x shrink`` pixels (``cv2.INTER_AREA``).
        decode_threads: FFmpeg decoding threads, 0 for FFmpeg's choice.
        max_frames: stop after this many frames (``None``: all).
        info: the file's :class:`VideoInfo`, when probed already (else probed here).

    Raises:
        VideoNotFoundError, NotAVideoError, NoVideoStreamError: on construction (:func:`probe_video`).
        ValueError, TypeError: bad arguments, or ``yuv420p`` of an odd-sized video.
        CorruptVideoError: during iteration, when FFmpeg fails to demux or decode.
    """

    def __init__(self, path: PathLike, pixel_format: str = "rgb24", shrink: int = 1, decode_threads: int = 0,
                 max_frames: Optional[int] = None, info: Optional[VideoInfo] = None) -> None:
        if pixel_format not in PIXEL_FORMATS:
            raise ValueError(f"pixel_format must be one of {', '.join(PIXEL_FORMATS)}, got {pixel_format!r}")
        shrink = check_int("shrink", shrink, 1)
        if shrink > 1 and pixel_format not in ("gray", "luma"):
            raise ValueError(f"shrink works on 'gray' or 'luma' frames, not {pixel_format!r}")
        decode_threads = check_int("decode_threads", decode_threads, 0)
        if max_frames is not None:
            max_frames = check_int("max_frames", max_frames, 1)
        self.config = DecoderConfig(os.fspath(path), pixel_format, shrink, decode_threads, max_frames)
        self.info = info if info is not None else probe_video(self.config.path, min_frames=0)
        if pixel_format == "yuv420p" and (self.info.width % 2 or self.info.height % 2):
            raise ValueError(f"{self.config.path}: {self.info.width}x{self.info.height} has an odd size, which "
                             "4:2:0 cannot hold; read it as 'rgb24'")

    @property
    def output_size(self) -> Tuple[int, int]:
        """``(width, height)`` of the images (the video's, divided by ``shrink``)."""
        return self.info.width // self.config.shrink, self.info.height // self.config.shrink

    @property
    def image_shape(self) -> Tuple[int, ...]:
        """The shape of every image: ``(H, W, 3)``, ``(H, W)`` or ``(H * 3 // 2, W)`` (see the class)."""
        width, height = self.output_size
        if self.config.pixel_format == "yuv420p":
            return (height * 3 // 2, width)
        if self.config.pixel_format == "rgb24":
            return (height, width, 3)
        return (height, width)

    def __iter__(self) -> Iterator[Tuple[np.ndarray, int]]:
        return self.decode()

    def decode(self, cache: Optional["FrameCache"] = None) -> Iterator[Tuple[np.ndarray, int]]:
        """Decode the file (``iter(decoder)`` is ``decoder.decode()``), giving each frame to ``cache`` if given.

        The cache is finished (:meth:`~stn_stab.io.frame_cache.FrameCache.finish`) when the decoding ends
        without an error (all frames, or ``max_frames``), so that :meth:`replay` gives this iteration's images
        again, decoding only the frames the cache did not keep.
        """
        limit = self.config.max_frames if self.config.max_frames is not None else math.inf
        index = 0
        previous: Optional[int] = None
        frames = self._file_frames()
        scaler = VideoReformatter()
        try:
            for frame in frames:
                if cache is not None:
                    cache.add(frame)
                # Frames are rescaled to the first frame's size should the resolution change mid-stream.
                image, previous = self.convert_one(frame, previous, index, scaler)
                yield image, previous
                index += 1
                if index >= limit:
                    break
        finally:
            frames.close()  # closes the file now, not when the generator is collected
        if cache is not None:
            cache.finish()
        if index < min(limit, self.info.num_frames) and self.info.frame_count_source == "container":
            # A file cut at a packet boundary just ends early; MP4 edit lists can also cause this.
            warnings.warn(
                f"{self.config.path}: the video ended after {index} of the {self.info.num_frames} frames its "
                "header states (truncated file?)",
                RuntimeWarning,
                stacklevel=2,
            )

    def convert(self, frames: Iterable["av.VideoFrame"]) -> Iterator[Tuple[np.ndarray, int]]:
        """``(image, pts)`` of a video's frames decoded already, from its first frame on, as iterating would
        give them: the same conversion and timestamps, without opening the file."""
        previous: Optional[int] = None
        scaler = VideoReformatter()
        for index, frame in enumerate(frames):
            image, previous = self.convert_one(frame, previous, index, scaler)
            yield image, previous

    def convert_one(self, frame: "av.VideoFrame", previous: Optional[int], index: int,
                    scaler: VideoReformatter) -> Tuple[np.ndarray, int]:
        """``(image, pts)`` of the video's frame number ``index``, given the timestamp of the one before
        (``None`` for the first): what iterating gives for it. ``scaler`` converts the pixels (one per
        iteration, made in the thread and process that use it)."""
        stamp = self._frame_pts(frame, previous, index)
        return self._frame_array(frame, scaler), stamp

    def decode_head(self, count: int) -> Iterator[Tuple[np.ndarray, int]]:
        """``(image, pts)`` of the video's first ``count`` frames, decoding no further.

        Raises:
            CorruptVideoError: the file gives fewer frames.
        """
        return self.convert(self._head_frames(count))

    def replay(self, cache: "FrameCache") -> Iterator[Tuple[np.ndarray, int]]:
        """The images a decoding that filled ``cache`` gave (in this decoder's format), again: the frames before
        the kept ones decoded anew (no seeking: the decoding stops where the kept frames begin), the kept ones
        converted. Takes the cache's frames (:meth:`~stn_stab.io.frame_cache.FrameCache.take`).

        Raises:
            RuntimeError: ``cache`` is not complete.
            CorruptVideoError: the file now gives fewer frames than the decoding that filled the cache.
        """
        first, kept = cache.take()
        return self.convert(itertools.chain(self._head_frames(first), kept))

    def _head_frames(self, count: int) -> Iterator["av.VideoFrame"]:
        if count == 0:
            return
        frames = self._file_frames()
        try:
            for index, frame in enumerate(frames, start=1):
                yield frame
                if index == count:
                    return
        finally:
            frames.close()  # closes the file now, not when the generator is collected
        raise CorruptVideoError(f"{self.config.path}: the video gave fewer frames than when it was first decoded")

    def _file_frames(self) -> Iterator["av.VideoFrame"]:
        """The file's decoded frames in presentation order (the container is open while this runs)."""
        container = open_input(self.config.path)
        try:
            stream = select_video_stream(container, self.config.path)
            stream.thread_type = "AUTO"
            if self.config.decode_threads:
                stream.codec_context.thread_count = self.config.decode_threads
            yield from self._decoded_frames(container, stream)
        finally:
            container.close()

    def _decoded_frames(self, container: "av.container.InputContainer", stream) -> Iterator["av.VideoFrame"]:
        """Decoded frames in presentation order; damaged data becomes :class:`CorruptVideoError`.

        A packet the demuxer flags as corrupt (a truncated file's last packet) is an error too: with frame
        threading FFmpeg conceals the decode error of such a packet instead of reporting it.
        """
        packets = container.demux(stream)
        count = 0
        while True:
            try:
                packet = next(packets)
                if packet.is_corrupt:
                    raise CorruptVideoError(
                        f"{self.config.path}: corrupt video data after frame {count} (damaged or truncated packet)"
                    )
                frames = packet.decode()
            except StopIteration:
                return
            except av.error.FFmpegError as err:
                raise CorruptVideoError(
                    f"{self.config.path}: corrupt video data after frame {count} ({ffmpeg_reason(err)})"
                ) from err
            for frame in frames:
                count += 1
                yield frame

    def _frame_pts(self, frame: "av.VideoFrame", previous: Optional[int], index: int) -> int:
        stamp = frame.pts
        if stamp is None:
            stamp = getattr(frame, "best_effort_timestamp", None)
        if stamp is None:
            fps = self.info.fps_fraction or Fraction(25)
            step = 1 / (fps * self.info.time_base)
            stamp = round(previous + step) if previous is not None else round(index * step)
        return int(stamp)

    def _frame_array(self, frame: "av.VideoFrame", scaler: VideoReformatter) -> np.ndarray:
        width, height, shrink = self.info.width, self.info.height, self.config.shrink
        pixel_format = self.config.pixel_format
        if pixel_format == "luma" and frame.format.name in _LUMA_FIRST_FORMATS \
                and frame.width == width and frame.height == height:
            # the stored luma plane itself: no conversion (rows may be padded to the plane's line size)
            plane = frame.planes[0]
            array = np.frombuffer(plane, np.uint8).reshape(height, plane.line_size)[:, :width]
        else:
            fmt = "gray" if pixel_format == "luma" else pixel_format
            # a scaler of the iteration's own, not PyAV's one per thread: that one keeps FFmpeg's slice threads,
            # which a forked child (stn_stab.io.decode_process) does not have; its first conversion would hang
            array = scaler.reformat(frame, format=fmt, width=width, height=height).to_ndarray()
        if shrink > 1:
            out_h, out_w = height // shrink, width // shrink
            array = cv2.resize(array[:out_h * shrink, :out_w * shrink], (out_w, out_h),
                               interpolation=cv2.INTER_AREA)
        return array
