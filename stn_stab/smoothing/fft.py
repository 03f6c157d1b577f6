"""Ideal (brick-wall) FFT low-pass of a camera trajectory (thesis Ch. 7)."""

import torch
from torch import Tensor, nn

from stn_stab.smoothing._checks import check_trajectory
from stn_stab.smoothing.units import DEFAULT_FPS, hz_to_normalized, level_to_hz


def fft_lowpass(path: Tensor, cutoff_hz: float, fps: float = DEFAULT_FPS, detrend: bool = True) -> Tensor:
    """Remove every frequency above ``cutoff_hz`` in one step: ``rfft`` along time, zero bins, ``irfft``.

    The FFT treats the trajectory as periodic, so a path that ends far from where it starts would ring at
    both ends. With ``detrend`` the straight line through the first and last samples is removed before the
    transform and added back afterwards (the remainder starts and ends at 0, so its periodic extension has
    no jump). Bins at exactly ``cutoff_hz`` are kept.

    Args:
        path: trajectory, ``(B, T, P)``, float32/float64.
        cutoff_hz: highest frequency kept, in Hz, below the Nyquist frequency ``fps / 2``.
        fps: frame rate of the trajectory.
        detrend: remove the end-to-end linear trend around the transform.

    Returns:
        The filtered trajectory, ``(B, T, P)``, same dtype and device; ``T = 1`` returns the input.

    Raises:
        TypeError: if ``path`` is not a float32/float64 tensor.
        ValueError: if ``path`` is not ``(B, T, P)`` or not finite, or the cut-off is not in (0, fps / 2).
    """
    check_trajectory(path)
    hz_to_normalized(cutoff_hz, fps)
    frames = path.shape[1]
    if frames == 1 or path.numel() == 0:
        return path
    if detrend:
        ramp = torch.arange(frames, dtype=path.dtype, device=path.device).view(1, -1, 1) / (frames - 1)
        trend = path[:, :1] + (path[:, -1:] - path[:, :1]) * ramp
    else:
        trend = torch.zeros_like(path[:, :1])
    spectrum = torch.fft.rfft(path - trend, dim=1)
    frequencies = torch.fft.rfftfreq(frames, d=1.0 / fps, dtype=path.dtype, device=path.device)
    keep = (frequencies <= cutoff_hz).to(path.dtype).view(1, -1, 1)
    return (torch.fft.irfft(spectrum * keep, n=frames, dim=1) + trend).contiguous()


class FFTLowPass(nn.Module):
    """Brick-wall FFT low-pass with a thesis cut-off level; see :func:`fft_lowpass`.

    Args:
        cutoff: cut-off *level* of Table 7.1 (40-100), i.e. ``cutoff / 100`` Hz
            (:mod:`stn_stab.smoothing.units`).
        fps: frame rate of the trajectory.
        detrend: remove the end-to-end linear trend around the transform.

    Shape:
        - Input: ``(B, T, P)``
        - Output: ``(B, T, P)``

    Raises:
        ValueError: if the cut-off is not positive or not below ``fps / 2``.
    """

    def __init__(self, cutoff: float, fps: float = DEFAULT_FPS, detrend: bool = True) -> None:
        super().__init__()
        self.cutoff: float = float(cutoff)
        self.fps: float = float(fps)
        self.cutoff_hz: float = level_to_hz(self.cutoff)
        hz_to_normalized(self.cutoff_hz, self.fps)
        self.detrend: bool = bool(detrend)

    def extra_repr(self) -> str:
        return f"cutoff={self.cutoff} ({self.cutoff_hz} Hz), fps={self.fps}, detrend={self.detrend}"

    def forward(self, path: Tensor) -> Tensor:
        return fft_lowpass(path, self.cutoff_hz, self.fps, self.detrend)
