"""Butterworth low-pass filtering of a camera trajectory (thesis Ch. 2.6.1 and 7)."""

import math
from typing import List, Optional, Tuple

import numpy as np
import torch
from torch import Tensor, nn

from stn_stab.smoothing._checks import check_trajectory
from stn_stab.smoothing._convolve import path_to_rows, rows_to_path
from stn_stab.smoothing._iir import (
    coefficient_values,
    filtfilt_steady,
    iir_dc_gain_of,
    iir_impulse_response_of,
    lfilter_steady,
)
from stn_stab.smoothing.units import DEFAULT_FPS, hz_to_normalized, level_to_hz


def butterworth_coefficients(order: int, cutoff_hz: float, fps: float = DEFAULT_FPS) -> Tuple[Tensor, Tensor]:
    """Design a digital Butterworth low-pass: ``scipy.signal.butter(order, cutoff_hz / (fps / 2))``.

    The same design as scipy's (analog prototype poles, pre-warped bilinear transform), written out with numpy:
    importing ``scipy.signal`` would be a sizeable part of a short CLI run's start-up. The tests check it against
    ``scipy.signal.butter``.

    Args:
        order: filter order, >= 1.
        cutoff_hz: -3 dB frequency in Hz, below the Nyquist frequency ``fps / 2``.
        fps: frame rate of the trajectory.

    Returns:
        ``(b, a)``: numerator and denominator coefficients, float64, ``(order + 1,)`` each.

    Raises:
        ValueError: if ``order < 1``, or the cut-off is not positive or not below Nyquist.
    """
    if not isinstance(order, int) or isinstance(order, bool):
        raise TypeError(f"order must be an int, got {type(order).__name__}")
    if order < 1:
        raise ValueError(f"order must be >= 1, got {order}")
    normalized = hz_to_normalized(cutoff_hz, fps)  # in (0, 1), 1 = Nyquist; checked there
    warped = 4.0 * math.tan(math.pi * normalized / 2.0)  # bilinear pre-warp (scipy: fs = 2)
    k = np.arange(-order + 1, order, 2)
    analog_poles = warped * -np.exp(1j * math.pi * k / (2 * order))  # left half-plane prototype, scaled
    digital_poles = (4.0 + analog_poles) / (4.0 - analog_poles)
    gain = warped ** order / np.real(np.prod(4.0 - analog_poles))
    b = gain * np.poly(-np.ones(order))  # all zeros at z = -1
    a = np.real(np.poly(digital_poles))
    return torch.as_tensor(b, dtype=torch.float64), torch.as_tensor(a, dtype=torch.float64)


def butterworth(
    path: Tensor, b: Tensor, a: Tensor, zero_phase: bool = True, padlen: Optional[int] = None
) -> Tensor:
    """Filter each parameter of a trajectory along time with the IIR filter ``b/a``.

    ``zero_phase=False``: causal, equal to ``scipy.signal.lfilter(b, a, x, zi=lfilter_zi(b, a) * x[0])``,
    i.e. the filter starts in the steady state of a constant input ``x[0]`` (no start-up transient).

    ``zero_phase=True``: forward-backward, equal to ``scipy.signal.filtfilt(b, a, x)`` (odd extension of
    ``padlen`` samples at both ends, default ``3 * max(len(a), len(b))``). Where ``T <= padlen``, which scipy
    rejects, the largest extension allowed, ``T - 1``, is used; ``T = 1`` returns the input times the DC gain.

    The filter is realised exactly by its impulse response (float64, stopped once it has decayed below
    1e-13 of its peak) applied with an FFT convolution, so the cost barely depends on the cut-off.

    Args:
        path: trajectory, ``(B, T, P)``, float32/float64.
        b: numerator coefficients, ``(Nb,)``, e.g. from :func:`butterworth_coefficients`.
        a: denominator coefficients, ``(Na,)``, ``a[0] != 0``, describing a stable filter.
        zero_phase: forward-backward (no lag, squared magnitude response) or causal.
        padlen: odd-extension length for ``zero_phase``; ``None`` for scipy's default.

    Returns:
        The filtered trajectory, ``(B, T, P)``, same dtype and device.

    Raises:
        TypeError: if ``path`` is not a float32/float64 tensor.
        ValueError: if ``path`` is not ``(B, T, P)`` or not finite, ``padlen < 0``, or ``b/a`` is invalid
            (empty, non-finite, ``a[0] == 0``, a pole at z = 1, or unstable).
    """
    return butterworth_of(path, coefficient_values(b, "b"), coefficient_values(a, "a"), zero_phase, padlen)


def butterworth_of(
    path: Tensor, b: List[float], a: List[float], zero_phase: bool = True, padlen: Optional[int] = None
) -> Tensor:
    """:func:`butterworth` with the coefficients as Python floats (what :class:`Butterworth` stores, so that
    ``torch.export`` never needs the values of a tensor)."""
    check_trajectory(path)
    batch, frames, params = path.shape
    dc_gain = iir_dc_gain_of(b, a)
    rows = path_to_rows(path)
    if zero_phase:
        extension = 3 * max(len(a), len(b)) if padlen is None else padlen
        if extension < 0:
            raise ValueError(f"padlen must be >= 0, got {extension}")
        extension = min(extension, frames - 1)
        impulse_response = iir_impulse_response_of(b, a, frames + 2 * extension)
        filtered = filtfilt_steady(rows, impulse_response, dc_gain, extension)
    else:
        impulse_response = iir_impulse_response_of(b, a, frames)
        filtered = lfilter_steady(rows, impulse_response, dc_gain)
    return rows_to_path(filtered, batch, params)


class Butterworth(nn.Module):
    """Butterworth low-pass of a trajectory, designed from a thesis cut-off level; see :func:`butterworth`.

    Args:
        order: filter order, >= 1.
        cutoff: cut-off *level* of Tables 7.1-7.3 (20-70), converted by :mod:`stn_stab.smoothing.units`
            to ``cutoff / 100`` Hz; Table 7.2 selects 60 (the default) for homographies, Table 7.3 70 for
            translations.
        fps: frame rate of the trajectory.
        zero_phase: forward-backward (``filtfilt``, the default) or causal (``lfilter``).

    Attributes:
        b: numerator coefficients (buffer), float64 ``(order + 1,)``.
        a: denominator coefficients (buffer), float64 ``(order + 1,)``.
        cutoff_hz: the cut-off in Hz.

    Shape:
        - Input: ``(B, T, P)``
        - Output: ``(B, T, P)``

    Raises:
        ValueError: if ``order < 1`` or the cut-off is not positive or not below ``fps / 2``.
    """

    def __init__(
        self, order: int = 2, cutoff: float = 60.0, fps: float = DEFAULT_FPS, zero_phase: bool = True
    ) -> None:
        super().__init__()
        self.order: int = order
        self.cutoff: float = float(cutoff)
        self.fps: float = float(fps)
        self.cutoff_hz: float = level_to_hz(self.cutoff)
        self.zero_phase: bool = bool(zero_phase)
        b, a = butterworth_coefficients(order, self.cutoff_hz, self.fps)
        self.register_buffer("b", b)
        self.register_buffer("a", a)
        self.b_values: List[float] = b.tolist()
        self.a_values: List[float] = a.tolist()

    def extra_repr(self) -> str:
        return (
            f"order={self.order}, cutoff={self.cutoff} ({self.cutoff_hz} Hz), fps={self.fps}, "
            f"zero_phase={self.zero_phase}"
        )

    def forward(self, path: Tensor) -> Tensor:
        return butterworth_of(path, self.b_values, self.a_values, self.zero_phase)
