"""Linear recursive (IIR) filtering ``scipy.signal.lfilter``/``filtfilt`` style, realised as long FIRs.

An IIR filter ``b/a`` is applied by convolving with its impulse response ``h`` (computed exactly, in
float64, for as many samples as the signal needs, stopping early once it has decayed below 1e-13 of its
peak). The steady-state initial condition of ``lfilter_zi`` (the filter has seen the constant ``x[0]``
forever) is handled exactly by linearity::

    lfilter(b, a, x, zi=lfilter_zi(b, a) * x[0]) == dc_gain * x[0] + causal_convolve(x - x[0], h)

which also makes a constant input come out exactly constant.
"""

import math
from typing import List

import torch
from torch import Tensor

from stn_stab.smoothing._convolve import causal_convolve
from stn_stab.smoothing._padding import pad_odd

IMPULSE_RESPONSE_RTOL: float = 1e-13


def coefficient_values(coefficients: Tensor, name: str) -> List[float]:
    """The filter coefficients ``(N,)`` as Python floats, checked non-empty and finite."""
    if coefficients.dim() != 1 or coefficients.shape[0] < 1:
        raise ValueError(f"{name} must be a non-empty 1-D tensor, got shape {coefficients.shape}")
    values: List[float] = coefficients.detach().to(device="cpu", dtype=torch.float64).tolist()
    for value in values:
        if not math.isfinite(value):
            raise ValueError(f"{name} holds NaN or infinite values")
    return values


def _float64_tensor(values: List[float]) -> Tensor:
    """``torch.tensor(values, dtype=torch.float64)``, exact also under TorchScript.

    TorchScript builds a tensor from a ``List[float]`` through float32 (relative error ~1e-8); adding the
    (twice) converted residuals restores double precision. In eager mode the residuals are exactly 0.
    """
    result = torch.tensor(values, dtype=torch.float64)
    if not torch.jit.is_scripting():
        return result
    for _ in range(2):
        converted: List[float] = result.tolist()
        residual = [values[i] - converted[i] for i in range(len(values))]
        result = result + torch.tensor(residual, dtype=torch.float64)
    return result


def iir_dc_gain(b: Tensor, a: Tensor) -> float:
    """Gain of the filter ``b/a`` at zero frequency, ``sum(b) / sum(a)``.

    Raises:
        ValueError: if ``sum(a) == 0`` (a pole at z = 1: no steady state exists).
    """
    return iir_dc_gain_of(coefficient_values(b, "b"), coefficient_values(a, "a"))


def iir_dc_gain_of(b: List[float], a: List[float]) -> float:
    """:func:`iir_dc_gain` of coefficients given as Python floats (checked by the caller).

    Modules keep their coefficients as floats too, so the gain needs no tensor values: ``torch.export``
    can trace it.
    """
    den = 0.0
    for value in a:
        den += value
    if den == 0.0:
        raise ValueError("sum(a) is 0: the filter has a pole at z = 1 and no steady state")
    num = 0.0
    for value in b:
        num += value
    return num / den


def iir_impulse_response(b: Tensor, a: Tensor, length: int, rtol: float = IMPULSE_RESPONSE_RTOL) -> Tensor:
    """Impulse response of the IIR filter ``b/a``, ``a[0] y[n] = sum_i b[i] x[n-i] - sum_{j>=1} a[j] y[n-j]``.

    Args:
        b: numerator coefficients, ``(Nb,)``.
        a: denominator coefficients, ``(Na,)``, ``a[0] != 0``.
        length: the most samples to compute.
        rtol: stop early once the filter state (the last ``Na - 1`` outputs, after the numerator is
            exhausted) is below ``rtol`` times the peak magnitude: the rest is negligible.

    Returns:
        ``h``, float64 on the CPU, ``(L,)`` with ``1 <= L <= max(length, 1)``.

    Raises:
        ValueError: for empty/non-finite coefficients, ``a[0] == 0``, or an unstable (overflowing) filter.
    """
    return iir_impulse_response_of(coefficient_values(b, "b"), coefficient_values(a, "a"), length, rtol)


def iir_impulse_response_of(bl: List[float], al: List[float], length: int,
                            rtol: float = IMPULSE_RESPONSE_RTOL) -> Tensor:
    """:func:`iir_impulse_response` of finite, non-empty coefficients given as Python floats."""
    a0 = al[0]
    if a0 == 0.0:
        raise ValueError("a[0] must be non-zero")
    bl = [value / a0 for value in bl]
    al = [value / a0 for value in al]
    nb = len(bl)
    na = len(al)
    h: List[float] = []
    peak = 0.0
    for n in range(max(length, 1)):
        acc = bl[n] if n < nb else 0.0
        for j in range(1, min(na, n + 1)):
            acc -= al[j] * h[n - j]
        if not math.isfinite(acc):
            raise ValueError("the filter b/a is unstable: its impulse response overflows")
        h.append(acc)
        peak = max(peak, abs(acc))
        if n >= nb - 1 and n >= na - 2:
            state = 0.0
            for j in range(0, na - 1):
                state = max(state, abs(h[n - j]))
            if state <= rtol * peak:
                break
    return _float64_tensor(h)


def lfilter_steady(rows: Tensor, impulse_response: Tensor, dc_gain: float) -> Tensor:
    """``scipy.signal.lfilter(b, a, x, zi=lfilter_zi(b, a) * x[0])`` along the last dimension.

    Args:
        rows: signals, ``(N, T)``.
        impulse_response: ``h`` of ``b/a``, ``(L,)`` (at least ``T`` samples, or decayed to negligible).
        dc_gain: ``sum(b) / sum(a)``.

    Returns:
        Filtered signals, ``(N, T)``.
    """
    first = rows[..., :1]
    return dc_gain * first + causal_convolve(rows - first, impulse_response)


def filtfilt_steady(rows: Tensor, impulse_response: Tensor, dc_gain: float, padlen: int) -> Tensor:
    """``scipy.signal.filtfilt(b, a, x, padtype='odd', padlen=padlen)`` along the last dimension.

    Odd extension by ``padlen`` samples at each end, a steady-state forward pass, the same on the
    time-reversed result, then the extension is cropped.

    Args:
        rows: signals, ``(N, T)``.
        impulse_response: ``h`` of ``b/a``, ``(L,)`` (at least ``T + 2 padlen`` samples, or decayed).
        dc_gain: ``sum(b) / sum(a)``.
        padlen: extension length, ``0 <= padlen <= T - 1``.

    Returns:
        Filtered signals, ``(N, T)``.
    """
    t = rows.shape[-1]
    extended = pad_odd(rows, padlen)
    forward = lfilter_steady(extended, impulse_response, dc_gain)
    backward = lfilter_steady(forward.flip(-1), impulse_response, dc_gain).flip(-1)
    return backward[..., padlen : padlen + t]


def first_order_lowpass(rows: Tensor, alpha: float, initial: Tensor) -> Tensor:
    """``y[t] = alpha x[t] + (1 - alpha) y[t-1]`` with ``y[-1] = initial``, along the last dimension.

    Exact (no truncation): the impulse response ``alpha (1 - alpha)^k`` is evaluated for all ``T`` lags and,
    since it sums with the initial term to one, ``y - initial`` is the zero-state response to ``x - initial``.

    Args:
        rows: signals ``x``, ``(N, T)``.
        alpha: smoothing factor in (0, 1].
        initial: the state before the first sample, ``(N, 1)``.

    Returns:
        ``y``, ``(N, T)``.
    """
    lags = torch.arange(rows.shape[-1], dtype=torch.float64, device=rows.device)
    kernel = alpha * torch.pow(torch.full_like(lags, 1.0 - alpha), lags)
    return initial + causal_convolve(rows - initial, kernel)
