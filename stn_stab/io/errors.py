"""Typed errors of the video I/O layer.

Every error is a :class:`VideoError`, so a caller can catch the whole family at once. Each one also derives
from the builtin exception that describes it best (``FileNotFoundError``, ``ValueError`` or ``OSError``), so
code that already catches those keeps working. Messages are a single line that starts with the path, e.g.
``"input.mp4: no video stream (found: 1 audio)"``.
"""

__all__ = [
    "VideoError",
    "VideoNotFoundError",
    "NotAVideoError",
    "NoVideoStreamError",
    "TooFewFramesError",
    "CorruptVideoError",
    "OutputPathError",
    "OutputExistsError",
    "OutputWriteError",
]


class VideoError(Exception):
    """Base class of every error raised by :mod:`stn_stab.io`."""


class VideoNotFoundError(VideoError, FileNotFoundError):
    """The input path does not exist."""


class NotAVideoError(VideoError, ValueError):
    """The file exists but FFmpeg cannot open it as a media container (garbage bytes, a folder, text...)."""


class NoVideoStreamError(VideoError, ValueError):
    """The container opens but holds no video stream (e.g. an audio-only file)."""


class TooFewFramesError(VideoError, ValueError):
    """The video holds fewer frames than the caller needs (typically 0 or 1 frame for stabilisation)."""


class CorruptVideoError(VideoError, ValueError):
    """FFmpeg failed while demuxing or decoding, after the container had been opened."""


class OutputPathError(VideoError, ValueError, OSError):
    """The output path is unusable.

    Raised when it is the input file itself, when its folder is missing or not writable, when it names a
    folder, or when its extension is not a supported container. It is a ``ValueError`` (bad argument) and an
    ``OSError`` (file-system problem) at once, so either ``except`` catches it.
    """


class OutputWriteError(VideoError, OSError):
    """Writing an output failed after it had started: no space left on the device, a file-size limit, an I/O
    error. The message names the output the caller asked for, never the hidden temporary file it was being written
    to (which is deleted); ``errno`` is the original error's.
    """

    def __str__(self) -> str:  # the message alone, not OSError's "[Errno N] strerror: filename"
        return str(self.args[0]) if self.args else ""


class OutputExistsError(OutputPathError, FileExistsError):
    """The output exists already and the caller did not allow replacing it (``overwrite=False``)."""
