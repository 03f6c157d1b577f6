"""Edge extensions along the last (time) dimension of row signals ``(N, T)``.

Each extension is a gather with precomputed indices, so it is differentiable, works for any pad length
(also longer than the signal) and follows the input's device and dtype.
"""

import torch
from torch import Tensor


def pad_nearest(rows: Tensor, left: int, right: int) -> Tensor:
    """Repeat the edge samples: ``a a a | a b c d | d d d`` (``scipy.ndimage`` mode ``'nearest'``).

    Args:
        rows: signals, ``(N, T)``.
        left: samples to add before the first one.
        right: samples to add after the last one.

    Returns:
        The extended signals, ``(N, left + T + right)``.
    """
    t = rows.shape[-1]
    index = torch.arange(-left, t + right, device=rows.device).clamp(0, t - 1)
    return rows.index_select(-1, index)


def pad_symmetric(rows: Tensor, left: int, right: int) -> Tensor:
    """Half-sample symmetric extension: ``d c b a | a b c d | d c b a``.

    This is ``scipy.ndimage`` mode ``'reflect'`` and numpy ``'symmetric'`` (not torch/numpy ``'reflect'``,
    which does not repeat the edge sample). Pads longer than ``T`` keep reflecting, i.e. the extension is
    periodic with period ``2 T``, exactly as ``scipy.ndimage`` does.

    Args:
        rows: signals, ``(N, T)``.
        left: samples to add before the first one.
        right: samples to add after the last one.

    Returns:
        The extended signals, ``(N, left + T + right)``.
    """
    t = rows.shape[-1]
    index = torch.arange(-left, t + right, device=rows.device).remainder(2 * t)
    index = torch.where(index < t, index, 2 * t - 1 - index)
    return rows.index_select(-1, index)


def pad_odd(rows: Tensor, length: int) -> Tensor:
    """Odd (point-symmetric) extension about both end samples, as ``scipy.signal``'s ``odd_ext``.

    ``x[-k] = 2 x[0] - x[k]`` and ``x[T-1+k] = 2 x[T-1] - x[T-1-k]`` for ``k = 1..length``.

    Args:
        rows: signals, ``(N, T)``.
        length: samples to add at each end, ``0 <= length <= T - 1``.

    Returns:
        The extended signals, ``(N, T + 2 length)``.

    Raises:
        ValueError: if ``length`` is negative or not smaller than ``T``.
    """
    t = rows.shape[-1]
    if length < 0 or length > t - 1:
        raise ValueError(f"odd extension length must lie in [0, T - 1] = [0, {t - 1}], got {length}")
    if length == 0:
        return rows
    first = rows[..., :1]
    last = rows[..., -1:]
    before = 2.0 * first - rows[..., 1 : length + 1].flip(-1)
    after = 2.0 * last - rows[..., t - 1 - length : t - 1].flip(-1)
    return torch.cat([before, rows, after], dim=-1)
