"""Exponentially weighted moving averages of a camera trajectory (thesis Ch. 6)."""

import math

from torch import Tensor, nn

from stn_stab.smoothing._checks import check_alpha, check_trajectory, check_window
from stn_stab.smoothing._convolve import path_to_rows, rows_to_path
from stn_stab.smoothing._iir import first_order_lowpass


def span_to_alpha(span: float) -> float:
    """Smoothing factor of an EWMA with the given span (pandas convention): ``alpha = 2 / (span + 1)``.

    Raises:
        ValueError: if ``span < 1`` (``alpha`` would exceed 1).
    """
    if not (math.isfinite(span) and span >= 1.0):
        raise ValueError(f"span must be >= 1, got {span}")
    return 2.0 / (span + 1.0)


def ewma(path: Tensor, alpha: float) -> Tensor:
    """Causal exponentially weighted moving average: ``y[t] = alpha x[t] + (1 - alpha) y[t-1]``.

    It starts at ``y[0] = x[0]``: it equals
    ``scipy.signal.lfilter([alpha], [1, alpha - 1], x, zi=(1 - alpha) * x[0])`` (the steady-state initial
    condition of ``lfilter_zi``). Computed exactly, as a convolution with ``alpha (1 - alpha)^k``.

    Args:
        path: trajectory, ``(B, T, P)``, float32/float64.
        alpha: weight of the newest sample, in (0, 1]; 1 returns the input.

    Returns:
        The smoothed trajectory, ``(B, T, P)``, same dtype and device.

    Raises:
        TypeError: if ``path`` is not a float32/float64 tensor.
        ValueError: if ``path`` is not ``(B, T, P)`` or not finite, or ``alpha`` is outside (0, 1].
    """
    check_trajectory(path)
    check_alpha(alpha)
    batch, _, params = path.shape
    rows = path_to_rows(path)
    # Starting from y[-1] = x[0] gives y[0] = x[0].
    return rows_to_path(first_order_lowpass(rows, alpha, rows[:, :1]), batch, params)


def dual_ewma(path: Tensor, span: int = 20) -> Tensor:
    """Mean of the EWMAs of span ``n`` and ``n // 2`` (thesis Ch. 6, output ii), ``alpha = 2 / (span + 1)``.

    Args:
        path: trajectory, ``(B, T, P)``, float32/float64.
        span: long span ``n`` in frames, >= 1 (the thesis uses 20); the short span is ``max(n // 2, 1)``.

    Returns:
        ``(ewma(path, 2 / (n + 1)) + ewma(path, 2 / (n // 2 + 1))) / 2``, ``(B, T, P)``.

    Raises:
        TypeError: if ``path`` is not a float32/float64 tensor.
        ValueError: if ``path`` is not ``(B, T, P)`` or not finite, or ``span < 1``.
    """
    check_window(span, "span")
    long_term = ewma(path, span_to_alpha(float(span)))
    short_term = ewma(path, span_to_alpha(float(max(span // 2, 1))))
    return 0.5 * (long_term + short_term)


class EWMA(nn.Module):
    """Causal exponentially weighted moving average; see :func:`ewma`.

    Args:
        alpha: weight of the newest sample, in (0, 1]. For a span ``n`` use ``EWMA.from_span(n)``.

    Shape:
        - Input: ``(B, T, P)``
        - Output: ``(B, T, P)``
    """

    def __init__(self, alpha: float) -> None:
        super().__init__()
        check_alpha(float(alpha))
        self.alpha: float = float(alpha)

    @classmethod
    def from_span(cls, span: float) -> "EWMA":
        """EWMA with ``alpha = 2 / (span + 1)``."""
        return cls(span_to_alpha(float(span)))

    def extra_repr(self) -> str:
        return f"alpha={self.alpha}"

    def forward(self, path: Tensor) -> Tensor:
        return ewma(path, self.alpha)


class DualEWMA(nn.Module):
    """Mean of the EWMAs of span ``n`` and ``n // 2``; see :func:`dual_ewma`.

    Args:
        span: long span ``n`` in frames, >= 1 (the thesis uses 20).

    Shape:
        - Input: ``(B, T, P)``
        - Output: ``(B, T, P)``
    """

    def __init__(self, span: int = 20) -> None:
        super().__init__()
        if not isinstance(span, int) or isinstance(span, bool):
            raise TypeError(f"span must be an int, got {type(span).__name__}")
        check_window(span, "span")
        self.span: int = span

    def extra_repr(self) -> str:
        return f"span={self.span}"

    def forward(self, path: Tensor) -> Tensor:
        return dual_ewma(path, self.span)
