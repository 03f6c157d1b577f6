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
#: what the estimator's BatchNorm layers do in training mode when ``train_estimator=True``
ESTIMATOR_BN_MODES: List[str] = ["eval", "train"]
#: how the motion to the previous frames is obtained for planners that need several lags (Ch. 5/6)
LAG_MOTIONS: List[str] = ["direct", "chained"]


class StabilizerModule(nn.Module):
    """A video stabiliser: ``estimate`` motion, ``plan`` corrections, ``render`` the stable frames.

    ``forward(video)`` runs the three stages on ``(T, C, H, W)`` or ``(B, T, C, H, W)`` float video in
    [0, 1] and returns the stabilised, border-cropped video ``(..., T, C, H', W')``. With
    ``synthesis="warp"`` it is differentiable end to end, from the output pixels back to the
    localisation network's weights, so it can be trained or used as a pre-processing layer.

    Training mode: by default the estimator is frozen (``requires_grad`` False) and stays in eval mode
    whatever ``.train()`` is called on (this module or a model holding it): in training mode the
    network's BatchNorm layers would normalise by the statistics of each batch of frame pairs instead of
    the learned ones, which breaks the motion estimates, and would overwrite the running statistics.
    Gradients still flow through the frozen estimator to the input video. ``train_estimator=True`` makes
    the estimator trainable; its BatchNorm layers then stay in eval mode (``estimator_bn="eval"``,
    the usual fine-tuning choice: the learned statistics are kept, their affine weights train) or follow
    ``.train()`` (``estimator_bn="train"``: batch statistics, running statistics updated).

    Dtypes: the output has the input's dtype and device. float16 and bfloat16 video (on CPU, where the
    resizing kernels have no half-precision version) are processed in float32; float64 video is
    processed in float64, its motion estimated by the network in the network's own dtype. Under
    ``torch.autocast`` the stabiliser runs with autocast disabled: the camera path, its smoothing and
    the Gauss-Newton refinement need float32 at least (in bfloat16 the estimated shifts are off by
    pixels), and the network's share of a training step is small.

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
        train_estimator: make the estimator's parameters trainable and let ``.train()`` reach it (see
            above); ``False`` (default) freezes it and keeps it in eval mode.
        estimator_bn: with ``train_estimator=True``, the estimator's BatchNorm layers in training mode:
            ``"eval"`` (default, learned statistics kept) or ``"train"`` (batch statistics).
    """

    synthesis: str
    crop_ratio: float
    clamp_scale: bool
    lag_motion: str
    train_estimator: bool
    estimator_bn: str

    def __init__(self, estimator: MotionEstimator, planner: nn.Module, synthesis: str = "warp",
                 crop_ratio: float = 0.1, clamp_scale: bool = False, lag_motion: str = "direct",
                 train_estimator: bool = False, estimator_bn: str = "eval") -> None:
        super().__init__()
        if synthesis not in SYNTHESES:
            raise ValueError(f"synthesis must be one of {SYNTHESES}, got {synthesis!r}")
        if lag_motion not in LAG_MOTIONS:
            raise ValueError(f"lag_motion must be one of {LAG_MOTIONS}, got {lag_motion!r}")
        if not 0.0 <= crop_ratio < 1.0:
            raise ValueError(f"crop_ratio must be in [0, 1), got {crop_ratio}")
        if estimator_bn not in ESTIMATOR_BN_MODES:
            raise ValueError(f"estimator_bn must be one of {ESTIMATOR_BN_MODES}, got {estimator_bn!r}")
        # planners that keep the frames inside the crop window (the L1 planner) must plan for this window
        planned_crop = getattr(planner, "crop_ratio", None)
        if planned_crop is not None and float(planned_crop) != float(crop_ratio):
            raise ValueError(f"the planner plans for crop_ratio {planned_crop}, the module crops {crop_ratio}")
        self.estimator = estimator
        self.planner = planner
        self.synthesis = synthesis
        self.crop_ratio = float(crop_ratio)
        self.clamp_scale = clamp_scale
        self.lag_motion = lag_motion
        self.train_estimator = bool(train_estimator)
        self.estimator_bn = estimator_bn
        # follows .to(dtype) / .double() of this module: the dtype the estimator's weights have, so frames
        # are handed to it in that dtype (a float64 video to a float32 network, and the reverse)
        self.register_buffer("_weight_dtype", torch.zeros(0), persistent=False)
        if not self.train_estimator:
            estimator.requires_grad_(False)
        self.train(self.training)

    def train(self, mode: bool = True) -> "StabilizerModule":
        """Set training mode; the estimator follows only with ``train_estimator=True`` (its BatchNorm layers
        as ``estimator_bn`` says)."""
        super().train(mode)
        if not self.train_estimator:
            self.estimator.eval()
        elif mode and self.estimator_bn == "eval":
            for layer in self.estimator.modules():
                if isinstance(layer, nn.modules.batchnorm._BatchNorm):
                    layer.eval()
        return self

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
        # warp straight into the cropped window: the same pixels as warp-then-crop, without computing the pixels
        # the crop drops
        crop_homo = axis_affine(1.0, -float(left), 1.0, -float(top), stable_homo_cur)
        return homography_warp(frames, crop_homo @ stable_homo_cur, (out_h, out_w), "bilinear", "zeros")

    def stabilize(self, video: Tensor) -> Tensor:
        """All three stages on one video ``(T, C, H, W)``, with autocast disabled (see the class docstring)."""
        if video.dim() != 4:
            raise ValueError(f"video must be (T, C, H, W), got {video.shape}")
        if not torch.jit.is_scripting():
            # a nested `if`: TorchScript compiles only the branch a bare `is_scripting()` leaves live
            if torch.is_autocast_enabled(video.device.type):
                with torch.autocast(video.device.type, enabled=False):
                    return self._stabilize(video)
        return self._stabilize(video)

    def _stabilize(self, video: Tensor) -> Tensor:
        height, width = video.shape[-2], video.shape[-1]
        # float16 / bfloat16 frames are processed in float32, float64 in float64 (docstring)
        work_dtype = torch.float64 if video.dtype == torch.float64 else torch.float32
        frames = video.to(work_dtype)
        weight_dtype = self._weight_dtype.dtype
        past_homo_cur, valid = self.estimate(frames.to(weight_dtype))
        path_dtype = torch.float64 if work_dtype == torch.float64 or weight_dtype == torch.float64 \
            else torch.float32
        corrections = self.plan(past_homo_cur.to(path_dtype), valid, height, width)
        return self.render(frames, corrections.to(work_dtype)).to(video.dtype)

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
