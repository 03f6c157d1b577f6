"""Gaussian low-pass smoothing of a camera trajectory (thesis Ch. 2.6.2 and 7)."""

import torch
from torch import Tensor, nn

from stn_stab.smoothing._checks import check_positive, check_trajectory
from stn_stab.smoothing._convolve import correlate_valid, path_to_rows, rows_to_path
from stn_stab.smoothing._padding import pad_symmetric


def gaussian_kernel1d(sigma: float, truncate: float = 4.0) -> Tensor:
    """Normalised sampled Gaussian of standard deviation ``sigma``, radius ``int(truncate * sigma + 0.5)``.

    The same kernel as ``scipy.ndimage.gaussian_filter1d``.

    Args:
        sigma: standard deviation in frames, > 0.
        truncate: radius in standard deviations, > 0.

    Returns:
        The kernel, float64, ``(2 * radius + 1,)``, summing to one.
    """
    check_positive(sigma, "sigma")
    check_positive(truncate, "truncate")
    radius = int(truncate * sigma + 0.5)
    offsets = torch.arange(-radius, radius + 1, dtype=torch.float64)
    weights = torch.exp(-0.5 * (offsets / sigma) ** 2)
    return weights / weights.sum()


def gaussian(path: Tensor, sigma: float, truncate: float = 4.0) -> Tensor:
    """Gaussian smoothing along time of each parameter of a trajectory (zero phase, non-causal).

    Equals ``scipy.ndimage.gaussian_filter1d(x, sigma, axis=1, mode='reflect', truncate=truncate)``: the
    edges are extended half-sample symmetrically (``d c b a | a b c d | d c b a``), reflecting again where the
    kernel radius exceeds ``T``.

    Args:
        path: trajectory, ``(B, T, P)``, float32/float64.
        sigma: standard deviation in frames, > 0 (Table 7.1 levels: 6, 8, 9, 10, 12).
        truncate: kernel radius in standard deviations.

    Returns:
        The smoothed trajectory, ``(B, T, P)``, same dtype and device.

    Raises:
        TypeError: if ``path`` is not a float32/float64 tensor.
        ValueError: if ``path`` is not ``(B, T, P)`` or not finite, or ``sigma``/``truncate`` is not > 0.
    """
    check_trajectory(path)
    kernel = gaussian_kernel1d(sigma, truncate)
    radius = kernel.shape[0] // 2
    batch, _, params = path.shape
    rows = path_to_rows(path)
    # Shift-equivariant: removing the first sample keeps constants exact and float32 sums small.
    first = rows[:, :1]
    padded = pad_symmetric(rows - first, radius, radius)
    return rows_to_path(first + correlate_valid(padded, kernel), batch, params)


class Gaussian(nn.Module):
    """Gaussian smoothing of a trajectory; see :func:`gaussian`.

    Args:
        sigma: standard deviation in frames, > 0 (Table 7.1 levels: 6, 8, 9, 10, 12).
        truncate: kernel radius in standard deviations.

    Shape:
        - Input: ``(B, T, P)``
        - Output: ``(B, T, P)``

    Raises:
        ValueError: if ``sigma`` or ``truncate`` is not > 0.
    """

    def __init__(self, sigma: float, truncate: float = 4.0) -> None:
        super().__init__()
        check_positive(float(sigma), "sigma")
        check_positive(float(truncate), "truncate")
        self.sigma: float = float(sigma)
        self.truncate: float = float(truncate)

    def extra_repr(self) -> str:
        return f"sigma={self.sigma}, truncate={self.truncate}"

    def forward(self, path: Tensor) -> Tensor:
        return gaussian(path, self.sigma, self.truncate)
