"""Decode a video file frame by frame into numpy arrays, with its timestamps (PyAV; no torch).

:class:`~stn_stab.io.video.VideoReader` batches these frames into tensors. The decoder itself needs only
PyAV, numpy and OpenCV, so it can start before torch has loaded (the CLI's motion pass does:
:mod:`stn_stab.motion_input`).
"""

import itertools
import math
import os
import statistics
import warnings
from dataclasses import dataclass
from fractions import Fraction
from typing import TYPE_CHECKING, Iterable, Iterator, List, NamedTuple, Optional, Tuple, Union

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
    strict: bool = False


#: damaged packets skipped before the first frame decodes, at most: then the file is called undecodable at once
#: (fail fast) instead of after a whole pass of skipped packets
MAX_DAMAGED_BEFORE_FIRST_FRAME = 32

#: a frame count implied by the stream's duration is short when this many frame intervals or more are missing at
#: the end (half a frame: the stated duration and the frames' timestamps are both rounded)
MISSING_FRAMES_TOLERANCE = 0.5


class VideoDamageWarning(RuntimeWarning):
    """The video decoded, but not all of it: damaged packets were skipped, or it ended early."""


@dataclass
class DecodeReport:
    """What one decoding of a video found (:attr:`FrameDecoder.last_report`): the frames it gave, the damaged
    packets it skipped, and the frames the file says it holds.

    Attributes:
        path: the file.
        frames: frames given.
        skipped_packets: damaged video packets skipped (decode errors, packets the demuxer flags as corrupt,
            demuxing errors it read past); their frames are missing from the output, the others keep their
            timestamps.
        expected_frames: frames the file says it holds: its header's count, or its video duration times the
            frame interval of the decoded frames; ``None`` where it says neither (or the decoding was stopped
            by ``max_frames``).
        expected_from: ``"header"`` or ``"duration"`` (``None`` with ``expected_frames``).
        complete: the decoding reached the end of the video (not stopped by ``max_frames`` or an error).
    """

    path: str
    frames: int = 0
    skipped_packets: int = 0
    expected_frames: Optional[int] = None
    expected_from: Optional[str] = None
    complete: bool = False

    @property
    def missing_frames(self) -> int:
        """Frames the file says it holds that were not given (0 where unknown)."""
        if self.expected_frames is None:
            return 0
        return max(0, self.expected_frames - self.frames)

    @property
    def damaged(self) -> bool:
        """Whether packets were skipped or frames are missing."""
        return self.skipped_packets > 0 or self.missing_frames > 0

    def messages(self) -> List[str]:
        """One line per problem (none when the video decoded whole), each starting with the path."""
        lines = []
        if self.skipped_packets:
            lines.append(f"{self.path}: {self.skipped_packets} damaged video packet(s) skipped; their frames are "
                         "missing from the output (the other frames keep their timestamps)")
        if self.missing_frames > self.skipped_packets:  # more lost than the skipped packets explain
            if self.expected_from == "header":
                lines.append(f"{self.path}: the video ended after {self.frames} of the {self.expected_frames} "
                             "frames its header states (truncated file?)")
            else:
                lines.append(f"{self.path}: the video ended after {self.frames} of the ~{self.expected_frames} "
                             "frames its duration states (truncated or damaged file?)")
        return lines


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

        strict: damage is an error: a damaged packet raises :class:`CorruptVideoError` where it is met, and a
            video that ends before the frames its header or duration states raises at its end. Off (the
            default), damaged packets are skipped and counted, and both are :class:`VideoDamageWarning` s.

    Attributes:
        last_report: the :class:`DecodeReport` of the latest decoding (``None`` before the first); updated as
            the decoding goes.

    Damage: a packet that fails to decode, that the demuxer flags as corrupt, or that the demuxer fails to read
    (it then reads on from the next packet) is skipped: its frame is dropped and the other frames keep their
    timestamps. Where nothing has decoded after :data:`MAX_DAMAGED_BEFORE_FIRST_FRAME` damaged packets, the
    file is undecodable: :class:`CorruptVideoError` at once.

    Raises:
        VideoNotFoundError, NotAVideoError, NoVideoStreamError: on construction (:func:`probe_video`).
        ValueError, TypeError: bad arguments, or ``yuv420p`` of an odd-sized video.
        CorruptVideoError: during iteration, when nothing decodes, or on any damage under ``strict``.
    """

    def __init__(self, path: PathLike, pixel_format: str = "rgb24", shrink: int = 1, decode_threads: int = 0,
                 max_frames: Optional[int] = None, info: Optional[VideoInfo] = None, strict: bool = False) -> None:
        if pixel_format not in PIXEL_FORMATS:
            raise ValueError(f"pixel_format must be one of {', '.join(PIXEL_FORMATS)}, got {pixel_format!r}")
        shrink = check_int("shrink", shrink, 1)
        if shrink > 1 and pixel_format not in ("gray", "luma"):
            raise ValueError(f"shrink works on 'gray' or 'luma' frames, not {pixel_format!r}")
        decode_threads = check_int("decode_threads", decode_threads, 0)
        if max_frames is not None:
            max_frames = check_int("max_frames", max_frames, 1)
        if not isinstance(strict, bool):
            raise TypeError(f"strict must be a bool, got {type(strict).__name__}")
        self.config = DecoderConfig(os.fspath(path), pixel_format, shrink, decode_threads, max_frames, strict)
        self.last_report: Optional[DecodeReport] = None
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
        steps: List[int] = []  # pts differences of consecutive frames, for the frame interval
        report = DecodeReport(self.config.path)
        self.last_report = report
        frames = self._file_frames(report)
        scaler = VideoReformatter()
        stopped = False
        try:
            for frame in frames:
                if cache is not None:
                    cache.add(frame)
                # Frames are rescaled to the first frame's size should the resolution change mid-stream.
                before = previous
                image, previous = self.convert_one(frame, previous, index, scaler)
                if before is not None and previous > before:
                    steps.append(previous - before)
                index += 1
                report.frames = index
                yield image, previous
                if index >= limit:
                    stopped = True
                    break
        finally:
            frames.close()  # closes the file now, not when the generator is collected
        report.complete = not stopped
        if not stopped:
            self._expect(report, steps, previous)
        problems = report.messages()
        if problems and self.config.strict:
            raise CorruptVideoError(" ".join(problems) + " (strict)")
        if cache is not None:
            cache.finish()
        for text in problems:
            # A file cut at a packet boundary just ends early; MP4 edit lists can also cause this.
            warnings.warn(text, VideoDamageWarning, stacklevel=2)

    def _expect(self, report: DecodeReport, steps: List[int], last: Optional[int]) -> None:
        """Fill in the frames the file says it holds: its header's count, or the frames that fit between the last
        decoded one and the end of its video duration, at the decoded frames' median interval (the stated frame
        rate of a variable-rate file can be far off; frames lost in the middle do not move a median)."""
        info = self.info
        if info.frame_count_source == "container":
            report.expected_frames, report.expected_from = info.num_frames, "header"
            return
        if info.video_duration is None or last is None:
            return
        time_base = info.time_base
        if steps:
            interval = Fraction(statistics.median_low(steps)) * time_base
        elif info.fps_fraction > 0:
            interval = 1 / info.fps_fraction
        else:
            return
        start = Fraction(info.start_pts) * time_base if info.start_pts is not None else Fraction(0)
        stated_end = start + Fraction(info.video_duration).limit_denominator(10 ** 9)
        decoded_end = Fraction(last) * time_base + interval
        missing = float((stated_end - decoded_end) / interval)
        expected = report.frames
        if missing >= MISSING_FRAMES_TOLERANCE:  # the end is missing; so may be frames in the middle
            expected = max(report.frames + round(missing), round(float((stated_end - start) / interval)))
        report.expected_frames, report.expected_from = expected, "duration"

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
        frames = self._file_frames(DecodeReport(self.config.path))
        try:
            for index, frame in enumerate(frames, start=1):
                yield frame
                if index == count:
                    return
        finally:
            frames.close()  # closes the file now, not when the generator is collected
        raise CorruptVideoError(f"{self.config.path}: the video gave fewer frames than when it was first decoded")

    def _file_frames(self, report: DecodeReport) -> Iterator["av.VideoFrame"]:
        """The file's decoded frames in presentation order (the container is open while this runs)."""
        container = open_input(self.config.path)
        try:
            stream = select_video_stream(container, self.config.path)
            stream.thread_type = "AUTO"
            if self.config.decode_threads:
                stream.codec_context.thread_count = self.config.decode_threads
            yield from self._decoded_frames(container, stream, report)
        finally:
            container.close()

    def _damaged(self, report: DecodeReport, count: int, reason: str, err: Optional[BaseException] = None) -> None:
        """Count a skipped packet; raise where that is an error (strict, or nothing decodes)."""
        report.skipped_packets += 1
        where = f"after frame {count}" if count else "before the first frame"
        if self.config.strict:
            raise CorruptVideoError(f"{self.config.path}: corrupt video data {where} ({reason}) (strict)") from err
        if count == 0 and report.skipped_packets >= MAX_DAMAGED_BEFORE_FIRST_FRAME:
            raise CorruptVideoError(f"{self.config.path}: corrupt video data: no frame decodes "
                                    f"({report.skipped_packets} damaged packets; {reason})") from err

    def _decoded_frames(self, container: "av.container.InputContainer", stream,
                        report: DecodeReport) -> Iterator["av.VideoFrame"]:
        """Decoded frames in presentation order; damaged packets are skipped and counted in ``report``.

        A packet the demuxer flags as corrupt (a truncated file's last packet) is skipped too: with frame
        threading FFmpeg conceals the decode error of such a packet (a half-grey frame) instead of reporting it.
        A demuxing error ends the iteration of PyAV's demuxer; a new one reads on from the next packet, until
        the demuxer fails again without having read anything.
        """
        packets = container.demux(stream)
        count = 0
        read_since_error = True
        while True:
            try:
                packet = next(packets)
            except StopIteration:
                return
            except av.error.FFmpegError as err:
                if not read_since_error:  # no progress: the rest of the file cannot be read
                    return
                self._damaged(report, count, ffmpeg_reason(err), err)
                read_since_error = False
                packets = container.demux(stream)
                continue
            read_since_error = True
            if packet.is_corrupt:
                self._damaged(report, count, "damaged or truncated packet")
                continue
            try:
                frames = packet.decode()
            except av.error.FFmpegError as err:
                self._damaged(report, count, ffmpeg_reason(err), err)
                continue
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


#: how far ahead in the expected timestamps :func:`align_to_pts` looks for a frame's stamp before calling the frame
#: an extra one
ALIGN_LOOKAHEAD = 256


class Alignment:
    """What :func:`align_to_pts` did: frames repeated for missing timestamps, extra frames dropped."""

    def __init__(self) -> None:
        self.repeated = 0
        self.dropped = 0

    def __repr__(self) -> str:
        return f"Alignment(repeated={self.repeated}, dropped={self.dropped})"


def align_to_pts(frames: Iterable[Tuple[np.ndarray, int]], expected: List[int],
                 alignment: Optional[Alignment] = None, path: str = "") -> Iterator[Tuple[np.ndarray, int]]:
    """``frames`` made to match ``expected``, the timestamps an earlier pass over the same file gave, one for one.

    A damaged file can decode to other frames in another pass: frame-threaded decoding (FFmpeg's threads) conceals
    damage differently from the single-threaded decoding of the motion pass. A second pass that yields frames
    by position would then pair frames with the wrong corrections and timestamps. Here a frame whose stamp is
    the next expected one passes; a stamp found further ahead (within :data:`ALIGN_LOOKAHEAD`) means the
    expected frames before it are missing, and the previous frame is repeated with their stamps (the next one
    where none came yet); a stamp not expected is dropped; expected stamps left at the end repeat the last frame.
    The result has exactly ``expected``'s stamps, in its order. An undamaged file passes through unchanged.

    Args:
        frames: ``(image, pts)`` of a decoding (:class:`FrameDecoder`, or a replay).
        expected: the earlier pass's timestamps, as decoded (before any retiming).
        alignment: counts the repeated and dropped frames, if given.
        path: the file, for the warning.

    Warns:
        VideoDamageWarning: frames were repeated or dropped.
    """
    counts = alignment if alignment is not None else Alignment()
    j = 0
    last: Optional[np.ndarray] = None
    for image, stamp in frames:
        if j < len(expected) and stamp == expected[j]:
            found = j
        else:
            window = expected[j:j + ALIGN_LOOKAHEAD]
            found = j + window.index(stamp) if stamp in window else -1
        if found < 0:  # a frame the earlier pass did not give
            counts.dropped += 1
            continue
        for missing in expected[j:found]:  # frames the earlier pass gave, missing here
            counts.repeated += 1
            yield (last if last is not None else image).copy(), missing
        kept = image if image.flags.owndata else image.copy()  # a view may be reused by the next decode
        yield image, stamp
        last = kept
        j = found + 1
    if last is not None:
        for missing in expected[j:]:
            counts.repeated += 1
            yield last.copy(), missing
    elif j < len(expected):
        raise CorruptVideoError(f"{path}: no frame decoded in this pass (the earlier one gave {len(expected)})")
    if counts.repeated or counts.dropped:
        warnings.warn(f"{path}: this pass decoded other frames than the first ({counts.repeated} repeated, "
                      f"{counts.dropped} dropped to match it; damaged file)", VideoDamageWarning, stacklevel=2)


__all__ = ["PIXEL_FORMATS", "Alignment", "DecodeReport", "DecoderConfig", "FrameDecoder", "VideoDamageWarning",
           "align_to_pts", "check_int"]
