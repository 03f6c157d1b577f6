"""The Spatial Transformer (thesis Ch. 4): localisation net + grid generator + sampler."""


from typing import Tuple

from kornia.geometry.transform import warp_perspective
from torch import Tensor, nn

from stn_stab.motion.localization import (
    LocalizationNet,
    crop_normalized_to_frame_pixels,
    prepare_frames,
)


def estimate_prepared(net: LocalizationNet, ref_prepared: Tensor, cur_prepared: Tensor,
                      refine_iterations: int = 0) -> Tensor:
    """Eager convenience for :meth:`LocalizationNet.estimate` (motion from prepared inputs)."""
    return net.estimate(ref_prepared, cur_prepared, refine_iterations)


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
        homo_norm = self.localization.estimate(prepare_frames(ref), prepare_frames(cur), self.refine_iterations)
        ref_homo_cur = crop_normalized_to_frame_pixels(homo_norm, height, width)
        aligned = warp_perspective(cur, ref_homo_cur, (height, width), mode="bilinear", padding_mode="zeros",
                                   align_corners=True)
        return aligned, ref_homo_cur
