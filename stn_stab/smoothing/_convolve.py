"""Linear convolution along time, computed with the FFT, for trajectories laid out as rows.

The filters work on row signals ``(N, T)`` with ``N = B * P`` (one row per sequence and parameter).
Convolution goes through ``torch.fft`` so its cost, ``O((T + L) log(T + L))``, does not depend on the
kernel length ``L``: the IIR filters are realised by impulse responses hundreds to thousands of taps long.
"""

import torch
from torch import Tensor


def path_to_rows(path: Tensor) -> Tensor:
    """Lay a trajectory ``(B, T, P)`` out as row signals ``(B * P, T)``."""
    return path.transpose(1, 2).reshape(-1, path.shape[1])


def rows_to_path(rows: Tensor, batch: int, params: int) -> Tensor:
    """Invert :func:`path_to_rows`: ``(B * P, T)`` -> contiguous ``(B, T, P)``."""
    return rows.reshape(batch, params, rows.shape[-1]).transpose(1, 2).contiguous()


def _fft_length(minimum: int) -> int:
    length = 1
    while length < minimum:
        length *= 2
    return length


def causal_convolve(rows: Tensor, kernel: Tensor) -> Tensor:
    """Causal convolution with zero initial state: ``y[t] = sum_{k=0}^{min(t, L-1)} kernel[k] x[t-k]``.

    Args:
        rows: signals ``x``, ``(N, T)``.
        kernel: taps, ``(L,)``; cast to the dtype and device of ``rows``. Taps beyond ``T`` cannot reach
            any output sample and are dropped.

    Returns:
        ``y``, ``(N, T)``, same dtype and device as ``rows``.
    """
    t = rows.shape[-1]
    if rows.numel() == 0:  # no rows (B = 0 or P = 0): the FFT backends reject empty batches
        return torch.zeros_like(rows)
    kernel = kernel[:t].to(dtype=rows.dtype, device=rows.device)
    n = _fft_length(t + kernel.shape[0] - 1)
    spectrum = torch.fft.rfft(rows, n=n) * torch.fft.rfft(kernel, n=n)
    return torch.fft.irfft(spectrum, n=n)[..., :t]


def correlate_valid(padded: Tensor, weights: Tensor) -> Tensor:
    """'Valid' correlation ``y[t] = sum_i weights[i] padded[t + i]`` (no flip, like ``F.conv1d``).

    Args:
        padded: already edge-extended signals, ``(N, T + K - 1)``.
        weights: window, ``(K,)``.

    Returns:
        ``y``, ``(N, T)``.
    """
    k = weights.shape[0]
    return causal_convolve(padded, weights.flip(0))[..., k - 1 :]
