"""stn_stab: video stabilisation with a Spatial Transformer Network (PyTorch + Kornia).

The file API is loaded on first use (PEP 562), so ``import stn_stab`` loads no torch:

* :func:`stabilize_file` / :func:`stabilize_files`: a video file (or many) in, stable ones out
  (:mod:`stn_stab.pipeline`);
* :func:`read_video` / :func:`write_video`: whole videos as ``(T, 3, H, W)`` tensors in ``[0, 1]``.
"""

import importlib
from typing import Any, List

__version__ = "0.1.0"

# name -> module that defines it
_EXPORTS = {
    "StabilizeError": "stn_stab.pipeline.errors",
    "StabilizeOptions": "stn_stab.pipeline.options",
    "StabilizeReport": "stn_stab.pipeline.file",
    "read_video": "stn_stab.pipeline.video",
    "stabilize_file": "stn_stab.pipeline.file",
    "stabilize_files": "stn_stab.pipeline.batch",
    "write_video": "stn_stab.pipeline.video",
}

__all__ = ["__version__", *sorted(_EXPORTS)]


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name]), name)
    globals()[name] = value  # later lookups skip __getattr__
    return value


def __dir__() -> List[str]:
    return sorted(set(globals()) | set(__all__))
