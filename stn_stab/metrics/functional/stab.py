"""The *Stab* criterion of the thesis (Eq. 7.1) and the low-frequency energy ratio of a camera path.

The energy ratio is the frequency-domain stability measure of Liu et al. (2013), "Bundled camera paths for
video stabilization": a camera path that moves slowly keeps most of its (non-DC) energy in the lowest
frequencies. Both functions are plain differentiable torch code and work under ``torch.jit.script``.
"""

import torch
from torch import Tensor


def low_frequency_energy_ratio(path: Tensor, num_low: int = 5, eps: float = 1e-6) -> Tensor:
    """Fraction of a path's non-DC spectral energy found in its ``num_low`` lowest frequencies.

    With ``X = rfft(path, norm="forward")`` along time and the energies ``E_k = |X_k|^2``, the ratio is::

        (sum_{k=1}^{num_low} E_k + eps) / (sum_{k=1}^{(T-1)//2} E_k + eps)

    i.e. the "2nd to 6th" frequencies (indices 1..5, the DC term ``k = 0`` excluded) over the one-sided
    spectrum without DC. As in the DIFRINT / StabNet metric code, the spectrum stops at ``(T - 1) // 2``, so
    the Nyquist bin of an even-length path is left out. With ``norm="forward"`` a sinusoid of amplitude ``a``
    has energy ``a**2 / 4`` whatever ``T``; ``eps`` (in squared path units, e.g. px^2 or deg^2) makes a path
    whose motion is far below ``sqrt(eps)`` (a static camera, up to estimation round-off) score 1 instead of
    0/0 or a ratio of noise. The result is in ``(0, 1]``; higher means smoother.

    Args:
        path: ``(..., T, P)`` camera path with ``P`` parameters per frame, or ``(T,)`` for one parameter.
        num_low: number of lowest non-DC frequencies counted as "low".
        eps: regulariser added to both energies.

    Returns:
        ``(..., P)`` ratios (a scalar for a ``(T,)`` input), dtype/device of ``path``.

    Raises:
        TypeError: ``path`` is not a floating point tensor.
        ValueError: ``path`` has fewer than 3 samples, or ``num_low < 1``, or ``eps < 0``.
    """
    if not path.is_floating_point():
        raise TypeError(f"path must be a floating point tensor, got {path.dtype}.")
    if num_low < 1:
        raise ValueError(f"num_low must be >= 1, got {num_low}.")
    if eps < 0.0:
        raise ValueError(f"eps must be >= 0, got {eps}.")
    single = path.dim() == 1
    if single:
        path = path.unsqueeze(-1)
    if path.dim() < 2 or path.shape[-2] < 3:
        raise ValueError(f"path must have shape (..., T, P) or (T,) with T >= 3, got {list(path.shape)}.")
    num_frames = path.shape[-2]
    spectrum = torch.fft.rfft(path, dim=-2, norm="forward")
    # real^2 + imag^2 rather than abs()**2: same value, smooth gradient at zero.
    energy = spectrum.real * spectrum.real + spectrum.imag * spectrum.imag
    non_dc = energy[..., 1:(num_frames - 1) // 2 + 1, :]
    low = non_dc[..., :num_low, :].sum(dim=-2)
    ratio = (low + eps) / (non_dc.sum(dim=-2) + eps)
    if single:
        ratio = ratio.squeeze(-1)
    return ratio


def stab(
    dx: Tensor, dy: Tensor, path: Tensor, alpha: float = 0.01, num_low: int = 5, eps: float = 1e-6
) -> Tensor:
    """The thesis' selection criterion, Eq. 7.1: ``Stab = D_f(x) + D_f(y) + alpha / En_low``, lower is better.

    ``D_f(x)`` and ``D_f(y)`` are the normalised feature displacements of
    :func:`stn_stab.metrics.functional.feature_displacement` (fractions of the frame width / height).
    ``En_low`` is the low-frequency energy fraction (:func:`low_frequency_energy_ratio`, 2nd-6th frequencies
    over all non-DC ones) of the accumulated camera path in the filtered parameters, taking the minimum
    (least stable) parameter. ``En_low`` is a fraction in ``(0, 1]`` (the thesis calls it a percentage).
    ``alpha`` is the thesis' proportionality constant; the default 0.01 is our choice: it puts
    ``alpha / En_low`` (0.01 for a perfectly smooth path, growing as the path gets shakier) in the range of
    typical feature displacements (around 1% of the frame size).

    Args:
        dx: ``(...)`` tensor, D_f(x).
        dy: ``(...)`` tensor, D_f(y), same shape as ``dx``.
        path: ``(..., T, P)`` accumulated camera path of the ``P`` filtered parameters (or ``(T,)``).
        alpha: proportionality constant of the frequency term.
        num_low: number of low frequencies in ``En_low``.
        eps: regulariser of the energy ratio, see :func:`low_frequency_energy_ratio`.

    Returns:
        ``(...)`` tensor, Stab (differentiable in ``dx``, ``dy`` and ``path``).

    Raises:
        TypeError: an input is not a floating point tensor.
        ValueError: bad ``path`` shape (see :func:`low_frequency_energy_ratio`) or ``alpha < 0``.

    Example:
        >>> t = torch.arange(40, dtype=torch.float64)
        >>> path = torch.cos(2 * torch.pi * t / 40).unsqueeze(-1)  # all energy in the 2nd frequency
        >>> stab(torch.tensor(0.01), torch.tensor(0.02), path, alpha=0.01, eps=0.0)
        tensor(0.0400, dtype=torch.float64)
    """
    if not dx.is_floating_point() or not dy.is_floating_point():
        raise TypeError(f"dx and dy must be floating point tensors, got {dx.dtype} and {dy.dtype}.")
    if alpha < 0.0:
        raise ValueError(f"alpha must be >= 0, got {alpha}.")
    ratios = low_frequency_energy_ratio(path, num_low=num_low, eps=eps)
    if path.dim() == 1:
        en_low = ratios
    else:
        en_low = ratios.min(dim=-1)[0]
    return dx + dy + alpha / en_low
