"""The Spatial Transformer (thesis Ch. 4): localisation net + grid generator + sampler."""


from typing import Tuple

import torch
from kornia.geometry.transform import warp_perspective
from torch import Tensor, nn

from stn_stab.motion.localization import (
    LocalizationNet,
    crop_normalized_to_frame_pixels,
    prepare_frames,
)


def _norm_to_net_pixels(homo_norm: Tensor) -> Tensor:
    """Normalised -> 160x120 pixel coordinates (scriptable; kornia's helper is not needed here)."""
    pix_from_norm = torch.zeros(3, 3, dtype=homo_norm.dtype, device=homo_norm.device)
    pix_from_norm[0, 0] = (160 - 1) / 2.0
    pix_from_norm[0, 2] = (160 - 1) / 2.0
    pix_from_norm[1, 1] = (120 - 1) / 2.0
    pix_from_norm[1, 2] = (120 - 1) / 2.0
    pix_from_norm[2, 2] = 1.0
    return pix_from_norm @ homo_norm @ torch.linalg.inv(pix_from_norm)


def estimate_prepared(net: LocalizationNet, ref_prepared: Tensor, cur_prepared: Tensor,
                      refine_iterations: int = 0) -> Tensor:
    """``ref_homo_cur_norm`` ``(B, 3, 3)`` from prepared inputs ``(B, 1, 120, 160)``.

    With ``refine_iterations > 0`` the estimate is refined iteratively (as in IC-STN): ``cur`` is warped by
    the current estimate, the network estimates the residual motion, and the two are composed:
    ``ref_homo_cur = ref_homo_warped @ warped_homo_cur``.
    """
    ref_homo_cur = net.to_homography(net.forward_prepared(ref_prepared, cur_prepared))
    for _ in range(refine_iterations):
        warped = warp_perspective(cur_prepared, _norm_to_net_pixels(ref_homo_cur), (120, 160),
                                  mode="bilinear", padding_mode="zeros", align_corners=True)
        ref_homo_warped = net.to_homography(net.forward_prepared(ref_prepared, warped))
        ref_homo_cur = ref_homo_warped @ ref_homo_cur
    return ref_homo_cur


class SpatialTransformer(nn.Module):
    """Align ``cur`` to ``ref``: estimate the motion, generate the sampling grid, resample ``cur``.

    Differentiable end to end: gradients of a loss on the aligned image reach the localisation net.

    Args:
        localization: the localisation network.
        refine_iterations: iterative refinement steps (0 = a single pass, as the thesis).
    """

    refine_iterations: int

    def __init__(self, localization: LocalizationNet, refine_iterations: int = 0) -> None:
        super().__init__()
        if refine_iterations < 0:
            raise ValueError(f"refine_iterations must be >= 0, got {refine_iterations}")
        self.localization = localization
        self.refine_iterations = refine_iterations

    def forward(self, ref: Tensor, cur: Tensor) -> Tuple[Tensor, Tensor]:
        """Align frames.

        Args:
            ref: ``(B, C, H, W)`` reference frames, float in [0, 1].
            cur: ``(B, C, H, W)`` frames to align.

        Returns:
            ``aligned`` ``(B, C, H, W)``, ``cur`` resampled into ``ref``'s coordinates (zeros outside), and
            ``ref_homo_cur`` ``(B, 3, 3)`` in full-resolution pixel coordinates.
        """
        if ref.shape != cur.shape or ref.dim() != 4:
            raise ValueError(f"ref and cur must both be (B, C, H, W), got {ref.shape} and {cur.shape}")
        height, width = ref.shape[-2], ref.shape[-1]
        homo_norm = estimate_prepared(self.localization, prepare_frames(ref), prepare_frames(cur),
                                      self.refine_iterations)
        ref_homo_cur = crop_normalized_to_frame_pixels(homo_norm, height, width)
        aligned = warp_perspective(cur, ref_homo_cur, (height, width), mode="bilinear", padding_mode="zeros",
                                   align_corners=True)
        return aligned, ref_homo_cur
