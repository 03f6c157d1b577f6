"""Live stabilisation: one frame in, its stabilised version out at once (zero frames of look-ahead).

:class:`OnlineStabilizer` wraps a :class:`~stn_stab.stabilizer.StabilizerModule` whose planner is causal.
For each pushed frame it estimates the motion to the previous frames the planner needs (its ``lags``),
appends that row of motion to a sliding window of the last ``history`` frames, re-plans the corrections
over the window and renders only the current frame. Memory and per-frame work are bounded by ``history``.

Within the first ``history`` frames the output equals the offline module's on the same frames; later the
planner sees only the window, so filters with an infinite memory (EWMA, causal Butterworth, Kalman) forget
motion older than ``history`` frames: choose ``history`` well above the filter's time constant (the default
64 frames against the thesis's span of 20 leaves a weight below 0.2 % outside the window). The lag averages
of Ch. 5/6 (:class:`~stn_stab.planning.LagAveragePlanner`) only use the current row and equal the offline
output on every frame.

Building a causal system:

* ``build_online("translation-ewma")`` (Ch. 6), ``"homography-ma"`` (Ch. 5), their ``-dual`` forms and
  ``"translation-mvi"`` (Eq. 2.2) are causal as they are;
* the ``*-filter`` methods (Ch. 7) with ``filter_name`` ``"kalman"`` (the default here), ``"ewma"``,
  ``"moving_average"`` or ``"butterworth"``, without the offline path detrending (its least-squares trend
  line depends on every frame) and the still-camera lock (the mean of every frame).
  ``build_smoother("butterworth")`` is zero-phase (it needs the future), so
  :func:`build_online` swaps in ``Butterworth(zero_phase=False)``; by hand::

      module = build_stabilizer("translation-filter", "butterworth")
      module.planner = PathSmoothingPlanner(Butterworth(order=2, cutoff=70.0, fps=30.0, zero_phase=False),
                                            "translation", detrend=False)
      online = OnlineStabilizer(module)
"""

from typing import List, Optional, Tuple

import torch
from torch import Tensor, nn

from stn_stab.motion.estimator import MotionEstimator, sanitize_homographies, usable_homographies
from stn_stab.motion.keyframes import keyframe_lag
from stn_stab.planning import LagAveragePlanner, MotionIntegrationPlanner, PathSmoothingPlanner
from stn_stab.smoothing import EWMA, Butterworth, DualEWMA, DualMovingAverage, Kalman, MovingAverage
from stn_stab.stabilizer import StabilizerModule
from stn_stab.systems import build_stabilizer, default_level

#: filters for the ``*-filter`` methods that :func:`build_online` accepts (all used causally)
CAUSAL_FILTERS: List[str] = ["kalman", "butterworth", "ewma", "moving_average"]


def causal_smoother_problem(smoother: nn.Module) -> Optional[str]:
    """Why a path filter needs future frames, or ``None`` when it is causal."""
    if isinstance(smoother, MovingAverage):
        return None if smoother.causal else "a centred MovingAverage (use causal=True)"
    if isinstance(smoother, (DualMovingAverage, EWMA, DualEWMA)):
        return None
    if isinstance(smoother, Butterworth):
        return None if not smoother.zero_phase else "a zero-phase Butterworth (use zero_phase=False)"
    if isinstance(smoother, Kalman):
        return None if not smoother.smoother else "a Kalman RTS smoother (use smoother=False)"
    return f"{type(smoother).__name__}, which uses future frames or is not known to be causal"


def check_causal(planner: nn.Module) -> None:
    """Raise ``ValueError`` unless ``planner`` plans each frame from the current and past frames only.

    Causal: :class:`~stn_stab.planning.LagAveragePlanner`, :class:`~stn_stab.planning.MotionIntegrationPlanner`
    and :class:`~stn_stab.planning.PathSmoothingPlanner` with ``detrend=False`` and
    ``MovingAverage(causal=True)``, ``DualMovingAverage``, ``EWMA``, ``DualEWMA``,
    ``Butterworth(zero_phase=False)`` or ``Kalman(smoother=False)``. Not causal: path detrending (the
    offline default), Gaussian, FFT, centred moving average, zero-phase Butterworth, Kalman with the RTS
    smoother, and any planner or filter not listed.
    """
    if isinstance(planner, (LagAveragePlanner, MotionIntegrationPlanner)):
        return
    if isinstance(planner, PathSmoothingPlanner):
        if planner.detrend:
            raise ValueError("online stabilisation needs PathSmoothingPlanner(detrend=False): the trend line "
                             "is fitted to the whole path, which is in the future")
        problem = causal_smoother_problem(planner.smoother)
        if problem is None:
            return
        raise ValueError(f"online stabilisation needs a causal path filter, got {problem}")
    raise ValueError(f"online stabilisation needs a causal planner, got {type(planner).__name__}")


class OnlineStabilizer(nn.Module):
    """Stabilise a live stream frame by frame with a causal :class:`~stn_stab.stabilizer.StabilizerModule`.

    ``push(frame)`` returns the stabilised current frame with no look-ahead. State: the network inputs
    (``(1, 120, 160)`` each) of the last ``max(lags)`` frames (``keyframe_interval`` for lag 1 against
    keyframes, as offline) and the motion rows ``past_homo_cur``
    ``(L, 3, 3)`` with validity ``(L,)`` of the last ``history`` frames; nothing else grows. Per frame it
    runs the network on at most ``len(lags)`` pairs, plans over at most ``history`` rows and renders one
    frame. Non-finite or degenerate estimates are replaced by the identity and counted in
    ``num_replaced`` (as :func:`stn_stab.streaming.estimate_stream` does). Gradients are off (live use);
    the device and dtype follow the frames (move ``module`` there first, then :meth:`reset`).

    Args:
        module: the stabiliser; its planner must be causal (see :func:`check_causal`).
        history: frames in the planning window, ``>= max(module.lags())`` and ``>= 2``.

    Raises:
        TypeError: ``module`` is not a ``StabilizerModule`` (a scripted one can't be inspected).
        ValueError: a non-causal planner, or ``history`` too small.

    Example:
        >>> online = build_online("translation-ewma")           # doctest: +SKIP
        >>> for frame in frames:                                 # (3, H, W) float in [0, 1]
        ...     show(online.push(frame))                         # (3, H', W')
    """

    history: int

    def __init__(self, module: StabilizerModule, history: int = 64) -> None:
        super().__init__()
        if not isinstance(module, StabilizerModule):
            raise TypeError(f"module must be a StabilizerModule, got {type(module).__name__}")
        check_causal(module.planner)
        lags = list(module.lags())
        if isinstance(history, bool) or not isinstance(history, int):
            raise TypeError(f"history must be an int, got {type(history).__name__}")
        # the planner's lags, not the estimated ones: chained lags are composed from the window's rows
        largest_lag = max(max(lags), max(list(module.planner.lags)))
        if history < max(2, largest_lag):
            raise ValueError(f"history must be >= 2 and >= the planner's largest lag {largest_lag}, got {history}")
        self.module = module
        self.history = history
        self._lags = lags
        # lag 1 alone is estimated against keyframes when the estimator says so (stn_stab.motion.keyframes)
        self._interval = module.estimator.keyframe_interval if lags == [1] else 1
        self._max_lag = max(max(lags), self._interval)
        self._key_homo_prev = torch.eye(3, dtype=torch.float64)   # the previous frame's motion to its keyframe
        self._prepared: List[Tensor] = []     # network inputs of frames t - max_lag .. t - 1
        self._motion: List[Tensor] = []       # past_homo_cur rows (L, 3, 3) of the window's frames
        self._valid: List[Tensor] = []        # validity rows (L,)
        self._size: Optional[Tuple[int, int]] = None
        self.num_frames = 0
        self.num_replaced = 0

    def reset(self) -> None:
        """Forget the stream: the next pushed frame starts a new one (and may have a new size)."""
        self._prepared = []
        self._motion = []
        self._valid = []
        self._size = None
        self.num_frames = 0
        self.num_replaced = 0

    def buffer_lengths(self) -> Tuple[int, int]:
        """``(network inputs kept, motion rows kept)``: at most ``(max(max(lags), keyframe interval), history)``."""
        return len(self._prepared), len(self._motion)

    def _check_frame(self, frame: Tensor) -> None:
        if not isinstance(frame, Tensor):
            raise TypeError(f"frame must be a torch.Tensor, got {type(frame).__name__}")
        if not frame.is_floating_point():
            raise TypeError(f"frame must be a float tensor in [0, 1], got {frame.dtype}")
        if frame.dim() != 3 or frame.shape[0] not in (1, 3):
            raise ValueError(f"frame must have shape (C, H, W) with C in (1, 3), got {tuple(frame.shape)}")
        size = (int(frame.shape[-2]), int(frame.shape[-1]))
        if size[0] < 16 or size[1] < 16:
            raise ValueError(f"frame too small for the network: {size[1]}x{size[0]} (min 16x16)")
        if self._size is not None and size != self._size:
            raise ValueError(f"frame size changed from {self._size} to {size}; call reset() for a new stream")

    def _keyframe_row(self, prepared: Tensor, height: int, width: int, like: Tensor) -> Tuple[Tensor, Tensor]:
        # lag-1 motion estimated against the keyframe, as MotionEstimator.lagged does offline
        estimator: MotionEstimator = self.module.estimator
        eye = torch.eye(3, dtype=torch.float64, device=like.device)
        if not self._prepared:
            self._key_homo_prev = eye
            return eye.to(like.dtype).unsqueeze(0), torch.zeros(1, dtype=torch.bool, device=like.device)
        lag = keyframe_lag(self.num_frames, self._interval)
        homo = estimator.to_pixels(estimator.estimate_pairs(self._prepared[-lag], prepared), height, width)
        previous = eye if lag == 1 else self._key_homo_prev
        if bool(usable_homographies(homo)[0]):
            key_homo_cur = homo[0].double()
        else:  # no motion from the previous frame, as estimate_stream does
            self.num_replaced += 1
            key_homo_cur = previous
        self._key_homo_prev = key_homo_cur
        row = torch.linalg.solve(previous, key_homo_cur)
        row = (row / row[2, 2]).to(like.dtype)
        return row.unsqueeze(0), torch.ones(1, dtype=torch.bool, device=like.device)

    def _motion_row(self, prepared: Tensor, height: int, width: int, like: Tensor) -> Tuple[Tensor, Tensor]:
        if self._interval > 1:
            return self._keyframe_row(prepared, height, width, like)
        estimator: MotionEstimator = self.module.estimator
        eye = torch.eye(3, dtype=like.dtype, device=like.device)
        row = eye.expand(len(self._lags), 3, 3).clone()
        valid = torch.zeros(len(self._lags), dtype=torch.bool, device=like.device)
        slots = [k for k, lag in enumerate(self._lags) if lag <= len(self._prepared)]
        if slots:
            refs = torch.cat([self._prepared[-self._lags[k]] for k in slots], dim=0)
            curs = prepared.expand(len(slots), -1, -1, -1)
            homo = estimator.to_pixels(estimator.estimate_pairs(refs, curs), height, width)
            homo, bad = sanitize_homographies(homo)
            self.num_replaced += bad
            index = torch.tensor(slots, dtype=torch.long, device=like.device)
            row[index] = homo.to(like.dtype)
            valid[index] = True
        return row, valid

    @torch.no_grad()
    def push(self, frame: Tensor) -> Tensor:
        """Stabilise the next frame ``(C, H, W)`` (float in [0, 1]) of the stream.

        Returns:
            The stabilised, border-cropped frame ``(C, H', W')``, ``(H', W') = module.output_size(H, W)``.
        """
        self._check_frame(frame)
        height, width = int(frame.shape[-2]), int(frame.shape[-1])
        self._size = (height, width)
        prepared = self.module.estimator.prepare(frame[None])
        row, valid = self._motion_row(prepared, height, width, frame)
        self._prepared.append(prepared)
        self._motion.append(row)
        self._valid.append(valid)
        # bounded state: only what the lags and the planning window need
        del self._prepared[:-self._max_lag]
        del self._motion[:-self.history]
        del self._valid[:-self.history]
        self.num_frames += 1
        corrections = self.module.plan(torch.stack(self._motion), torch.stack(self._valid), height, width)
        return self.module.render(frame[None], corrections[-1:].to(frame.dtype))[0]

    def forward(self, frame: Tensor) -> Tensor:
        """Same as :meth:`push`."""
        return self.push(frame)


def build_online(method: str = "translation-ewma", filter_name: Optional[str] = None,
                 level: Optional[float] = None, fps: float = 30.0,
                 estimator: Optional[MotionEstimator] = None, crop_ratio: float = 0.1, history: int = 64,
                 window: int = 20, damping: float = 0.9) -> OnlineStabilizer:
    """A named system (:data:`stn_stab.systems.METHODS`) set up for live use.

    Args:
        method: any method of :func:`~stn_stab.systems.build_stabilizer`; the Ch. 5/6 lag averages and the
            MVI are causal as they are.
        filter_name: path filter of the ``*-filter`` methods, one of :data:`CAUSAL_FILTERS` (default
            ``"kalman"``); ``"butterworth"`` is built causal (``zero_phase=False``), not zero-phase, and
            the path is not detrended.
        level: the filter's thesis level (default: Tables 7.2 / 7.3 as offline).
        fps: the stream's frame rate (the Butterworth cut-off depends on it).
        estimator: motion estimator; default the shipped pretrained one.
        crop_ratio: border crop.
        history: planning window in frames (see :class:`OnlineStabilizer`).
        window: n of the Ch. 5 / 6 systems.
        damping: k of the MVI system.

    Raises:
        ValueError: an unknown method, or a filter that needs future frames (Gaussian, FFT).
    """
    if method.endswith("-filter"):
        name = filter_name or "kalman"
        if name not in CAUSAL_FILTERS:
            raise ValueError(f"filter {name!r} needs future frames; for live use choose one of "
                             f"{', '.join(CAUSAL_FILTERS)}")
        lvl = float(level) if level is not None else default_level(method, name)
        module = build_stabilizer(method, name, lvl, fps, estimator, crop_ratio)
        smoother = module.planner.smoother
        if name == "butterworth":
            smoother = Butterworth(order=2, cutoff=lvl, fps=fps, zero_phase=False)
        module.planner = PathSmoothingPlanner(smoother, module.planner.model, detrend=False)
    else:
        module = build_stabilizer(method, filter_name, level, fps, estimator, crop_ratio, window, damping)
    return OnlineStabilizer(module, history)
