"""Copying the audio and subtitle tracks of one file into a video being written (used by :class:`VideoWriter`)."""

import io
import os
import warnings
from dataclasses import dataclass
from fractions import Fraction
from typing import List, Optional, Union

import av
import av.error

from stn_stab.io.errors import CorruptVideoError
from stn_stab.io.probe import _is_cover_image, ffmpeg_reason, open_input

__all__ = ["AudioPassthrough", "StreamDroppedWarning", "describe_stream", "muxer_takes_stream"]

PathLike = Union[str, "os.PathLike[str]"]

_AAC_LAYOUTS = {1: "mono", 2: "stereo", 3: "3.0", 4: "4.0", 5: "5.0", 6: "5.1", 8: "7.1"}


def _add_copy_of(output: "av.container.OutputContainer", stream: "av.stream.Stream") -> "av.stream.Stream":
    if hasattr(output, "add_stream_from_template"):  # PyAV >= 13
        return output.add_stream_from_template(stream)
    return output.add_stream(template=stream)


def muxer_takes_stream(format_name: str, stream: "av.stream.Stream") -> bool:
    """Whether the muxer ``format_name`` (e.g. ``"mov"``) can hold an unchanged copy of ``stream``'s packets.

    The muxer's ``supported_codecs`` is not enough: ``mov`` lists FLAC and Opus but refuses them when it writes
    its header (FFmpeg allows them in MP4 only), and ``mp4`` refuses TrueHD as experimental. So the copy is
    tried on an empty in-memory file of that format, header included.

    Args:
        format_name: an FFmpeg muxer, as ``OutputContainer.format.name`` gives it.
        stream: an input stream.
    """
    probe = av.open(io.BytesIO(), "w", format=format_name)
    try:
        if stream.codec_context.name not in probe.supported_codecs:
            return False
        _add_copy_of(probe, stream)
        probe.start_encoding()
        return True
    except (av.error.FFmpegError, ValueError):
        return False
    finally:
        probe.close()


class StreamDroppedWarning(RuntimeWarning):
    """An audio or subtitle stream of the input could not be kept in the output (named in the message)."""


def describe_stream(stream: "av.stream.Stream") -> str:
    """``stream #2 (audio, opus, fra, 'Commentary')``: how a warning names a stream."""
    facts = [stream.type, stream.codec_context.name]
    language = stream.metadata.get("language")
    if language and language != "und":
        facts.append(language)
    title = stream.metadata.get("title")
    if title:
        facts.append(repr(title))
    return f"stream #{stream.index} ({', '.join(facts)})"


#: stream tags carried over to the output stream (the codec parameters come with the template)
_KEPT_TAGS = ("language", "title")


@dataclass
class _Track:
    """One input stream carried into the output: copied, or re-encoded to AAC."""

    source: "av.stream.Stream"
    output: "av.stream.Stream"
    reencoded: bool
    kind: str = ""  # "audio" or "subtitle"
    description: str = ""  # describe_stream(source), readable once the source is closed


class AudioPassthrough:
    """Remux every audio and subtitle stream of ``source`` into ``output``, packet by packet.

    The packets are copied unchanged (no re-encode; timestamps are rescaled by the muxer from the source
    stream's time base to the output's), with each stream's language and title tags. An audio stream the output
    container cannot hold (:func:`muxer_takes_stream`: e.g. ``pcm_u8`` in ``.mp4``, FLAC in ``.mov``) is decoded
    and re-encoded to AAC instead, at the nearest sample rate AAC supports. A subtitle stream it cannot hold
    (SubRip in ``.mp4``: only ``mov_text`` fits there; bitmap subtitles) is dropped with a
    :class:`StreamDroppedWarning` that names it (:func:`describe_stream`); :attr:`dropped` lists them. All packets
    are kept, even past the end of the video. Cover images and data streams (timecodes) are not carried.

    Packets are written in time order interleaved with the video: the writer calls :meth:`mux_until` with
    the time of the last video frame it wrote, and :meth:`finish` at the end.

    Damage: a packet that fails to decode (re-encoded audio) is skipped, and a demuxing error is read past, as
    for the video (:class:`~stn_stab.io.decoding.FrameDecoder`); :attr:`skipped_packets` counts them, and
    :meth:`finish` warns. ``strict`` makes either a :class:`CorruptVideoError`.

    Args:
        source: file whose streams are copied; opened read-only.
        output: output container, before its first packet is muxed (streams cannot be added later).
        strict: damage is an error.

    Attributes:
        active: False when ``source`` has no stream to carry (then every method is a no-op).
        reencoded: True when an audio stream is re-encoded to AAC.
        tracks: the carried streams, in the source's order.
        dropped: descriptions of the streams that could not be kept.
        packets_written: number of packets muxed so far.
        skipped_packets: damaged packets skipped.
    """

    def __init__(self, source: PathLike, output: "av.container.OutputContainer", strict: bool = False) -> None:
        self.source = os.fspath(source)
        self.strict = strict
        self._output = output
        self._input = open_input(self.source)
        self.packets_written = 0
        self.skipped_packets = 0
        self.tracks: List[_Track] = []
        self.dropped: List[str] = []
        self._pending: Optional[av.Packet] = None
        self._exhausted = False
        try:
            for stream in self._input.streams:
                if stream.type not in ("audio", "subtitle") or _is_cover_image(stream):
                    continue
                self._add_track(stream)
            self.active = bool(self.tracks)
            self.reencoded = any(track.reencoded for track in self.tracks)
            if not self.active:
                self._input.close()
                return
            self._by_index = {track.source.index: track for track in self.tracks}
            self._packets = self._demux()
        except BaseException:
            self._input.close()
            raise
        for text in self.dropped:
            warnings.warn(f"{self.source}: {text}", StreamDroppedWarning, stacklevel=3)

    def _add_track(self, stream: "av.stream.Stream") -> None:
        format_name = self._output.format.name
        if muxer_takes_stream(format_name, stream):
            track = _Track(stream, _add_copy_of(self._output, stream), False)
        elif stream.type == "audio":
            track = _Track(stream, self._add_aac_stream(stream), True)
        else:
            keeps = [name for name, fmt in (("mkv", "matroska"), ("mp4", "mp4")) if fmt != format_name
                     and muxer_takes_stream(fmt, stream)]
            hint = f"; a .{keeps[0]} output keeps it" if keeps else ""
            self.dropped.append(f"{describe_stream(stream)} cannot be kept in a {format_name} output; dropped{hint}")
            return
        for tag in _KEPT_TAGS:
            if stream.metadata.get(tag):
                track.output.metadata[tag] = stream.metadata[tag]
        track.kind, track.description = stream.type, describe_stream(stream)
        self.tracks.append(track)

    # the first audio stream, as the class handled before it carried them all
    @property
    def _in_stream(self) -> "av.stream.Stream":
        return self.tracks[0].source

    @property
    def _out_stream(self) -> "av.stream.Stream":
        return self.tracks[0].output

    def _demux(self):
        return self._input.demux([track.source for track in self.tracks])

    def _add_aac_stream(self, source: "av.stream.Stream") -> "av.audio.stream.AudioStream":
        ctx = source.codec_context
        rates = av.Codec("aac", "w").audio_rates or (ctx.sample_rate,)
        rate = min(rates, key=lambda r: abs(r - ctx.sample_rate))
        channels = ctx.layout.nb_channels if ctx.layout is not None else 2
        layout = _AAC_LAYOUTS.get(channels, "stereo")
        return self._output.add_stream("aac", rate=rate, layout=layout)

    def _damaged(self, err: BaseException, what: str) -> None:
        self.skipped_packets += 1
        if self.strict:
            raise CorruptVideoError(f"{self.source}: corrupt {what} data ({ffmpeg_reason(err)}) (strict)") from err

    def _next_packet(self) -> Optional["av.Packet"]:
        if self._pending is not None:
            packet, self._pending = self._pending, None
            return packet
        read_since_error = True
        while not self._exhausted:
            try:
                return next(self._packets)
            except StopIteration:
                self._exhausted = True
            except av.error.FFmpegError as err:  # read on past it, as the video decoder does
                if not read_since_error:
                    self._exhausted = True
                    return None
                self._damaged(err, "audio or subtitle")
                read_since_error = False
                self._packets = self._demux()
        return None

    def _write(self, packet: "av.Packet") -> None:
        track = self._by_index.get(packet.stream.index)
        if track is None:
            return
        if not track.reencoded:
            if packet.size == 0:  # the empty flush marker that ends a demux
                return
            if packet.dts is None:
                if packet.pts is None:
                    return
                packet.dts = packet.pts
            packet.stream = track.output
            self._output.mux(packet)
            self.packets_written += 1
            return
        try:
            frames = packet.decode()  # the empty marker flushes the decoder
        except av.error.FFmpegError as err:  # a damaged packet: skipped (a few ms of silence)
            self._damaged(err, "audio")
            return
        for frame in frames:
            # The AAC encoder numbers its own samples from 0; PyAV resamples and re-frames to 1024.
            frame.pts = None
            for out_packet in track.output.encode(frame):
                self._output.mux(out_packet)
                self.packets_written += 1

    def mux_until(self, seconds: Optional[float]) -> None:
        """Mux the source packets that start at or before ``seconds`` (all of them for ``None``).

        Args:
            seconds: time of the last video frame written, in the source's timeline.
        """
        if not self.active:
            return
        limit = None if seconds is None else Fraction(seconds)
        while True:
            packet = self._next_packet()
            if packet is None:
                return
            stamp = packet.dts if packet.dts is not None else packet.pts
            if limit is not None and stamp is not None and stamp * packet.time_base > limit:
                self._pending = packet
                return
            self._write(packet)

    def finish(self) -> None:
        """Mux every remaining packet, flush the AAC encoders if any are used, and close the source."""
        if not self.active:
            return
        self.mux_until(None)
        for track in self.tracks:
            if track.reencoded:
                for out_packet in track.output.encode(None):
                    self._output.mux(out_packet)
                    self.packets_written += 1
        if self.skipped_packets:
            warnings.warn(f"{self.source}: {self.skipped_packets} damaged audio or subtitle packet(s) skipped",
                          RuntimeWarning, stacklevel=2)
        self.close()

    def close(self) -> None:
        """Close the source file (safe to call more than once)."""
        self._input.close()
        self._pending = None
