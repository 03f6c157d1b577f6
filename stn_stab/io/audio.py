"""Copying the audio track of one file into a video being written (used by :class:`VideoWriter`)."""

import io
import os
from fractions import Fraction
from typing import Optional, Union

import av
import av.error

from stn_stab.io.errors import CorruptVideoError
from stn_stab.io.probe import ffmpeg_reason, open_input

__all__ = ["AudioPassthrough", "muxer_takes_stream"]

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


class AudioPassthrough:
    """Remux the first audio stream of ``source`` into ``output``, packet by packet.

    The packets are copied unchanged (no re-encode; timestamps are rescaled by the muxer from the source
    stream's time base to the output's). When the output container cannot hold the source codec
    (:func:`muxer_takes_stream`: e.g. ``pcm_u8`` in ``.mp4``, FLAC in ``.mov``) the audio is decoded and
    re-encoded to AAC instead, at the nearest sample rate AAC supports; :attr:`reencoded` tells which path was taken.
    All audio packets are kept, even past the end of the video.

    Packets are written in time order interleaved with the video: the writer calls :meth:`mux_until` with
    the time of the last video frame it wrote, and :meth:`finish` at the end.

    Args:
        source: file whose audio is copied; opened read-only.
        output: output container, before its first packet is muxed (streams cannot be added later).

    Attributes:
        active: False when ``source`` has no audio stream (then every method is a no-op).
        reencoded: True when the audio is re-encoded to AAC.
        packets_written: number of audio packets muxed so far.
    """

    def __init__(self, source: PathLike, output: "av.container.OutputContainer") -> None:
        self.source = os.fspath(source)
        self._output = output
        self._input = open_input(self.source)
        self.active = bool(self._input.streams.audio)
        self.reencoded = False
        self.packets_written = 0
        self._pending: Optional[av.Packet] = None
        self._exhausted = False
        if not self.active:
            self._input.close()
            return
        try:
            self._in_stream = self._input.streams.audio[0]
            if muxer_takes_stream(output.format.name, self._in_stream):
                self._out_stream = _add_copy_of(output, self._in_stream)
            else:
                self.reencoded = True
                self._out_stream = self._add_aac_stream(output)
            self._packets = self._input.demux(self._in_stream)
        except BaseException:
            self._input.close()
            raise

    def _add_aac_stream(self, output: "av.container.OutputContainer") -> "av.audio.stream.AudioStream":
        ctx = self._in_stream.codec_context
        rates = av.Codec("aac", "w").audio_rates or (ctx.sample_rate,)
        rate = min(rates, key=lambda r: abs(r - ctx.sample_rate))
        channels = ctx.layout.nb_channels if ctx.layout is not None else 2
        layout = _AAC_LAYOUTS.get(channels, "stereo")
        stream = output.add_stream("aac", rate=rate, layout=layout)
        self._rate = rate
        return stream

    def _next_packet(self) -> Optional["av.Packet"]:
        if self._pending is not None:
            packet, self._pending = self._pending, None
            return packet
        if self._exhausted:
            return None
        try:
            return next(self._packets)
        except StopIteration:
            self._exhausted = True
            return None
        except av.error.FFmpegError as err:
            raise CorruptVideoError(f"{self.source}: corrupt audio data ({ffmpeg_reason(err)})") from err

    def _write(self, packet: "av.Packet") -> None:
        if not self.reencoded:
            if packet.dts is None:  # the empty flush marker that ends a demux
                return
            packet.stream = self._out_stream
            self._output.mux(packet)
            self.packets_written += 1
            return
        try:
            frames = packet.decode()  # the empty marker flushes the decoder
        except av.error.FFmpegError as err:
            raise CorruptVideoError(f"{self.source}: corrupt audio data ({ffmpeg_reason(err)})") from err
        for frame in frames:
            # The AAC encoder numbers its own samples from 0; PyAV resamples and re-frames to 1024.
            frame.pts = None
            for out_packet in self._out_stream.encode(frame):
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
        """Mux every remaining packet, flush the AAC encoder if one is used, and close the source."""
        if not self.active:
            return
        self.mux_until(None)
        if self.reencoded:
            for out_packet in self._out_stream.encode(None):
                self._output.mux(out_packet)
                self.packets_written += 1
        self.close()

    def close(self) -> None:
        """Close the source file (safe to call more than once)."""
        self._input.close()
        self._pending = None
