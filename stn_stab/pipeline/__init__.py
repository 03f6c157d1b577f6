"""The file pipeline between the modules and the command line: typed options, the two-pass file run and runs
over many files.

The names are loaded on first use (PEP 562): the options (:mod:`stn_stab.pipeline.options`) load no torch.
"""

import importlib
from typing import Any, List

# name -> module that defines it
_EXPORTS = {
    "StabilizeError": "stn_stab.pipeline.errors",
    "StabilizeOptions": "stn_stab.pipeline.options",
    "StabilizeReport": "stn_stab.pipeline.file",
    "stabilize_file": "stn_stab.pipeline.file",
    "stabilize_files": "stn_stab.pipeline.batch",
    "read_video": "stn_stab.pipeline.video",
    "write_video": "stn_stab.pipeline.video",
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
