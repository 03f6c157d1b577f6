"""Limit how fast the scale of a homography sequence may change (thesis Ch. 5)."""

from __future__ import annotations

from typing import List, Optional

import torch
from torch import Tensor, nn

from stn_stab.checks import check_all, check_finite
from stn_stab.geometry import homography_scale


def scale_clamp(
    ref_homo_cur: Tensor,
    height: int,
    width: int,
    prev_scale: Optional[Tensor] = None,
    low: float = 0.5,
    high: float = 2.0,
) -> Tensor:
    r"""Keep the scale of each homography within ``[low, high]`` times the scale of the previous output.

    Thesis Ch. 5: "we do not allow [the scale] to be higher than 2 times the previous value, or lower than
    half of it". The scale of a homography is :math:`s = \sqrt{|\det A|}` of its affine 2x2 block ``A``
    (after dividing by ``h33``; :func:`stn_stab.geometry.homography_scale`). Walking along ``T``, with
    ``p_t`` the scale of output ``t - 1`` (``prev_scale`` for ``t = 0``), a homography with
    ``s_t > high * p_t`` or ``s_t < low * p_t`` is replaced by ``H_t @ S(k)``, where ``S(k)`` scales by ``k``
    about the image centre ``c = ((W - 1) / 2, (H - 1) / 2)`` of frame ``cur``. Composing on that side keeps
    the rest of the motion: the centre still maps to ``H_t c`` (the translation of
    :func:`stn_stab.geometry.homography_to_translation` is unchanged) and so does the rotation. ``k`` is
    solved in closed form so that the output scale is exactly the clamped value
    ``clamp(s_t, low * p_t, high * p_t)``, projective homographies included (``k = s' / s`` for affine ones),
    as long as the centre stays in front of the camera (``1 + (1 - k) q > 0`` below; always so for video
    motion). Homographies within the bounds are returned unchanged, bit for bit.

    Args:
        ref_homo_cur: ``(B, T, 3, 3)`` floating-point homographies in **pixel** coordinates, in time
            order.
        height: frame height in pixels (for the centre).
        width: frame width in pixels (for the centre).
        prev_scale: ``(B,)`` scale of the output just before ``t = 0`` (to continue a sequence processed in
            chunks: pass ``homography_scale(previous_output[:, -1])``). Defaults to ``1`` (identity).
        low: smallest allowed ratio to the previous scale, ``0 < low <= high``.
        high: largest allowed ratio to the previous scale.

    Returns:
        ``(B, T, 3, 3)`` homographies whose scales change by a factor within ``[low, high]`` per step.
        Differentiable (except exactly at the clamp boundaries); gradients flow through the previous scales.

    Raises:
        TypeError: an input is not a floating-point tensor.
        ValueError: bad shapes, mismatched batch sizes, non-positive sizes or bounds, NaN/inf entries or a
            homography with a zero scale.
    """
    if not isinstance(ref_homo_cur, Tensor):
        raise TypeError(f"ref_homo_cur must be a torch.Tensor, got {type(ref_homo_cur)}")
    if not ref_homo_cur.is_floating_point():
        raise TypeError(f"ref_homo_cur must be a floating-point tensor, got {ref_homo_cur.dtype}")
    if ref_homo_cur.dim() != 4 or ref_homo_cur.shape[2] != 3 or ref_homo_cur.shape[3] != 3:
        raise ValueError(f"ref_homo_cur must have shape (B, T, 3, 3), got {ref_homo_cur.shape}")
    if height <= 0 or width <= 0:
        raise ValueError(f"height and width must be positive, got {height} x {width}")
    if not (low > 0.0 and low <= high):
        raise ValueError(f"need 0 < low <= high, got low={low}, high={high}")
    check_finite(ref_homo_cur, "ref_homo_cur contains NaN or inf")
    batch = ref_homo_cur.shape[0]
    if ref_homo_cur.shape[1] == 0:
        return ref_homo_cur.clone()
    if prev_scale is None:
        prev = torch.ones(batch, dtype=ref_homo_cur.dtype, device=ref_homo_cur.device)
    else:
        if not isinstance(prev_scale, Tensor):
            raise TypeError(f"prev_scale must be a torch.Tensor, got {type(prev_scale)}")
        if not prev_scale.is_floating_point():
            raise TypeError(f"prev_scale must be a floating-point tensor, got {prev_scale.dtype}")
        if prev_scale.dim() != 1 or prev_scale.shape[0] != batch:
            raise ValueError(f"prev_scale must have shape ({batch},), got {prev_scale.shape}")
        check_all(torch.isfinite(prev_scale) & (prev_scale > 0), "prev_scale must be finite and positive")
        prev = prev_scale.to(ref_homo_cur.dtype)

    scales = homography_scale(ref_homo_cur)  # (B, T)
    check_all(torch.isfinite(scales) & (scales > 0), "ref_homo_cur has a singular (zero-scale) homography or h33 = 0")
    cx = (width - 1) / 2.0
    cy = (height - 1) / 2.0
    # third homogeneous coordinate of the image centre under the h33-normalised homography
    centre_w = 1.0 + (ref_homo_cur[..., 2, 0] * cx + ref_homo_cur[..., 2, 1] * cy) / ref_homo_cur[..., 2, 2]
    zeros = torch.zeros_like(prev)
    ones = torch.ones_like(prev)

    outputs: List[Tensor] = []
    for t in range(ref_homo_cur.shape[1]):
        homo = ref_homo_cur[:, t]
        scale = scales[:, t]
        target = torch.minimum(torch.maximum(scale, low * prev), high * prev)
        clamped = (scale > high * prev) | (scale < low * prev)
        # H @ S(k) has the 2x2 block k * A and the normalising entry 1 + (1 - k) * q with q = centre_w - 1, so
        # its scale is k * s / (1 + (1 - k) q); setting that to the target gives k linearly.
        q = centre_w[:, t] - 1.0
        factor = target * centre_w[:, t] / (scale + target * q)
        factor = torch.where(clamped, factor, ones)
        shift = 1.0 - factor
        scaling = torch.stack(
            [factor, zeros, shift * cx, zeros, factor, shift * cy, zeros, zeros, ones], dim=-1
        ).reshape(batch, 3, 3)
        outputs.append(torch.where(clamped[:, None, None], homo @ scaling, homo))
        prev = target
    return torch.stack(outputs, dim=1)


class ScaleClamp(nn.Module):
    """Module form of :func:`scale_clamp`.

    Args:
        low: smallest allowed ratio of a scale to the previous one (thesis: ``0.5``).
        high: largest allowed ratio (thesis: ``2.0``).

    Shape:
        - ref_homo_cur: ``(B, T, 3, 3)`` pixel homographies; prev_scale: ``(B,)`` or ``None``.
        - output: ``(B, T, 3, 3)``.

    Example:
        >>> import torch
        >>> zoom = torch.diag(torch.tensor([3.0, 3.0, 1.0]))[None, None]
        >>> out = ScaleClamp()(zoom, height=5, width=5)
        >>> out[0, 0].round(decimals=6)  # scaled by 2 / 3 about the centre (2, 2)
        tensor([[2., 0., 2.],
                [0., 2., 2.],
                [0., 0., 1.]])
    """

    def __init__(self, low: float = 0.5, high: float = 2.0) -> None:
        super().__init__()
        if not (low > 0.0 and low <= high):
            raise ValueError(f"need 0 < low <= high, got low={low}, high={high}")
        self.low = float(low)
        self.high = float(high)

    def forward(
        self, ref_homo_cur: Tensor, height: int, width: int, prev_scale: Optional[Tensor] = None
    ) -> Tensor:
        return scale_clamp(ref_homo_cur, height, width, prev_scale, self.low, self.high)

    def extra_repr(self) -> str:
        return f"low={self.low}, high={self.high}"
