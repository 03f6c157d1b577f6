"""Video file I/O: probing, a streaming frame reader and an atomic writer (frames and files, no motion).

The names are loaded on first use (PEP 562), so that the torch-free parts (:mod:`stn_stab.io.decoding`,
:mod:`stn_stab.io.probe`, ...) can be imported without loading torch, as the CLI does before it starts
decoding.
"""

import importlib
from typing import Any, List

# name -> module that defines it
_EXPORTS = {
    "AtomicOutputFile": "stn_stab.io.atomic",
    "AudioInfo": "stn_stab.io.probe",
    "AudioPassthrough": "stn_stab.io.audio",
    "CorruptVideoError": "stn_stab.io.errors",
    "DecodeReport": "stn_stab.io.decoding",
    "FormatLossWarning": "stn_stab.io.formats",
    "FrameBatch": "stn_stab.io.video",
    "FrameDecoder": "stn_stab.io.decoding",
    "NoVideoStreamError": "stn_stab.io.errors",
    "NotAVideoError": "stn_stab.io.errors",
    "OutputExistsError": "stn_stab.io.errors",
    "OutputPathError": "stn_stab.io.errors",
    "OutputWriteError": "stn_stab.io.errors",
    "SUPPORTED_OUTPUT_EXTENSIONS": "stn_stab.io.paths",
    "TooFewFramesError": "stn_stab.io.errors",
    "VideoDamageWarning": "stn_stab.io.decoding",
    "VideoError": "stn_stab.io.errors",
    "VideoInfo": "stn_stab.io.probe",
    "VideoNotFoundError": "stn_stab.io.errors",
    "VideoReader": "stn_stab.io.video",
    "VideoWriter": "stn_stab.io.video",
    "check_output_path": "stn_stab.io.paths",
    "output_pixel_format": "stn_stab.io.formats",
    "check_output_target": "stn_stab.io.paths",
    "probe_video": "stn_stab.io.probe",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name]), name)
    globals()[name] = value  # later lookups skip __getattr__
    return value


def __dir__() -> List[str]:
    return sorted(set(globals()) | set(__all__))
