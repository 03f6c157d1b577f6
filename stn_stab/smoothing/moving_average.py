"""Moving averages of a camera trajectory (thesis Ch. 5, outputs i and ii)."""

import torch
from torch import Tensor, nn

from stn_stab.smoothing._checks import check_trajectory, check_window
from stn_stab.smoothing._convolve import causal_convolve, correlate_valid, path_to_rows, rows_to_path
from stn_stab.smoothing._padding import pad_nearest


def moving_average(path: Tensor, window: int, causal: bool = True) -> Tensor:
    """Moving average along time of each parameter of a trajectory.

    ``causal=True``: ``y[t]`` is the mean of ``x[t - window + 1 .. t]``. Over the first ``window - 1`` frames
    only ``t + 1`` samples exist and ``y[t]`` is their mean (a shrinking window, no zero padding).

    ``causal=False``: ``y[t]`` is the mean of ``x[t - window // 2 .. t + (window - 1) // 2]`` with the
    edges extended by repeating the end samples; this equals
    ``scipy.ndimage.uniform_filter1d(x, window, mode='nearest')`` for every window: an odd window is
    centred, an even window takes one sample more from the past than from the future (scipy's convention).

    Args:
        path: trajectory, ``(B, T, P)``, float32/float64.
        window: number of frames averaged, >= 1.
        causal: use past frames only (``True``) or a centred window.

    Returns:
        The smoothed trajectory, ``(B, T, P)``, same dtype and device.

    Raises:
        TypeError: if ``path`` is not a float32/float64 tensor.
        ValueError: if ``path`` is not ``(B, T, P)`` or not finite, or ``window < 1``.
    """
    check_trajectory(path)
    check_window(window)
    batch, frames, params = path.shape
    rows = path_to_rows(path)
    # Averages are shift-equivariant: removing the first sample keeps float32 sums small and makes a
    # constant trajectory come out exactly constant.
    first = rows[:, :1]
    shifted = rows - first
    if causal:
        sums = causal_convolve(shifted, torch.ones([window], dtype=torch.float64))
        counts = torch.arange(1, frames + 1, dtype=rows.dtype, device=rows.device).clamp(max=window)
        smoothed = first + sums / counts
    else:
        before = window // 2
        padded = pad_nearest(shifted, before, window - 1 - before)
        weights = torch.full([window], 1.0 / window, dtype=torch.float64)
        smoothed = first + correlate_valid(padded, weights)
    return rows_to_path(smoothed, batch, params)


def dual_moving_average(path: Tensor, window: int = 20) -> Tensor:
    """Mean of the causal ``window``- and ``window // 2``-frame moving averages (thesis Ch. 5, output ii).

    The long average smooths long-term motion, the short one keeps the result closer to recent motion.
    For odd ``window`` the short window is ``window // 2`` (rounded down, at least 1).

    Args:
        path: trajectory, ``(B, T, P)``, float32/float64.
        window: long window ``n`` in frames, >= 1 (the thesis uses 20).

    Returns:
        ``(moving_average(path, n) + moving_average(path, max(n // 2, 1))) / 2``, ``(B, T, P)``.

    Raises:
        TypeError: if ``path`` is not a float32/float64 tensor.
        ValueError: if ``path`` is not ``(B, T, P)`` or not finite, or ``window < 1``.
    """
    check_window(window)
    long_term = moving_average(path, window, True)
    short_term = moving_average(path, max(window // 2, 1), True)
    return 0.5 * (long_term + short_term)


def _window_arg(window: int) -> int:
    if not isinstance(window, int) or isinstance(window, bool):
        raise TypeError(f"window must be an int, got {type(window).__name__}")
    check_window(window)
    return window


class MovingAverage(nn.Module):
    """Moving average of a trajectory; see :func:`moving_average`.

    Args:
        window: number of frames averaged, >= 1 (the thesis uses 20).
        causal: past frames only (shrinking window at the start) or centred (scipy ``'nearest'`` edges).

    Shape:
        - Input: ``(B, T, P)``
        - Output: ``(B, T, P)``

    Example:
        >>> MovingAverage(20)(torch.zeros(1, 100, 2)).shape
        torch.Size([1, 100, 2])
    """

    def __init__(self, window: int = 20, causal: bool = True) -> None:
        super().__init__()
        self.window: int = _window_arg(window)
        self.causal: bool = bool(causal)

    def extra_repr(self) -> str:
        return f"window={self.window}, causal={self.causal}"

    def forward(self, path: Tensor) -> Tensor:
        return moving_average(path, self.window, self.causal)


class DualMovingAverage(nn.Module):
    """Mean of the causal ``n``- and ``n // 2``-frame moving averages; see :func:`dual_moving_average`.

    Args:
        window: long window ``n`` in frames, >= 1 (the thesis uses 20).

    Shape:
        - Input: ``(B, T, P)``
        - Output: ``(B, T, P)``
    """

    def __init__(self, window: int = 20) -> None:
        super().__init__()
        self.window: int = _window_arg(window)

    def extra_repr(self) -> str:
        return f"window={self.window}"

    def forward(self, path: Tensor) -> Tensor:
        return dual_moving_average(path, self.window)
