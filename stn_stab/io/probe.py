"""Opening an input video and describing it (:func:`probe_video`)."""

import math
import os
import stat
from collections import Counter
from dataclasses import dataclass
from fractions import Fraction
from typing import NamedTuple, Optional, Tuple, Union

import av
import av.error

from stn_stab.io.errors import (
    CorruptVideoError,
    NotAVideoError,
    NoVideoStreamError,
    TooFewFramesError,
    VideoNotFoundError,
)

__all__ = [
    "AudioInfo",
    "VideoInfo",
    "probe_video",
    "open_input",
    "select_video_stream",
    "normalise_rotation",
    "ffmpeg_reason",
]

PathLike = Union[str, "os.PathLike[str]"]

#: how PyAV decodes metadata tags that are not valid UTF-8 (``str.decode``'s ``errors``): every input is opened so
METADATA_ERRORS = "replace"


@dataclass(frozen=True)
class AudioInfo:
    """The first audio stream of a file.

    Attributes:
        codec: FFmpeg codec name, e.g. ``"aac"``, ``"pcm_s16le"``.
        sample_rate: samples per second.
        channels: number of channels.
        time_base: unit of the stream's timestamps, in seconds.
        duration: length in seconds, ``None`` when the container does not state it.
        stream_index: index of the stream in the container.
    """

    codec: str
    sample_rate: int
    channels: int
    time_base: Fraction
    duration: Optional[float]
    stream_index: int


class ColorTags(NamedTuple):
    """A stream's colour description, as FFmpeg's enum values (``AVColorSpace``, ``AVColorRange``, ...)."""

    colorspace: int
    color_range: int
    color_primaries: int
    color_trc: int

    @classmethod
    def of(cls, frame: "av.VideoFrame") -> "ColorTags":
        """The tags of a decoded frame."""
        return cls(int(frame.colorspace), int(frame.color_range), int(frame.color_primaries), int(frame.color_trc))

    @property
    def full_range(self) -> bool:
        """Luma spans 0-255 (JPEG range) rather than 16-235."""
        return self.color_range == 2


@dataclass(frozen=True)
class VideoInfo:
    """What :func:`probe_video` found out about a video file.

    Attributes:
        path: the file, as given.
        width: width of the decoded frames in pixels, before the display rotation is applied.
        height: height of the decoded frames in pixels, before the display rotation is applied.
        num_frames: number of frames. Taken from the container header when it states one (MP4/MOV), else
            counted by demuxing every packet of the stream (MKV, ...) without decoding; see
            ``frame_count_source``. Rare files (MP4 edit lists) decode to a slightly different count.
        frame_count_source: ``"container"`` (stated by the header) or ``"demux"`` (packets counted).
        fps: average frame rate in frames per second (``float(fps_fraction)``).
        fps_fraction: average frame rate as an exact fraction, e.g. ``Fraction(30000, 1001)``.
        time_base: unit of the stream's timestamps (frame ``pts``), in seconds.
        start_pts: first timestamp of the stream in ``time_base`` units, ``None`` when unknown.
        duration: length in seconds, ``None`` when neither the stream nor the container states it.
        codec: FFmpeg codec name, e.g. ``"h264"``.
        pix_fmt: FFmpeg pixel format of the decoded frames, e.g. ``"yuv420p10le"``.
        bit_depth: largest bit depth of a component of ``pix_fmt`` (8, 10, 12, 16).
        has_alpha: ``pix_fmt`` carries an alpha channel (the reader drops it).
        rotation: display rotation in degrees, counter-clockwise, in ``(-180, 180]``: players rotate the
            decoded frame by this angle to show it. Same convention as FFmpeg's display matrix
            (``av_display_rotation_get``) and PyAV's ``VideoFrame.rotation``; a phone video tagged
            ``rotate=90`` has ``rotation == -90``.
        audio: the first audio stream, ``None`` when the file has none.
        stream_index: index of the video stream in the container.
        color: colour tags of the first frame (``None`` when none decoded).
        sample_aspect_ratio: the shape of one pixel, width / height, where the stream states it (e.g.
            ``Fraction(8, 9)`` for 720x480 DV shown at 4:3); ``None`` where it states none (square pixels).
        video_duration: length of the video stream alone in seconds: the stream's own duration, else
            Matroska's per-track ``DURATION`` tag, else the container's duration where the video is its only
            audio or video stream; ``None`` where none of these says it (the decoder then cannot tell a file
            that ends early without a frame count in its header, see :class:`~stn_stab.io.decoding.DecodeReport`).
        damaged_packets: video packets the probe skipped because they did not decode (before its first frame).
    """

    path: str
    width: int
    height: int
    num_frames: int
    frame_count_source: str
    fps: float
    fps_fraction: Fraction
    time_base: Fraction
    start_pts: Optional[int]
    duration: Optional[float]
    codec: str
    pix_fmt: str
    bit_depth: int
    has_alpha: bool
    rotation: int
    audio: Optional[AudioInfo]
    stream_index: int
    color: Optional[ColorTags] = None
    sample_aspect_ratio: Optional[Fraction] = None
    video_duration: Optional[float] = None
    damaged_packets: int = 0

    @property
    def has_audio(self) -> bool:
        """True when the file has an audio stream."""
        return self.audio is not None

    @property
    def display_size(self) -> Tuple[int, int]:
        """``(width, height)`` as a player shows the video, i.e. swapped for a rotation of +-90 degrees."""
        if self.rotation % 180 == 90:
            return self.height, self.width
        return self.width, self.height


def normalise_rotation(degrees: float) -> int:
    """Round an angle to whole degrees in ``(-180, 180]``.

    Args:
        degrees: any angle.

    Returns:
        The same rotation as an int in ``(-180, 180]``.
    """
    return 180 - (180 - round(degrees)) % 360


def ffmpeg_reason(err: BaseException) -> str:
    """One-line cause of an FFmpeg error, without errno noise."""
    text = getattr(err, "strerror", None) or str(err) or type(err).__name__
    return " ".join(str(text).split())


def open_input(path: PathLike) -> "av.container.InputContainer":
    """Open a media file for reading (never for writing), with lenient metadata decoding.

    Tags that are not valid UTF-8 are decoded with replacement characters (:data:`METADATA_ERRORS`): the
    metadata is only informative, and ffmpeg plays such files.

    Args:
        path: the file.

    Returns:
        The open PyAV input container; the caller closes it.

    Raises:
        VideoNotFoundError: the path does not exist.
        NotAVideoError: the path is a folder, a pipe or a device, or FFmpeg cannot open it as a media container,
            or it holds no stream at all.
    """
    name = os.fspath(path)
    try:
        mode = os.stat(name).st_mode
    except (OSError, ValueError):  # what os.path.exists reads as "does not exist"
        raise VideoNotFoundError(f"{name}: no such file") from None
    if stat.S_ISDIR(mode):
        raise NotAVideoError(f"{name}: is a folder, not a video file")
    if not stat.S_ISREG(mode):
        # FFmpeg would wait on a pipe with no writer for ever, and every pass opens the file again
        raise NotAVideoError(f"{name}: not a regular file (a pipe, socket or device); the video is read more than once")
    try:
        # lenient metadata: a tag that is not UTF-8 (a Latin-1 title, one flipped byte in the MP4 ftyp's
        # compatible brands) gets U+FFFD where the bad bytes were instead of refusing a file FFmpeg plays
        container = av.open(name, mode="r", metadata_errors=METADATA_ERRORS)
    except PermissionError:
        raise
    except (av.error.FFmpegError, UnicodeDecodeError, OSError) as err:
        raise NotAVideoError(f"{name}: not a video file FFmpeg can open ({ffmpeg_reason(err)})") from err
    if len(container.streams) == 0:
        container.close()
        raise NotAVideoError(f"{name}: the container holds no media stream")
    return container


def _is_cover_image(stream: "av.stream.Stream") -> bool:
    """Attached pictures (album art of an MP3/M4A) are video streams of one image, not videos."""
    return bool(stream.disposition & av.stream.Disposition.attached_pic)


def select_video_stream(
    container: "av.container.InputContainer", path: PathLike
) -> "av.video.stream.VideoStream":
    """The first video stream of a container that is not an attached cover image.

    Args:
        container: an open input container.
        path: its file name, for the error message.

    Returns:
        The video stream.

    Raises:
        NoVideoStreamError: there is none; the message lists what the file holds instead.
    """
    for stream in container.streams.video:
        if not _is_cover_image(stream):
            return stream
    kinds = Counter("cover image" if _is_cover_image(s) else s.type for s in container.streams)
    found = ", ".join(f"{count} {kind}" for kind, count in kinds.items())
    raise NoVideoStreamError(f"{os.fspath(path)}: no video stream (found: {found})")


def _audio_info(container: "av.container.InputContainer") -> Optional[AudioInfo]:
    if not container.streams.audio:
        return None
    stream = container.streams.audio[0]
    ctx = stream.codec_context
    duration = None
    if stream.duration is not None and stream.time_base is not None:
        duration = float(stream.duration * stream.time_base)
    elif container.duration is not None:
        duration = container.duration / av.time_base
    return AudioInfo(
        codec=ctx.name,
        sample_rate=int(ctx.sample_rate or 0),
        channels=int(ctx.layout.nb_channels) if ctx.layout is not None else 0,
        time_base=stream.time_base if stream.time_base is not None else Fraction(1, max(ctx.sample_rate, 1)),
        duration=duration,
        stream_index=stream.index,
    )


def _pixel_format_facts(pix_fmt: Optional[str]) -> Tuple[int, bool]:
    """(bit depth, has alpha) of a pixel format; (8, False) when unknown."""
    if not pix_fmt:
        return 8, False
    try:
        fmt = av.VideoFormat(pix_fmt)
    except (ValueError, av.error.FFmpegError):
        return 8, False
    components = fmt.components
    if not components:
        return 8, False
    return max(int(c.bits) for c in components), any(bool(c.is_alpha) for c in components)


def _sample_aspect_ratio(stream: "av.video.stream.VideoStream") -> Optional[Fraction]:
    sar = stream.sample_aspect_ratio or stream.codec_context.sample_aspect_ratio
    return Fraction(sar) if sar else None  # FFmpeg's 0/1 (and PyAV's None) mean unstated


def _rotation(frame: Optional["av.VideoFrame"], stream: "av.video.stream.VideoStream") -> int:
    # PyAV >= 13 reads the display matrix that FFmpeg attaches to decoded frames; older FFmpeg builds
    # exposed a clockwise 'rotate' tag instead.
    if frame is not None and hasattr(frame, "rotation"):
        return normalise_rotation(float(frame.rotation))
    tag = stream.metadata.get("rotate")
    if tag is not None:
        try:
            return normalise_rotation(-float(tag))
        except ValueError:
            return 0
    return 0


def _parse_clock(text: str) -> Optional[float]:
    """Seconds of an ``HH:MM:SS.fraction`` clock (Matroska's ``DURATION`` tag); ``None`` when it is not one."""
    parts = text.strip().split(":")
    if len(parts) != 3:
        return None
    try:
        hours, minutes, seconds = int(parts[0]), int(parts[1]), float(parts[2])
    except ValueError:
        return None
    total = hours * 3600 + minutes * 60 + seconds
    return total if math.isfinite(total) and total > 0 else None


def _video_duration(container: "av.container.InputContainer", stream: "av.video.stream.VideoStream",
                    time_base: Fraction) -> Optional[float]:
    """Length of the video stream alone (see :attr:`VideoInfo.video_duration`)."""
    if stream.duration is not None and stream.duration > 0:
        return float(stream.duration * time_base)
    for key, value in stream.metadata.items():  # Matroska / WebM: one DURATION tag per track
        if key.upper() == "DURATION":
            seconds = _parse_clock(value)
            if seconds is not None:
                return seconds
    media = [s for s in container.streams if s.type in ("audio", "video") and not _is_cover_image(s)]
    if len(media) == 1 and container.duration is not None and container.duration > 0:
        return container.duration / av.time_base  # the container's length is the video's
    return None


#: damaged packets the probe skips while looking for the first frame before it calls the file undecodable
MAX_PROBE_DAMAGED_PACKETS = 32


def _check_frame_count(name: str, num_frames: int, min_frames: int) -> None:
    if num_frames < min_frames:
        raise TooFewFramesError(f"{name}: {num_frames} frame(s), at least {min_frames} needed")


def require_frames(info: VideoInfo, min_frames: int) -> VideoInfo:
    """``info`` when its video holds at least ``min_frames`` frames: what ``probe_video(info.path, min_frames)``
    would check, for a file probed already (with fewer needed).

    Raises:
        TooFewFramesError: fewer frames, with :func:`probe_video`'s message.
    """
    _check_frame_count(info.path, info.num_frames, min_frames)
    return info


def probe_video(path: PathLike, min_frames: int = 1) -> VideoInfo:
    """Describe a video file without decoding more than its first frame.

    Args:
        path: the video file.
        min_frames: fewest frames the caller accepts; stabilisation needs 2 (a motion between two frames).

    Returns:
        A :class:`VideoInfo`.

    Raises:
        TypeError: ``min_frames`` is not an int.
        ValueError: ``min_frames`` is negative.
        VideoNotFoundError: the file does not exist.
        NotAVideoError: FFmpeg cannot open it.
        NoVideoStreamError: it has no video stream (e.g. audio only).
        CorruptVideoError: demuxing or decoding the first frame fails.
        TooFewFramesError: it holds fewer than ``min_frames`` frames.
    """
    if not isinstance(min_frames, int) or isinstance(min_frames, bool):
        raise TypeError(f"min_frames must be an int, got {type(min_frames).__name__}")
    if min_frames < 0:
        raise ValueError(f"min_frames must be >= 0, got {min_frames}")
    name = os.fspath(path)
    with open_input(name) as container:
        stream = select_video_stream(container, name)
        declared = int(stream.frames or 0)
        count_packets = declared <= 0
        first_frame = None
        packets = 0
        damaged = 0
        last_error: Optional[BaseException] = None
        demuxed = container.demux(stream)
        while True:
            try:
                packet = next(demuxed)
            except StopIteration:
                break
            except av.error.FFmpegError as err:  # the demuxer cannot read on: the packets so far are the file
                if first_frame is None:
                    raise CorruptVideoError(f"{name}: corrupt video data while probing ({ffmpeg_reason(err)})") \
                        from err
                break
            if packet.size > 0:  # the final packet PyAV yields is an empty flush marker
                packets += 1
            if first_frame is None:
                try:
                    decoded = packet.decode()
                except av.error.FFmpegError as err:  # a damaged packet: skipped, as the decoder does
                    damaged += 1
                    last_error = err
                    if damaged >= MAX_PROBE_DAMAGED_PACKETS:
                        break
                    continue
                if decoded:
                    first_frame = decoded[0]
            if first_frame is not None and not count_packets:
                break

        if first_frame is None and damaged:  # fail fast: nothing decodes
            reason = ffmpeg_reason(last_error) if last_error is not None else "damaged packets"
            raise CorruptVideoError(f"{name}: corrupt video data while probing: no frame decodes "
                                    f"({damaged} damaged packet(s); {reason})")
        num_frames = packets if count_packets else declared
        if first_frame is None:  # nothing decodable: there are no frames, whatever the header claims
            num_frames = 0
        _check_frame_count(name, num_frames, min_frames)

        ctx = stream.codec_context
        width = first_frame.width if first_frame is not None else int(ctx.width)
        height = first_frame.height if first_frame is not None else int(ctx.height)
        pix_fmt = first_frame.format.name if first_frame is not None else (ctx.pix_fmt or "unknown")
        bit_depth, has_alpha = _pixel_format_facts(pix_fmt)
        time_base = stream.time_base if stream.time_base is not None else Fraction(1, av.time_base)

        duration: Optional[float] = None
        if stream.duration is not None:
            duration = float(stream.duration * time_base)
        elif container.duration is not None:
            duration = container.duration / av.time_base

        rate = stream.average_rate or stream.guessed_rate or stream.base_rate
        if not rate and duration:
            rate = Fraction(num_frames) / Fraction(duration).limit_denominator(1_000_000)
        fps_fraction = Fraction(rate) if rate else Fraction(0)

        return VideoInfo(
            path=name,
            width=int(width),
            height=int(height),
            num_frames=int(num_frames),
            frame_count_source="demux" if count_packets else "container",
            fps=float(fps_fraction),
            fps_fraction=fps_fraction,
            time_base=Fraction(time_base),
            start_pts=stream.start_time,
            duration=duration,
            codec=ctx.name,
            pix_fmt=pix_fmt,
            bit_depth=bit_depth,
            has_alpha=has_alpha,
            rotation=_rotation(first_frame, stream),
            audio=_audio_info(container),
            stream_index=stream.index,
            color=ColorTags.of(first_frame) if first_frame is not None else None,
            sample_aspect_ratio=_sample_aspect_ratio(stream),
            video_duration=_video_duration(container, stream, Fraction(time_base)),
            damaged_packets=damaged,
        )
