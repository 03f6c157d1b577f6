"""Streaming video reader and atomic video writer: files <-> ``(N, 3, H, W)`` frame tensors, via PyAV.

Frames are RGB, channel-first, float in ``[0, 1]`` (or ``uint8`` in ``[0, 255]`` for the writer). Timestamps
(``pts``) are ints in the video stream's ``time_base`` (a :class:`fractions.Fraction` of a second), so a
variable-frame-rate video can be read and written back with the same timing.
"""

import math
import numbers
import os
from fractions import Fraction
from typing import Dict, Iterable, Iterator, List, NamedTuple, Optional, Tuple, Union

import av
import av.error
import numpy as np
import torch

from stn_stab.io.atomic import AtomicOutputFile, write_error
from stn_stab.io.audio import AudioPassthrough
from stn_stab.io.decoding import PIXEL_FORMATS, DecodeReport, FrameDecoder, check_int
from stn_stab.io.errors import VideoError
from stn_stab.io.paths import check_output_path, check_output_target
from stn_stab.io.probe import (
    ColorTags,
    VideoInfo,
    normalise_rotation,
    probe_video,
)

__all__ = ["ColorTags", "FrameBatch", "VideoReader", "VideoWriter", "VideoInfo", "probe_video", "PIXEL_FORMATS"]

PathLike = Union[str, "os.PathLike[str]"]
FrameRate = Union[int, float, Fraction]  # any numbers.Real

# Encoders that take x264-style rate-control options.
_CRF_CODECS = ("libx264", "libx264rgb", "libx265")


class FrameBatch(NamedTuple):
    """A batch of consecutive decoded frames.

    Attributes:
        frames: ``(N, C, H, W)`` frames in ``[0, 1]`` (or uint8), ``C`` 3 for RGB and 1 for grey / luma
            (``N <= batch_size``), on the reader's device; packed I420 ``(N, H * 3 // 2, W)`` uint8 for
            ``yuv420p``.
        pts: the ``N`` presentation timestamps, ints in the stream's ``time_base``.
        index: index of ``frames[0]`` in the video (0 for the first frame).
    """

    frames: torch.Tensor
    pts: List[int]
    index: int


class VideoReader:
    """Iterate over a video file in batches of RGB frames, decoding lazily.

    By default every pixel format is converted with ``frame.to_ndarray(format='rgb24')``: grey becomes R = G = B,
    alpha is dropped (not composited), and 10/12/16-bit video is reduced to 8 bits per channel before the
    division by 255. Decoding uses FFmpeg's threads (``thread_type='AUTO'``) unless ``decode_threads`` says
    otherwise. Memory stays bounded: the
    reader keeps one ``uint8`` batch buffer and never references a batch it has yielded. Each ``iter()``
    opens the file anew, so a reader can be iterated several times.

    Damage (see :class:`~stn_stab.io.decoding.FrameDecoder`): a packet that fails to decode or that the demuxer
    flags as corrupt is skipped (its frame dropped, the others keep their timestamps), and a file that ends
    before the frames its header or duration states gives a :class:`~stn_stab.io.decoding.VideoDamageWarning`;
    :attr:`last_report` counts both. With ``strict`` either is a :class:`CorruptVideoError` (after the
    batches before it were yielded).

    Timestamps: ``pts`` are the decoded frames' ``pts``; when a container gives none (raw streams), the
    best-effort timestamp is used, else one frame interval after the previous frame.

    Args:
        path: the video file.
        device: device of the yielded frames (the ``uint8`` batch is moved before the float conversion).
        batch_size: most frames per batch; the last batch may be smaller.
        max_frames: stop after this many frames (``None``: read all).
        dtype: floating dtype of the yielded frames, or ``torch.uint8``.
        pixel_format: one of :data:`PIXEL_FORMATS`. ``luma`` and ``yuv420p`` skip FFmpeg's colour conversion
            when the file stores 8-bit 4:2:0 (almost every H.264 file); other formats are converted
            (``yuv420p`` then needs an even size).
        shrink: ``gray`` / ``luma`` only: average ``shrink x shrink`` pixel blocks while reading (``cv2.resize``
            ``INTER_AREA``, exact block means at an integer factor), giving ``(H // shrink, W // shrink)`` frames;
            the last ``H % shrink`` rows and ``W % shrink`` columns are left out. Block ``(i, j)`` is centred
            on pixel ``(shrink * (j + 0.5) - 0.5, shrink * (i + 0.5) - 0.5)``. The motion pass reads 720p
            frames this way at a ninth of the pixels, without copying the full-size planes.
        decode_threads: FFmpeg decoding threads; 0 (default) lets FFmpeg choose (one per core). 1 decodes
            on the calling thread only: for a reader that runs in its own thread beside other work (the
            CLI's motion pass), where FFmpeg's extra threads would only compete for the same cores.
        info: the file's :class:`VideoInfo` when it was probed already (else it is probed here).
        strict: damage is an error, not a warning (see above).

    Attributes:
        info: the :class:`VideoInfo` of the file (probed on construction, so bad files fail early).
        time_base: unit of the yielded ``pts``, ``info.time_base``.

    Raises:
        VideoNotFoundError, NotAVideoError, NoVideoStreamError: on construction, see :func:`probe_video`.
        CorruptVideoError: during iteration, when nothing decodes, or on damage with ``strict``; the batches
            before it have been yielded already.

    Example:
        >>> for batch in VideoReader("clip.mp4", batch_size=8):  # doctest: +SKIP
        ...     batch.frames.shape  # (8, 3, H, W)
    """

    def __init__(
        self,
        path: PathLike,
        device: Union[str, torch.device] = "cpu",
        batch_size: int = 16,
        max_frames: Optional[int] = None,
        dtype: torch.dtype = torch.float32,
        pixel_format: str = "rgb24",
        shrink: int = 1,
        decode_threads: int = 0,
        info: Optional[VideoInfo] = None,
        strict: bool = False,
    ) -> None:
        self.batch_size = check_int("batch_size", batch_size, 1)
        if not isinstance(dtype, torch.dtype) or not (dtype.is_floating_point or dtype == torch.uint8):
            raise TypeError(f"dtype must be a floating torch.dtype or torch.uint8, got {dtype}")
        if pixel_format == "yuv420p" and dtype != torch.uint8:
            raise ValueError("pixel_format 'yuv420p' gives packed uint8 planes: use dtype=torch.uint8")
        self.decoder = FrameDecoder(path, pixel_format, shrink, decode_threads, max_frames, info, strict)
        self.channels = 3 if pixel_format == "rgb24" else 1
        self.device = torch.device(device)
        self.dtype = dtype

    @property
    def path(self) -> str:
        return self.decoder.config.path

    @property
    def pixel_format(self) -> str:
        return self.decoder.config.pixel_format

    @property
    def shrink(self) -> int:
        return self.decoder.config.shrink

    @property
    def max_frames(self) -> Optional[int]:
        return self.decoder.config.max_frames

    @property
    def info(self) -> VideoInfo:
        """The file's :class:`VideoInfo`."""
        return self.decoder.info

    @property
    def last_report(self) -> Optional[DecodeReport]:
        """The :class:`~stn_stab.io.decoding.DecodeReport` of the latest iteration (``None`` before the first)."""
        return self.decoder.last_report

    @property
    def time_base(self) -> Fraction:
        """Unit of the yielded ``pts``, ``info.time_base``."""
        return self.info.time_base

    @property
    def output_size(self) -> Tuple[int, int]:
        """``(width, height)`` of the yielded frames (the video's, divided by ``shrink``)."""
        return self.decoder.output_size

    @property
    def num_frames(self) -> int:
        """Frames the iteration will yield (``info.num_frames`` capped by ``max_frames``)."""
        if self.max_frames is None:
            return self.info.num_frames
        return min(self.info.num_frames, self.max_frames)

    def __iter__(self) -> Iterator[FrameBatch]:
        return self.batches_from(iter(self.decoder))

    def batches_from(self, decoded: Iterable[Tuple[np.ndarray, int]]) -> Iterator[FrameBatch]:
        """Batch frames that a :class:`FrameDecoder` with this reader's ``decoder.config`` decodes.

        ``iter(reader)`` is ``reader.batches_from(reader.decoder)``. This lets a decoder that was started
        elsewhere (in a thread, before torch loaded: :mod:`stn_stab.motion_input`) feed the reader.
        """
        out_w, out_h = self.output_size
        rows = self.info.height * 3 // 2 if self.pixel_format == "yuv420p" else out_h
        # a new buffer per batch, so that a yielded batch may be the buffer itself (packed planes on the CPU):
        # one copy per frame fewer than reusing one buffer and copying it out
        shape = (self.batch_size, rows, out_w, self.channels)
        buffer = torch.empty(shape, dtype=torch.uint8)
        pts: List[int] = []
        first_index = 0
        index = 0
        for array, stamp in decoded:
            # a 2-D plane (possibly a strided view) gets its channel axis as a view: one copy, into the buffer
            source = torch.from_numpy(array)
            source = source.unsqueeze(-1) if source.dim() == 2 else source.reshape(rows, out_w, self.channels)
            buffer[len(pts)].copy_(source)
            pts.append(stamp)
            index += 1
            if len(pts) == self.batch_size:
                yield FrameBatch(self._to_output(buffer), pts, first_index)
                buffer = torch.empty(shape, dtype=torch.uint8)
                pts = []
                first_index = index
        if pts:
            yield FrameBatch(self._to_output(buffer[: len(pts)]), pts, first_index)

    def _to_output(self, frames_u8: torch.Tensor) -> torch.Tensor:
        """``(N, H, W, C)`` uint8 -> ``(N, C, H, W)`` float in ``[0, 1]`` (or uint8) on the target device.

        ``frames_u8`` is the batch's own buffer: the result may share its memory.
        """
        if self.pixel_format == "yuv420p":  # packed planes (N, H * 3 / 2, W, 1): no channel axis
            return frames_u8[..., 0].to(self.device)
        frames = frames_u8.to(self.device).permute(0, 3, 1, 2)
        if self.dtype == torch.uint8:
            return frames.contiguous()
        return frames.to(dtype=self.dtype, memory_format=torch.contiguous_format).div_(255.0)


def _to_fraction(name: str, value: FrameRate) -> Fraction:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be an int, float or Fraction, got {type(value).__name__}")
    if not math.isfinite(float(value)) or value <= 0:
        raise ValueError(f"{name} must be positive and finite, got {value}")
    if isinstance(value, numbers.Rational):
        return Fraction(int(value.numerator), int(value.denominator))
    return Fraction(float(value)).limit_denominator(100_000)  # 29.97002997... -> 30000/1001


def _chroma_even_size(width: int, height: int, pix_fmt: str) -> Tuple[int, int]:
    """Largest size <= (width, height) that the chroma subsampling of ``pix_fmt`` allows (crop <= 1 px)."""
    luma, *others = av.VideoFormat(pix_fmt, 2, 2).components
    chroma = [c for c in others if c.is_chroma]
    sub_w = any(c.width < luma.width for c in chroma)
    sub_h = any(c.height < luma.height for c in chroma)
    return (width - width % 2 if sub_w else width), (height - height % 2 if sub_h else height)


class VideoWriter:
    """Encode ``(N, 3, H, W)`` RGB frame tensors into a video file, atomically.

    The file is written to a hidden temporary file next to ``path`` (``.name.tmp-<pid>-<host>-<random>.ext``)
    and renamed onto ``path`` by :meth:`close` only when everything succeeded; on an exception (inside the
    ``with`` block, or while encoding) the temporary file is deleted and an existing ``path`` is left untouched.
    One left by a killed run (SIGKILL) is removed by the next writer of ``path``
    (:func:`~stn_stab.io.atomic.remove_stale_temporaries`).

    Timing: with ``pts`` given to :meth:`write`, the frames keep those timestamps, read in ``time_base``
    units (pass the input's ``info.time_base`` with the reader's pts), so a variable frame rate is
    preserved. Without ``pts`` the frames are spaced ``1 / fps`` apart, starting at 0. The muxer may store
    timestamps in a coarser unit of its own (Matroska: 1 ms), rounding them.

    Size: ``width`` x ``height`` is the size of the frames given to :meth:`write`. Pixel formats with
    subsampled chroma (``yuv420p`` needs even sizes) get the last row and/or column cropped, i.e. at most
    1 px (no padding, no scaling); :attr:`output_size` tells the encoded size.

    Rotation: ``rotation`` (degrees counter-clockwise, :attr:`VideoInfo.rotation`) is stored as the stream's
    display matrix, so players show the output as they show the input. The pixels are not rotated.

    Audio and subtitles: with ``audio_from`` (usually the input file), every audio and subtitle stream is
    remuxed without re-encoding, interleaved with the video; audio codecs the container cannot hold are
    re-encoded to AAC, subtitles it cannot hold are dropped with a
    :class:`~stn_stab.io.audio.StreamDroppedWarning` naming each (see :class:`~stn_stab.io.audio.AudioPassthrough`).
    A file without them gives a video without them.

    Args:
        path: output file; extension in :data:`~stn_stab.io.paths.SUPPORTED_OUTPUT_EXTENSIONS`.
        fps: frame rate (a ``Fraction`` such as ``info.fps_fraction`` is exact).
        width: width of the frames to write.
        height: height of the frames to write.
        codec: FFmpeg encoder name.
        crf: constant rate factor (x264/x265 only; 0 is lossless for 8 bit).
        preset: x264/x265 speed preset.
        pix_fmt: pixel format of the encoded video.
        time_base: unit of the ``pts`` given to :meth:`write` (default ``1 / fps``).
        rotation: display rotation to store, ``None`` or 0 for none.
        audio_from: file whose audio and subtitle tracks are copied, ``None`` for none.
        options: extra encoder options, e.g. ``{"qp": "0"}``.
        color: colour tags (matrix, range, primaries, transfer) to store: the input's (``info.color``) when
            its YUV planes are written as they are (:meth:`write_yuv420`); ``None``: unspecified.
        sample_aspect_ratio: the shape of a pixel to store (``info.sample_aspect_ratio``: a crop keeps the
            input's, so players show the output as wide as the input); ``None``: unstated (square).
        overwrite: whether an existing ``path`` may be replaced; False refuses it here and never replaces a
            file that appears while writing (:class:`~stn_stab.io.atomic.AtomicOutputFile`).
        strict: damaged audio or subtitle packets are an error instead of being skipped with a warning.

    Errors of writing (no space left on the device, a file-size limit, an I/O error), here or in :meth:`write`
    and :meth:`close`, are :class:`~stn_stab.io.errors.OutputWriteError` s that name ``path``, never the
    temporary file (which is deleted).

    Raises:
        TypeError, ValueError: bad arguments.
        OutputPathError: see :func:`~stn_stab.io.paths.check_output_target`; also when ``path`` is the
            ``audio_from`` file.
        OutputWriteError: the temporary file cannot be opened for writing.
        OutputExistsError: ``path`` exists and ``overwrite`` is False.

    Example:
        >>> with VideoWriter("out.mp4", fps=info.fps_fraction, width=64, height=48,
        ...                  time_base=info.time_base, rotation=info.rotation) as writer:  # doctest: +SKIP
        ...     for batch in VideoReader("in.mp4"):
        ...         writer.write(batch.frames, batch.pts)
    """

    def __init__(
        self,
        path: PathLike,
        fps: FrameRate,
        width: int,
        height: int,
        codec: str = "libx264",
        crf: Optional[int] = 18,
        preset: Optional[str] = "veryfast",
        pix_fmt: str = "yuv420p",
        time_base: Optional[Fraction] = None,
        rotation: Optional[float] = None,
        audio_from: Optional[PathLike] = None,
        options: Optional[Dict[str, str]] = None,
        color: Optional[ColorTags] = None,
        sample_aspect_ratio: Optional[Fraction] = None,
        overwrite: bool = True,
        strict: bool = False,
    ) -> None:
        self.path = os.fspath(path)
        self.fps = _to_fraction("fps", fps)
        self.width = check_int("width", width, 1)
        self.height = check_int("height", height, 1)
        if time_base is not None:
            if isinstance(time_base, (bool, float)) or not isinstance(time_base, (int, Fraction)):
                raise TypeError(f"time_base must be a Fraction, got {type(time_base).__name__}")
            if time_base <= 0:
                raise ValueError(f"time_base must be positive, got {time_base}")
        self.time_base = Fraction(time_base) if time_base is not None else 1 / self.fps
        self.sample_aspect_ratio = (None if sample_aspect_ratio is None
                                    else _to_fraction("sample_aspect_ratio", sample_aspect_ratio))
        try:
            av.VideoFormat(pix_fmt)
        except (ValueError, av.error.FFmpegError) as err:
            raise ValueError(f"unknown pixel format {pix_fmt!r}") from err
        self.output_size = _chroma_even_size(self.width, self.height, pix_fmt)
        if min(self.output_size) < 1:
            raise ValueError(f"frames of {self.width}x{self.height} are too small for {pix_fmt}")
        check_output_target(self.path, overwrite)
        if audio_from is not None:
            check_output_path(audio_from, self.path)  # never replace the file we read audio from

        encoder_options = dict(options or {})
        if codec in _CRF_CODECS:
            if crf is not None:
                encoder_options.setdefault("crf", str(crf))
            if preset is not None:
                encoder_options.setdefault("preset", preset)

        self.frames_written = 0
        self._closed = False
        self._with_pts: Optional[bool] = None
        self._last_pts: Optional[int] = None
        self._audio: Optional[AudioPassthrough] = None
        self._file = AtomicOutputFile(self.path, overwrite)
        try:
            self._container = av.open(self._file.temp_path, mode="w")
            stream = self._container.add_stream(codec, rate=self.fps, options=encoder_options)
            stream.width, stream.height = self.output_size
            stream.pix_fmt = pix_fmt
            if codec in _CRF_CODECS:
                # frame-parallel encoding, as the ffmpeg command line does (PyAV's default is slice threads):
                # x264 encodes faster that way on few cores
                stream.codec_context.thread_type = "FRAME"
            if self.sample_aspect_ratio is not None:
                stream.codec_context.sample_aspect_ratio = self.sample_aspect_ratio
            if color is not None:
                for name, value in color._asdict().items():
                    setattr(stream.codec_context, name, value)
            stream.codec_context.time_base = self.time_base
            stream.time_base = self.time_base  # a hint; the muxer may pick its own unit
            if rotation:
                self._set_rotation(stream, float(rotation))
            self._stream = stream
            if audio_from is not None:
                self._audio = AudioPassthrough(audio_from, self._container, strict=strict)
        except BaseException as err:
            self._abort()
            self._raise_named(err)
            raise

    def _raise_named(self, err: BaseException) -> None:
        """Raise an :class:`~stn_stab.io.errors.OutputWriteError` naming :attr:`path` for an error of writing the
        temporary file (no space left, an I/O error: FFmpeg names the temporary file); return for other errors."""
        if isinstance(err, VideoError) or not isinstance(err, Exception):
            return
        temp = getattr(getattr(self, "_file", None), "temp_path", None)
        if isinstance(err, OSError) or (temp is not None and temp in str(err)):
            raise write_error(self.path, err, "cannot write the video") from None

    @staticmethod
    def _set_rotation(stream, degrees: float) -> None:
        if hasattr(stream, "set_display_rotation"):  # PyAV >= 16: coded display-matrix side data
            stream.set_display_rotation(normalise_rotation(degrees))
        else:  # older FFmpeg muxers turn the clockwise 'rotate' tag into a display matrix
            stream.metadata["rotate"] = str((-normalise_rotation(degrees)) % 360)

    @property
    def audio_reencoded(self) -> bool:
        """True when the audio of ``audio_from`` is re-encoded to AAC instead of copied."""
        return self._audio is not None and self._audio.reencoded

    @property
    def has_audio(self) -> bool:
        """True when the output gets an audio stream."""
        return self._audio is not None and any(t.kind == "audio" for t in self._audio.tracks)

    @property
    def kept_streams(self) -> List[str]:
        """The audio and subtitle streams of ``audio_from`` the output gets, described as
        :func:`~stn_stab.io.audio.describe_stream` does (``[]`` without ``audio_from``)."""
        return [] if self._audio is None else [t.description for t in self._audio.tracks]

    @property
    def dropped_streams(self) -> List[str]:
        """Why each audio or subtitle stream of ``audio_from`` that the output cannot hold was dropped."""
        return [] if self._audio is None else list(self._audio.dropped)

    def __enter__(self) -> "VideoWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self._abort()

    def __del__(self) -> None:
        # A writer dropped without close() must not leave its temporary file behind.
        if not getattr(self, "_closed", True):
            self._abort()

    def _frames_to_uint8(self, frames: torch.Tensor) -> np.ndarray:
        """``(N, 3, H, W)`` float in [0, 1] or uint8 -> ``(N, H', W', 3)`` uint8, cropped to output_size."""
        out_w, out_h = self.output_size
        frames = frames.detach()[:, :, :out_h, :out_w]
        if frames.dtype != torch.uint8:
            frames = frames.clamp(0.0, 1.0).mul(255.0).round_().to(torch.uint8)
        return frames.permute(0, 2, 3, 1).contiguous().cpu().numpy()

    def _check_write_args(self, frames: torch.Tensor, pts: Optional[List[int]]) -> None:
        if self._closed:
            raise ValueError(f"{self.path}: write() on a closed VideoWriter")
        if not isinstance(frames, torch.Tensor):
            raise TypeError(f"frames must be a torch.Tensor, got {type(frames).__name__}")
        if frames.dtype != torch.uint8 and not frames.dtype.is_floating_point:
            raise TypeError(f"frames must be uint8 or floating point, got {frames.dtype}")
        if frames.dim() != 4 or frames.shape[1] != 3 or tuple(frames.shape[2:]) != (self.height, self.width):
            raise ValueError(
                f"frames must have shape (N, 3, {self.height}, {self.width}), got {tuple(frames.shape)}"
            )
        self._check_pts(frames.shape[0], pts)

    def _check_pts(self, num: int, pts: Optional[List[int]]) -> None:
        with_pts = pts is not None
        if self._with_pts is not None and with_pts != self._with_pts:
            raise ValueError("give pts to every write() call or to none of them")
        if pts is None:
            return
        if len(pts) != num:
            raise ValueError(f"got {len(pts)} pts for {num} frames")
        previous = self._last_pts
        for stamp in pts:
            if isinstance(stamp, bool) or not isinstance(stamp, (int, np.integer)):
                raise TypeError(f"pts must be ints, got {type(stamp).__name__}")
            if previous is not None and stamp <= previous:
                raise ValueError(f"pts must increase strictly, got {stamp} after {previous}")
            previous = int(stamp)

    def write(self, frames: torch.Tensor, pts: Optional[List[int]] = None) -> None:
        """Encode a batch of frames.

        Args:
            frames: ``(N, 3, height, width)`` RGB, float in ``[0, 1]`` (clamped) or uint8, any device.
            pts: ``N`` strictly increasing timestamps in ``time_base`` units, or ``None`` for constant
                ``fps`` (then for every call).

        Raises:
            TypeError: ``frames`` is not a uint8/float tensor, or a pts is not an int.
            ValueError: wrong shape, pts count or order, or the writer is closed.
        """
        self._check_write_args(frames, pts)
        self._encode(self._frames_to_uint8(frames), "rgb24", pts)

    def write_yuv420(self, frames: torch.Tensor, pts: Optional[List[int]] = None) -> None:
        """Encode a batch of packed I420 frames (``yuv420p`` planes, no colour conversion).

        Args:
            frames: ``(N, height * 3 // 2, width)`` uint8 (see :mod:`stn_stab.synthesis.yuv420_render`); the
                writer's ``pix_fmt`` must be ``yuv420p`` and its size even.
            pts: as for :meth:`write`.

        Raises:
            TypeError, ValueError: as for :meth:`write`.
        """
        if self._closed:
            raise ValueError(f"{self.path}: write_yuv420() on a closed VideoWriter")
        if not isinstance(frames, torch.Tensor) or frames.dtype != torch.uint8:
            raise TypeError("frames must be a uint8 torch.Tensor of packed I420 planes")
        if self._stream.pix_fmt != "yuv420p" or self.output_size != (self.width, self.height):
            raise ValueError("write_yuv420 needs a yuv420p writer of an even size")
        if frames.dim() != 3 or tuple(frames.shape[1:]) != (self.height * 3 // 2, self.width):
            raise ValueError(f"frames must have shape (N, {self.height * 3 // 2}, {self.width}), "
                             f"got {tuple(frames.shape)}")
        self._check_pts(frames.shape[0], pts)
        self._encode(frames.detach().cpu().contiguous().numpy(), "yuv420p", pts)

    def _encode(self, images: np.ndarray, pix_fmt: str, pts: Optional[List[int]]) -> None:
        self._with_pts = pts is not None
        # packed I420 goes to the encoder as it is, without a copy (x264 copies each picture into frames of its
        # own): the same bytes out, one copy of every frame less
        make_frame = av.VideoFrame.from_numpy_buffer if pix_fmt == "yuv420p" else av.VideoFrame.from_ndarray
        try:
            for i in range(images.shape[0]):
                if pts is not None:
                    stamp = int(pts[i])
                else:  # frame number -> time_base units (the identity when time_base == 1 / fps)
                    stamp = round(self.frames_written / (self.fps * self.time_base))
                frame = make_frame(images[i], format=pix_fmt)
                frame.pts = stamp
                frame.time_base = self.time_base
                for packet in self._stream.encode(frame):
                    self._container.mux(packet)
                self._last_pts = stamp
                self.frames_written += 1
            if self._audio is not None:
                self._audio.mux_until(float(self._last_pts * self.time_base))
        except BaseException as err:
            self._abort()
            self._raise_named(err)
            raise

    def close(self) -> None:
        """Flush the encoder, finish the audio, and move the file onto ``path``.

        Raises:
            ValueError: no frame was written (then no file is created).
            OutputWriteError: writing failed (no space left...); the message names :attr:`path`.
        """
        if self._closed:
            return
        try:
            if self.frames_written == 0:
                raise ValueError(f"{self.path}: no frames were written")
            for packet in self._stream.encode(None):
                self._container.mux(packet)
            if self._audio is not None:
                self._audio.finish()
            self._container.close()
            self._file.commit()
        except BaseException as err:
            self._abort()
            self._raise_named(err)
            raise
        self._closed = True

    def _abort(self) -> None:
        """Drop everything written so far: close the files and delete the temporary file.

        The temporary file is deleted even when a second interrupt arrives meanwhile (that one is raised after).
        """
        self._closed = True
        try:
            if self._audio is not None:
                try:
                    self._audio.close()
                except Exception:
                    pass
            container = getattr(self, "_container", None)
            if container is not None:
                try:
                    container.close()
                except Exception:  # a half-written container may fail to write its trailer; it is deleted anyway
                    pass
        finally:
            file = getattr(self, "_file", None)
            if file is not None:
                file.discard()
