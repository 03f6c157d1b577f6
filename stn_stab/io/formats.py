"""Which pixel format an output gets: the input's chroma subsampling and bit depth, where the encoder has them."""

from typing import NamedTuple, Optional, Tuple

import av
import av.error

from stn_stab.io.probe import VideoInfo

__all__ = ["FormatLossWarning", "OutputFormat", "chroma_and_depth", "output_pixel_format"]

# (chroma name, bit depth) -> the YUV pixel format that stores it
_YUV = {("4:2:0", 8): "yuv420p", ("4:2:2", 8): "yuv422p", ("4:4:4", 8): "yuv444p",
        ("4:2:0", 10): "yuv420p10le", ("4:2:2", 10): "yuv422p10le", ("4:4:4", 10): "yuv444p10le",
        ("4:2:0", 12): "yuv420p12le", ("4:2:2", 12): "yuv422p12le", ("4:4:4", 12): "yuv444p12le"}


class FormatLossWarning(RuntimeWarning):
    """The output cannot keep the input's chroma resolution or bit depth with the chosen encoder."""


class OutputFormat(NamedTuple):
    """The output's pixel format, and what of the input's format it loses (``None``: nothing)."""

    pix_fmt: str
    loss: Optional[str]


def chroma_and_depth(pix_fmt: str) -> Tuple[str, int]:
    """``("4:2:0", 8)`` for ``yuv420p``, ``("4:4:4", 10)`` for ``gbrp10le`` or ``yuv444p10le``, ...

    RGB and grey formats count as 4:4:4 (every pixel has its own colour); an unknown one as ``("4:2:0", 8)``.
    """
    try:
        fmt = av.VideoFormat(pix_fmt, 4, 4)
    except (ValueError, av.error.FFmpegError):
        return "4:2:0", 8
    components = [c for c in fmt.components if not c.is_alpha]
    if not components:
        return "4:2:0", 8
    depth = max(int(c.bits) for c in components)
    chroma = [c for c in components if c.is_chroma]
    if not chroma:
        return "4:4:4", depth
    sub_w = min(c.width for c in chroma) < 4
    sub_h = min(c.height for c in chroma) < 4
    return ("4:2:0" if sub_h else "4:2:2") if sub_w else "4:4:4", depth


def output_pixel_format(info: VideoInfo, codec: str = "libx264") -> OutputFormat:
    """The pixel format to encode ``info``'s video with ``codec``: its chroma subsampling and bit depth kept
    where the encoder supports them (libx264: 4:2:0 / 4:2:2 / 4:4:4 at 8 or 10 bits, the High 10 / 4:2:2 /
    4:4:4 profiles), else the nearest it has, with the loss described once.

    Depths above the encoder's are stored at its largest (12 -> 10 for libx264); a finer chroma than it has
    falls back to 4:2:0. Note that the stabiliser renders 8-bit frames: a 10-bit output keeps the input's
    format (players, editing chains), not two more bits of its precision.

    Args:
        info: the input's :func:`~stn_stab.io.probe.probe_video`.
        codec: the FFmpeg encoder.

    Returns:
        An :class:`OutputFormat`; ``loss`` is a sentence such as ``"libx264 cannot store 4:4:4 at 12 bits;
        written as 4:4:4 at 10 bits"``, or ``None``.

    Raises:
        ValueError: ``codec`` is not an encoder of this FFmpeg.
    """
    try:
        supported = {fmt.name for fmt in (av.Codec(codec, "w").video_formats or ())}
    except (ValueError, av.error.FFmpegError) as err:
        raise ValueError(f"{codec}: not a video encoder of this FFmpeg build") from err
    chroma, depth = chroma_and_depth(info.pix_fmt)
    depth = 8 if depth <= 8 else (10 if depth <= 10 else 12)
    candidates = [(chroma, d) for d in (depth, 12, 10, 8) if d <= depth] + \
                 [("4:2:0", d) for d in (depth, 12, 10, 8) if d <= depth]
    for want_chroma, want_depth in candidates:
        name = _YUV.get((want_chroma, want_depth))
        if name is not None and name in supported:
            if (want_chroma, want_depth) == (chroma, depth):
                return OutputFormat(name, None)
            return OutputFormat(name, f"{codec} cannot store {chroma} at {depth} bits; written as "
                                      f"{want_chroma} at {want_depth} bits")
    fallback = "yuv420p" if "yuv420p" in supported or not supported else sorted(supported)[0]
    return OutputFormat(fallback, f"{codec} cannot store {chroma} at {depth} bits; written as {fallback}")
