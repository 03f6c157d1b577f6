r"""Camera-shake models: the per-frame motion parameters of Algorithm 1 ("Unsteady Video Production").

Algorithm 1 (thesis, Sec. 3.2) gives every frame of a stable video a rigid transform picked at random from a
pool measured between real stable/unstable pairs, and smooths the sequence with an exponentially weighted
moving average (EWMA) so the shake does not wobble unnaturally. :func:`random_shake_path` follows the same
structure: it either picks from an explicit pool, or - with no pool of measured transforms at hand - draws
each frame's similarity uniformly within given bounds (a parametric pool); then it applies the EWMA.

A shake is a ``(..., 4)`` tensor ``(log_scale, angle_rad, dx_frac, dy_frac)``: a similarity about the image
centre, with the centre's displacement given as fractions of the frame width and height so that one path fits
any frame size. :func:`shake_to_homography` turns it into ``shaky_homo_stable``, the pixel homography that
maps points of the stable frame to the shaky frame; warping the stable frame by it renders the shaky frame.
"""

import math
from typing import Optional

import torch
from torch import Tensor, nn

from stn_stab.geometry import homography_to_similarity, similarity_to_homography

__all__ = ["random_shake_path", "shake_to_homography", "homography_to_shake", "RandomShakePath"]


@torch.jit.ignore
def _generator_device(generator: torch.Generator) -> torch.device:
    # TorchScript cannot read Generator.device; random numbers must be made on the generator's device.
    if not isinstance(generator, torch.Generator):
        raise TypeError(f"generator must be a torch.Generator, got {type(generator).__name__}")
    return generator.device


def _check_shake(shake: Tensor, name: str) -> None:
    if not isinstance(shake, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(shake).__name__}")
    if not shake.is_floating_point():
        raise TypeError(f"{name} must be a floating-point tensor, got {shake.dtype}")
    if shake.dim() < 1 or shake.shape[-1] != 4:
        raise ValueError(f"{name} must have shape (..., 4), got {list(shake.shape)}")


def _ewma(values: Tensor, alpha: float) -> Tensor:
    # causal EWMA over the first dimension, started at the first value: s_t = alpha x_t + (1 - alpha) s_{t-1}
    out = [values[0]]
    for t in range(1, values.shape[0]):
        out.append(alpha * values[t] + (1.0 - alpha) * out[t - 1])
    return torch.stack(out, 0)


def random_shake_path(num_frames: int, generator: torch.Generator, max_angle_deg: float = 1.0,
                      max_shift_frac: float = 0.03, max_log_scale: float = 0.02, smoothing_alpha: float = 0.5,
                      pool: Optional[Tensor] = None, dtype: torch.dtype = torch.float32) -> Tensor:
    r"""A random camera-shake path: one similarity per frame, EWMA-smoothed (Algorithm 1).

    Each frame's raw shake is either a row of ``pool`` picked uniformly at random (with replacement), as in
    Algorithm 1, or, with no pool, ``(log_scale, angle, dx_frac, dy_frac)`` drawn independently and uniformly
    in ``[-max, max]``. The raw sequence :math:`x_t` is then smoothed causally,
    :math:`s_0 = x_0,\ s_t = \alpha x_t + (1 - \alpha) s_{t-1}`, so the result stays within the bounds (or the
    convex hull of the pool). ``smoothing_alpha=1`` disables the smoothing; smaller values give slower shake.
    The random draws do not depend on ``smoothing_alpha``: the same generator state gives the same raw shake.

    Args:
        num_frames: number of frames ``T``.
        generator: the source of randomness; the path is made on its device.
        max_angle_deg: largest rotation, in degrees.
        max_shift_frac: largest displacement of the image centre, as a fraction of the width (x) and the
            height (y).
        max_log_scale: largest absolute log of the scale factor.
        smoothing_alpha: EWMA weight of the new frame, in ``(0, 1]``.
        pool: optional ``(N, 4)`` measured shakes to pick from, in the same units as the result
            (see :func:`homography_to_shake`); the bounds are then unused.
        dtype: floating-point dtype of the result (ignored with a pool, whose dtype is kept).

    Returns:
        ``(T, 4)`` shake ``(log_scale, angle_rad, dx_frac, dy_frac)`` per frame (see
        :func:`shake_to_homography`).
    """
    if num_frames < 1:
        raise ValueError(f"num_frames must be >= 1, got {num_frames}")
    if not 0.0 < smoothing_alpha <= 1.0:
        raise ValueError(f"smoothing_alpha must be in (0, 1], got {smoothing_alpha}")
    if max_angle_deg < 0.0 or max_shift_frac < 0.0 or max_log_scale < 0.0:
        raise ValueError("max_angle_deg, max_shift_frac and max_log_scale must be >= 0")
    device = _generator_device(generator)
    if pool is not None:
        _check_shake(pool, "pool")
        if pool.dim() != 2 or pool.shape[0] < 1:
            raise ValueError(f"pool must have shape (N, 4) with N >= 1, got {list(pool.shape)}")
        picks = torch.randint(0, pool.shape[0], [num_frames], generator=generator, device=device)
        raw = pool[picks.to(pool.device)]
    else:
        max_angle = max_angle_deg * math.pi / 180.0
        bounds = torch.tensor([max_log_scale, max_angle, max_shift_frac, max_shift_frac], device=device,
                              dtype=dtype)
        unit = torch.rand([num_frames, 4], generator=generator, device=device, dtype=dtype)
        raw = (2.0 * unit - 1.0) * bounds
    if smoothing_alpha == 1.0:
        return raw
    return _ewma(raw, smoothing_alpha)


def shake_to_homography(shake: Tensor, height: int, width: int) -> Tensor:
    """Pixel homographies of shakes for a given frame size.

    Args:
        shake: ``(..., 4)`` ``(log_scale, angle_rad, dx_frac, dy_frac)``; the shift is ``dx_frac * W`` and
            ``dy_frac * H`` pixels, the rotation and scale are about the image centre ``((W-1)/2, (H-1)/2)``.
        height: frame height ``H`` in pixels.
        width: frame width ``W`` in pixels.

    Returns:
        ``(..., 3, 3)`` ``shaky_homo_stable``: maps pixel coordinates of the stable frame to those of the
        shaky frame, so ``warp_perspective(stable, shaky_homo_stable, (H, W))`` renders the shaky frame.
    """
    _check_shake(shake, "shake")
    if height < 1 or width < 1:
        raise ValueError(f"height and width must be >= 1, got {height}x{width}")
    to_pixels = torch.tensor([1.0, 1.0, float(width), float(height)], dtype=shake.dtype, device=shake.device)
    return similarity_to_homography(shake * to_pixels, height, width)


def homography_to_shake(shaky_homo_stable: Tensor, height: int, width: int) -> Tensor:
    """The closest shakes ``(..., 4)`` to pixel homographies ``(..., 3, 3)``: the inverse of
    :func:`shake_to_homography` on similarities.

    Use it to build a ``pool`` for :func:`random_shake_path` from transforms measured between real stable and
    unstable frames (Algorithm 1's ``EstimateRigidTransform``).
    """
    if height < 1 or width < 1:
        raise ValueError(f"height and width must be >= 1, got {height}x{width}")
    similarity = homography_to_similarity(shaky_homo_stable, height, width)
    to_fractions = torch.tensor([1.0, 1.0, 1.0 / width, 1.0 / height], dtype=similarity.dtype,
                                device=similarity.device)
    return similarity * to_fractions


class RandomShakePath(nn.Module):
    """Module form of :func:`random_shake_path`: stores the bounds, the smoothing and an optional pool.

    Example:
        >>> shake = RandomShakePath(max_angle_deg=0.5)(30, torch.Generator().manual_seed(0))
        >>> shake.shape
        torch.Size([30, 4])
    """

    def __init__(self, max_angle_deg: float = 1.0, max_shift_frac: float = 0.03, max_log_scale: float = 0.02,
                 smoothing_alpha: float = 0.5, pool: Optional[Tensor] = None) -> None:
        super().__init__()
        self.max_angle_deg = float(max_angle_deg)
        self.max_shift_frac = float(max_shift_frac)
        self.max_log_scale = float(max_log_scale)
        self.smoothing_alpha = float(smoothing_alpha)
        self.pool: Optional[Tensor]
        self.register_buffer("pool", pool)

    def forward(self, num_frames: int, generator: torch.Generator) -> Tensor:
        return random_shake_path(num_frames, generator, self.max_angle_deg, self.max_shift_frac,
                                 self.max_log_scale, self.smoothing_alpha, self.pool)
