"""StabilizerModule: motion estimation, correction planning and rendering as one differentiable graph."""

from typing import List, Optional, Tuple

import torch
from torch import Tensor, nn

from stn_stab.geometry import axis_affine
from stn_stab.motion.estimator import MotionEstimator
from stn_stab.planning.camera_path import chain_lags
from stn_stab.synthesis.crop import crop_offset, crop_size
from stn_stab.synthesis.homography_warp import homography_warp
from stn_stab.synthesis.integer_translate import integer_translate
from stn_stab.synthesis.scale_clamp import scale_clamp

SYNTHESES: List[str] = ["warp", "translate"]
#: how the motion to the previous frames is obtained for planners that need several lags (Ch. 5/6)
LAG_MOTIONS: List[str] = ["direct", "chained"]


class StabilizerModule(nn.Module):
    """A video stabiliser: ``estimate`` motion, ``plan`` corrections, ``render`` the stable frames.

    ``forward(video)`` runs the three stages on ``(T, C, H, W)`` or ``(B, T, C, H, W)`` float video in
    [0, 1] and returns the stabilised, border-cropped video ``(..., T, C, H', W')``. With
    ``synthesis="warp"`` it is differentiable end to end, from the output pixels back to the
    localisation network's weights, so it can be trained or used as a pre-processing layer. The device
    and dtype follow the input.

    Args:
        estimator: the motion estimator (e.g. ``MotionEstimator.pretrained()``).
        planner: a planner from :mod:`stn_stab.planning`; its ``lags`` say which frame pairs to estimate.
        synthesis: ``"warp"`` (bilinear homography warp, Ch. 5/7) or ``"translate"`` (whole-pixel pad
            and crop without interpolation, Ch. 6).
        crop_ratio: border crop, in total over both sides (thesis: 0.1, i.e. 5 % per side).
        clamp_scale: apply the thesis's scale clamp (Ch. 5: at most 2x / at least 0.5x the previous scale).
        lag_motion: for planners that need several lags (Ch. 5/6: the previous n frames): ``"direct"``
            estimates every lagged pair with the network, as the thesis does (n estimates per frame);
            ``"chained"`` estimates lag 1 only and composes the others
            (:func:`~stn_stab.planning.camera_path.chain_lags`). No effect on lag-1 planners.
    """

    synthesis: str
    crop_ratio: float
    clamp_scale: bool
    lag_motion: str

    def __init__(self, estimator: MotionEstimator, planner: nn.Module, synthesis: str = "warp",
                 crop_ratio: float = 0.1, clamp_scale: bool = False, lag_motion: str = "direct") -> None:
        super().__init__()
        if synthesis not in SYNTHESES:
            raise ValueError(f"synthesis must be one of {SYNTHESES}, got {synthesis!r}")
        if lag_motion not in LAG_MOTIONS:
            raise ValueError(f"lag_motion must be one of {LAG_MOTIONS}, got {lag_motion!r}")
        if not 0.0 <= crop_ratio < 1.0:
            raise ValueError(f"crop_ratio must be in [0, 1), got {crop_ratio}")
        self.estimator = estimator
        self.planner = planner
        self.synthesis = synthesis
        self.crop_ratio = float(crop_ratio)
        self.clamp_scale = clamp_scale
        self.lag_motion = lag_motion

    def lags(self) -> List[int]:
        """The frame lags to estimate: the planner's (``[1]`` for the path filters, ``1..n`` for Ch. 5/6), or
        ``[1]`` with ``lag_motion="chained"``."""
        if self.lag_motion == "chained":
            return [1]
        return self.planner.lags

    def estimate(self, video: Tensor) -> Tuple[Tensor, Tensor]:
        """Stage 1: ``past_homo_cur`` ``(T, L, 3, 3)`` and validity ``(T, L)`` for :meth:`lags`."""
        return self.estimator.lagged(video, self.lags())

    def plan(self, past_homo_cur: Tensor, valid: Tensor, height: int, width: int) -> Tensor:
        """Stage 2: corrections ``stable_homo_cur`` ``(T, 3, 3)`` (pixel coordinates, frame ``t`` -> output ``t``).

        ``past_homo_cur`` and ``valid`` hold the motion for :meth:`lags`, as :meth:`estimate` returns it.
        """
        if self.lag_motion == "chained":
            past_homo_cur, valid = chain_lags(past_homo_cur[:, 0], self.planner.lags)
        corrections = self.planner(past_homo_cur, valid, height, width)
        if self.clamp_scale:
            corrections = scale_clamp(corrections.unsqueeze(0), height, width).squeeze(0)
        return corrections

    def output_size(self, height: int, width: int) -> Tuple[int, int]:
        """``(H', W')`` of the rendered frames."""
        return crop_size(height, width, self.crop_ratio, True)

    def render(self, frames: Tensor, stable_homo_cur: Tensor) -> Tensor:
        """Stage 3: move frames ``(N, C, H, W)`` by their corrections ``(N, 3, 3)`` and crop the borders."""
        height, width = frames.shape[-2], frames.shape[-1]
        top, left, out_h, out_w = crop_offset(height, width, self.crop_ratio)
        if self.synthesis == "translate":
            shift = stable_homo_cur[:, :2, 2] / stable_homo_cur[:, 2:3, 2]
            moved = integer_translate(frames, shift)
            return moved[..., top:top + out_h, left:left + out_w]
        # warp straight into the cropped window: the same pixels as warp-then-crop, 19 % less work
        crop_homo = axis_affine(1.0, -float(left), 1.0, -float(top), stable_homo_cur)
        return homography_warp(frames, crop_homo @ stable_homo_cur, (out_h, out_w), "bilinear", "zeros")

    def stabilize(self, video: Tensor) -> Tensor:
        """All three stages on one video ``(T, C, H, W)``."""
        if video.dim() != 4:
            raise ValueError(f"video must be (T, C, H, W), got {video.shape}")
        height, width = video.shape[-2], video.shape[-1]
        past_homo_cur, valid = self.estimate(video)
        corrections = self.plan(past_homo_cur, valid, height, width)
        return self.render(video, corrections.to(video.dtype))

    def forward(self, video: Tensor) -> Tensor:
        """Stabilise ``(T, C, H, W)`` or ``(B, T, C, H, W)`` float video in [0, 1]."""
        if not video.is_floating_point():
            raise TypeError(f"video must be a float tensor in [0, 1], got {video.dtype}")
        if video.dim() == 4:
            return self.stabilize(video)
        if video.dim() == 5:
            outs: List[Tensor] = []
            for b in range(video.shape[0]):
                outs.append(self.stabilize(video[b]))
            return torch.stack(outs, dim=0)
        raise ValueError(f"video must be (T, C, H, W) or (B, T, C, H, W), got {video.shape}")


def describe(module: StabilizerModule) -> str:
    """One line naming the stages (for logs and the CLI)."""
    planner: Optional[nn.Module] = module.planner
    return f"{type(planner).__name__}({planner.extra_repr() if planner is not None else ''}) " \
           f"-> {module.synthesis}, crop {module.crop_ratio:g}"
