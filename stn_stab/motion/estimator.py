"""MotionEstimator: frame-to-frame (and lagged) homographies of a video, batched."""


from typing import List, Optional, Tuple

import torch
from torch import Tensor, nn

from stn_stab.motion.checkpoint import load_localization
from stn_stab.motion.full_frame import (
    crop_to_full_normalized,
    full_normalized_to_frame_pixels,
    prepare_packed,
    unpack_prepared,
)
from stn_stab.motion.keyframes import consecutive_from_keyframes, keyframe_lags
from stn_stab.motion.localization import LocalizationNet, crop_normalized_to_frame_pixels, prepare_frames
from stn_stab.motion.refine import (
    check_loss,
    dominant_motion_refine_with_confidence,
    lucas_kanade_refine_with_confidence,
)

#: frames between the keyframes that lag-1 motion is estimated against (stn_stab.motion.keyframes); the
#: catalogue's default (stn_stab.catalogue.DEFAULT_KEYFRAME_INTERVAL) is the same number
DEFAULT_KEYFRAME_INTERVAL = 10


def usable_homographies(homographies: Tensor) -> Tensor:
    """Which homographies ``(..., 3, 3)`` are finite and not degenerate: a bool tensor of shape ``(...)``."""
    flat = homographies.reshape(-1, 3, 3)
    finite = torch.isfinite(flat).flatten(1).all(dim=1)
    safe = torch.where(finite[:, None, None], flat, torch.zeros_like(flat))
    det = torch.linalg.det(safe[:, :2, :2] / safe[:, 2:3, 2:3].clamp_min(1e-12))
    good = finite & (det > 1e-3) & (det < 1e3)
    return good.reshape(homographies.shape[:-2])


def sanitize_homographies(homographies: Tensor) -> Tuple[Tensor, int]:
    """Replace non-finite or degenerate homographies ``(..., 3, 3)`` by the identity.

    Returns:
        The cleaned homographies and how many were replaced (the CLI reports it in a warning).
    """
    good = usable_homographies(homographies)[..., None, None]
    eye = torch.eye(3, dtype=homographies.dtype, device=homographies.device).expand_as(homographies)
    cleaned = torch.where(good, torch.nan_to_num(homographies, nan=0.0, posinf=0.0, neginf=0.0), eye)
    return cleaned, int((~good).sum())


class MotionEstimator(nn.Module):
    """Estimate camera motion between video frames with the STN's localisation network.

    ``estimator(frames)`` returns the frame-to-frame homographies ``prev_homo_cur`` ``(T - 1, 3, 3)``:
    element ``t`` maps pixel coordinates of frame ``t + 1`` to frame ``t`` (so warping frame ``t + 1`` by it
    aligns it to frame ``t``), in full-resolution pixel coordinates.

    Each pair is estimated by the localisation network on the centred 4:3 crop (optionally refined by
    re-estimating the residual, ``refine_iterations``), then by direct Gauss-Newton refinement on the images,
    ``lk_coarse_iterations`` at half resolution then ``lk_iterations`` at full (both 0 = the network alone):

    * ``full_frame=True``: on the whole frame at the network's scale (e.g. 282x120 for 2.35:1),
      locally contrast-normalised, from the network's estimate and from the identity, keeping the one that
      explains more of the frame (:func:`stn_stab.motion.refine.dominant_motion_refine`). This follows the
      background where a large moving object fills the crop. :meth:`prepare` then packs the network input
      and the whole frame in one tensor (:func:`stn_stab.motion.full_frame.pack_prepared`), and
      :meth:`estimate_pairs` gives homographies in the whole frame's normalised coordinates;
    * ``full_frame=False`` (default): on the 160x120 crop (:func:`stn_stab.motion.refine.lucas_kanade_refine`);
      prepared frames and estimates are the network's. Several times faster (docs/benchmarks.md, "Motion
      on video"); the translation part it estimates is as good on our clips, only rotation and zoom suffer
      from a moving object in the crop. :func:`stn_stab.systems.build_stabilizer` picks per system.

    :meth:`prepare`, :meth:`estimate_pairs` and :meth:`to_pixels` always go together, whatever the mode.

    Args:
        localization: the localisation network (:meth:`pretrained` loads the shipped one).
        refine_iterations: network refinement steps per pair (see :func:`estimate_prepared`).
        batch_size: frame pairs per pass (16: the Gauss-Newton refinement is fastest on small batches).
        lk_iterations: Gauss-Newton steps at 160x120.
        lk_coarse_iterations: Gauss-Newton steps at 80x60 before those.
        full_frame: refine on the whole frame towards the dominant motion (see above).
        keyframe_interval: ``K``; frame-to-frame motion (:meth:`forward`, and :meth:`lagged` with ``lags=[1]``)
            is estimated against keyframes ``0, K, 2K, ...`` and composed back
            (:mod:`stn_stab.motion.keyframes`), so that estimation errors add up over keyframes only.
            1: every frame against the previous one, as the thesis does. Other lags are always direct.
        loss: the M-estimator of the Gauss-Newton refinement's per-pixel IRLS weights
            (:func:`stn_stab.motion.refine.robust_weights`): ``"geman_mcclure"`` (default) or ``"tukey"``
            (redescending, with the pair's own MAD scale: pixels of objects that move on their own stop pulling
            once the estimate is near the background's motion), or ``"huber"`` (a fixed threshold). The choice
            was measured by ``bench/bench_motion_video.py`` (docs/benchmarks.md, "Motion on video").

    Confidence: :meth:`forward_with_confidence` and :meth:`estimate_pairs_with_confidence` also return, per
    frame pair, the share of the refinement's pixels whose photometric residual at the estimate is small (in
    ``[0, 1]``; 1 when no refinement runs). A moving object lowers it by about its share of the frame; a wrong
    or diverged estimate, a cut or a flash lowers it much more. Planners may lower such a frame's weight.
    """

    refine_iterations: int
    batch_size: int
    lk_iterations: int
    lk_coarse_iterations: int
    full_frame: bool
    keyframe_interval: int
    loss: str

    def __init__(self, localization: LocalizationNet, refine_iterations: int = 0, batch_size: int = 16,
                 lk_iterations: int = 1, lk_coarse_iterations: int = 3, full_frame: bool = False,
                 keyframe_interval: int = 1, loss: str = "geman_mcclure") -> None:
        super().__init__()
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        if keyframe_interval < 1:
            raise ValueError(f"keyframe_interval must be >= 1, got {keyframe_interval}")
        if refine_iterations < 0 or lk_iterations < 0 or lk_coarse_iterations < 0:
            raise ValueError("iteration counts must be >= 0, got "
                             f"{refine_iterations}, {lk_iterations}, {lk_coarse_iterations}")
        check_loss(loss)
        self.localization = localization
        self.refine_iterations = refine_iterations
        self.batch_size = batch_size
        self.lk_iterations = lk_iterations
        self.lk_coarse_iterations = lk_coarse_iterations
        self.full_frame = full_frame
        self.keyframe_interval = keyframe_interval
        self.loss = loss

    @classmethod
    def pretrained(cls, refine_iterations: int = 0, batch_size: int = 16, weights: Optional[str] = None,
                   lk_iterations: int = 1, lk_coarse_iterations: int = 3,
                   full_frame: bool = False, keyframe_interval: int = DEFAULT_KEYFRAME_INTERVAL,
                   loss: str = "geman_mcclure") -> "MotionEstimator":
        """The estimator with the weights shipped inside the package (no download), keyframe-anchored by default.

        ``weights``: another weights file instead, as :func:`~stn_stab.motion.checkpoint.load_localization` reads
        (an exported ``.pt`` or a Lightning training ``.ckpt``)."""
        return cls(load_localization(weights), refine_iterations, batch_size, lk_iterations, lk_coarse_iterations,
                   full_frame, keyframe_interval, loss)

    def prepare(self, frames: Tensor) -> Tensor:
        """Prepared frames ``(T, 1, h, w)`` for frames ``(T, C, H, W)``; prepare once, pair many times.

        The network inputs ``(T, 1, 120, 160)``, or with ``full_frame`` those packed with the whole frames.
        """
        if self.full_frame:
            return prepare_packed(frames)
        return prepare_frames(frames)

    def estimate_pairs(self, ref_prepared: Tensor, cur_prepared: Tensor) -> Tensor:
        """``ref_homo_cur_norm`` ``(N, 3, 3)`` for prepared pairs, in batches of ``batch_size``.

        In the normalised coordinates of the network crop, or with ``full_frame`` of the whole frame.
        """
        return self.estimate_pairs_with_confidence(ref_prepared, cur_prepared)[0]

    @torch.jit.export
    def estimate_pairs_with_confidence(self, ref_prepared: Tensor, cur_prepared: Tensor) -> Tuple[Tensor, Tensor]:
        """:meth:`estimate_pairs` and each pair's confidence ``(N,)`` in ``[0, 1]`` (see the class docstring)."""
        out: List[Tensor] = []
        confidences: List[Tensor] = []
        for start in range(0, ref_prepared.shape[0], self.batch_size):
            stop = start + self.batch_size
            ref, cur = ref_prepared[start:stop], cur_prepared[start:stop]
            if self.full_frame:
                ref_net, ref_full = unpack_prepared(ref)
                cur_net, cur_full = unpack_prepared(cur)
                homo = self.localization.estimate(ref_net, cur_net, self.refine_iterations)
                homo = crop_to_full_normalized(homo, ref_full.shape[-2], ref_full.shape[-1])
                confidence = torch.ones(homo.shape[0], dtype=homo.dtype, device=homo.device)
                if self.lk_iterations + self.lk_coarse_iterations > 0:
                    homo, confidence = dominant_motion_refine_with_confidence(
                        ref_full, cur_full, homo, self.lk_iterations, self.lk_coarse_iterations, loss=self.loss)
            else:
                homo = self.localization.estimate(ref, cur, self.refine_iterations)
                homo, confidence = lucas_kanade_refine_with_confidence(
                    ref, cur, homo, self.lk_iterations, self.lk_coarse_iterations, loss=self.loss)
            out.append(homo)
            confidences.append(confidence)
        if len(out) == 0:
            return (torch.zeros(0, 3, 3, dtype=ref_prepared.dtype, device=ref_prepared.device),
                    torch.zeros(0, dtype=ref_prepared.dtype, device=ref_prepared.device))
        return torch.cat(out, dim=0), torch.cat(confidences, dim=0)

    def to_pixels(self, homo_norm: Tensor, height: int, width: int) -> Tensor:
        """:meth:`estimate_pairs`'s normalised homographies ``(N, 3, 3)`` to frame pixel coordinates."""
        if self.full_frame:
            return full_normalized_to_frame_pixels(homo_norm, height, width)
        return crop_normalized_to_frame_pixels(homo_norm, height, width)

    def lagged(self, frames: Tensor, lags: List[int]) -> Tuple[Tensor, Tensor]:
        """Homographies between each frame and the frames ``lags`` before it, in one batched pass.

        Args:
            frames: ``(T, C, H, W)`` float in [0, 1].
            lags: positive lags, e.g. ``[1, ..., 20]`` for the thesis's "previous n = 20 frames".

        Returns:
            ``past_homo_cur`` ``(T, L, 3, 3)`` (element ``[t, i]`` maps frame ``t`` to frame ``t - lags[i]``;
            identity where that frame doesn't exist) and a validity mask ``(T, L)``.
        """
        _check_frames(frames)
        num, height, width = frames.shape[0], frames.shape[-2], frames.shape[-1]
        if len(lags) == 0:
            raise ValueError(f"lags must be a non-empty list of positive integers, got {lags}")
        for lag in lags:
            if lag < 1:
                raise ValueError(f"lags must be a non-empty list of positive integers, got {lags}")
        prepared = self.prepare(frames)
        if self.keyframe_interval > 1 and len(lags) == 1 and lags[0] == 1:
            prev_homo_cur = self._keyframe_motion(prepared, height, width)
            return prev_homo_cur.unsqueeze(1), (torch.arange(num, device=frames.device) >= 1).unsqueeze(1)
        # pairs are gathered by slicing, lag by lag: shapes then follow from T alone (no boolean-mask
        # indexing), which keeps the graph exportable with torch.export
        refs: List[Tensor] = []
        curs: List[Tensor] = []
        counts: List[int] = []
        for lag in lags:
            count = max(num - lag, 0)
            counts.append(count)
            refs.append(prepared[:count])
            curs.append(prepared[num - count:])
        homo = self.to_pixels(self.estimate_pairs(torch.cat(refs, 0), torch.cat(curs, 0)), height, width)
        eye = torch.eye(3, dtype=frames.dtype, device=frames.device)
        columns: List[Tensor] = []
        masks: List[Tensor] = []
        start = 0
        for i, lag in enumerate(lags):
            count = counts[i]
            missing = num - count
            columns.append(torch.cat([eye.expand(missing, 3, 3), homo[start:start + count]], 0))
            masks.append(torch.arange(num, device=frames.device) >= lag)
            start += count
        return torch.stack(columns, 1), torch.stack(masks, 1)

    def forward(self, frames: Tensor) -> Tensor:
        """Frame-to-frame homographies ``prev_homo_cur`` ``(T - 1, 3, 3)`` for frames ``(T, 3, H, W)``."""
        return self.forward_with_confidence(frames)[0]

    @torch.jit.export
    def forward_with_confidence(self, frames: Tensor) -> Tuple[Tensor, Tensor]:
        """:meth:`forward` and a confidence ``(T - 1,)`` in ``[0, 1]`` per frame pair (see the class docstring).

        With keyframes, pair ``t`` (frames ``t``, ``t + 1``) is composed from the estimates of frames ``t`` and
        ``t + 1`` against their keyframe; its confidence is the lower of the two (the second alone where frame
        ``t`` is that keyframe).
        """
        _check_frames(frames)
        height, width = frames.shape[-2], frames.shape[-1]
        prepared = self.prepare(frames)
        if self.keyframe_interval > 1:
            prev_homo_cur, confidence = self._keyframe_motion_with_confidence(prepared, height, width)
            return prev_homo_cur[1:], confidence[1:]
        homo, confidence = self.estimate_pairs_with_confidence(prepared[:-1], prepared[1:])
        return self.to_pixels(homo, height, width), confidence

    def _keyframe_motion(self, prepared: Tensor, height: int, width: int) -> Tensor:
        """``prev_homo_cur`` ``(T, 3, 3)`` (identity first) estimated against keyframes."""
        return self._keyframe_motion_with_confidence(prepared, height, width)[0]

    def _keyframe_motion_with_confidence(self, prepared: Tensor, height: int, width: int) -> Tuple[Tensor, Tensor]:
        """``prev_homo_cur`` ``(T, 3, 3)`` (identity first) estimated against keyframes, and ``(T,)`` confidences."""
        num = prepared.shape[0]
        lags = keyframe_lags(num, self.keyframe_interval)
        cur = torch.arange(1, num, device=prepared.device)
        ref = cur - torch.tensor(lags[1:], dtype=torch.long, device=prepared.device)
        homo, key_confidence = self.estimate_pairs_with_confidence(prepared[ref], prepared[cur])
        homo = self.to_pixels(homo, height, width)
        eye = torch.eye(3, dtype=homo.dtype, device=homo.device).unsqueeze(0)
        one = torch.ones(1, dtype=key_confidence.dtype, device=key_confidence.device)
        key_confidence = torch.cat([one, key_confidence], 0)
        # frame t - 1 is t's keyframe (frame 0 and each frame after a keyframe): t's own estimate alone
        index = torch.arange(num, device=prepared.device)
        segment_start = (index == 0) | ((index - 1) % self.keyframe_interval == 0)
        previous = torch.cat([one, key_confidence[:-1]], 0)
        confidence = torch.where(segment_start, key_confidence, torch.minimum(previous, key_confidence))
        return consecutive_from_keyframes(torch.cat([eye, homo], 0), self.keyframe_interval), confidence


def _check_frames(frames: Tensor) -> None:
    if not isinstance(frames, Tensor):
        raise TypeError(f"frames must be a torch.Tensor, got {type(frames).__name__}")
    if not frames.is_floating_point():
        raise TypeError(f"frames must be a float tensor in [0, 1], got {frames.dtype}")
    if frames.dim() != 4 or (frames.shape[1] != 1 and frames.shape[1] != 3):
        raise ValueError(f"frames must have shape (T, C, H, W) with C in (1, 3), got {frames.shape}")
    if frames.shape[0] < 2:
        raise ValueError(f"need at least 2 frames to estimate motion, got {frames.shape[0]}")
    if frames.shape[-2] < 16 or frames.shape[-1] < 16:
        raise ValueError(f"frames too small for the network: {frames.shape[-1]}x{frames.shape[-2]} (min 16x16)")
