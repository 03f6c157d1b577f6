"""Input and hyper-parameter checks shared by the smoothing filters (TorchScript compatible)."""

import math

import torch
from torch import Tensor

from stn_stab.checks import check_finite


def check_trajectory(path: Tensor) -> None:
    """Check that ``path`` is a finite float32/float64 camera trajectory of shape ``(B, T, P)``.

    Args:
        path: the trajectory, ``(B, T, P)``: ``B`` sequences of ``T`` frames with ``P`` parameters each
            (e.g. the 8 free entries of a homography, or the x/y translation).

    Raises:
        TypeError: if ``path`` is not a tensor, or its dtype is not float32/float64.
        ValueError: if ``path`` is not 3-D, has no frames, or holds NaN/inf.
    """
    if not isinstance(path, torch.Tensor):
        raise TypeError(f"path must be a torch.Tensor of shape (B, T, P), got {type(path)}")
    if path.dtype != torch.float32 and path.dtype != torch.float64:
        raise TypeError(f"path must be float32 or float64, got dtype {path.dtype}")
    if path.dim() != 3:
        raise ValueError(f"path must have shape (B, T, P), got {path.dim()} dimensions")
    if path.shape[1] < 1:
        raise ValueError(f"path must hold at least one frame (T >= 1), got T = {path.shape[1]}")
    check_finite(path, "path holds NaN or infinite values")


def check_window(window: int, name: str = "window") -> None:
    """Raise ValueError unless ``window`` (a number of frames) is >= 1."""
    if window < 1:
        raise ValueError(f"{name} must be >= 1 frame, got {window}")


def check_positive(value: float, name: str) -> None:
    """Raise ValueError unless ``value`` is finite and > 0."""
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name} must be finite and > 0, got {value}")


def check_alpha(alpha: float) -> None:
    """Raise ValueError unless the smoothing factor ``alpha`` lies in (0, 1]."""
    if not (alpha > 0.0 and alpha <= 1.0):
        raise ValueError(f"alpha must lie in (0, 1], got {alpha}")


def check_integer_level(level: float, name: str) -> int:
    """Return ``level`` as an int, raising ValueError (not silently rounding) if it has a fraction."""
    if not math.isfinite(level) or level != math.floor(level):
        raise ValueError(f"{name} must be a whole number of frames, got {level}")
    return int(level)
