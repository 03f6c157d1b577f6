"""Video file I/O: probing, a streaming frame reader and an atomic writer (frames and files, no motion)."""

from stn_stab.io.atomic import AtomicOutputFile
from stn_stab.io.audio import AudioPassthrough
from stn_stab.io.errors import (
    CorruptVideoError,
    NotAVideoError,
    NoVideoStreamError,
    OutputPathError,
    TooFewFramesError,
    VideoError,
    VideoNotFoundError,
)
from stn_stab.io.paths import SUPPORTED_OUTPUT_EXTENSIONS, check_output_path, check_output_target
from stn_stab.io.probe import AudioInfo, VideoInfo, probe_video
from stn_stab.io.video import FrameBatch, VideoReader, VideoWriter

__all__ = [
    "AtomicOutputFile",
    "AudioInfo",
    "AudioPassthrough",
    "CorruptVideoError",
    "FrameBatch",
    "NoVideoStreamError",
    "NotAVideoError",
    "OutputPathError",
    "SUPPORTED_OUTPUT_EXTENSIONS",
    "TooFewFramesError",
    "VideoError",
    "VideoInfo",
    "VideoNotFoundError",
    "VideoReader",
    "VideoWriter",
    "check_output_path",
    "check_output_target",
    "probe_video",
]
