"""Frame-position smoothing (thesis Eq. 2.1, Ch. 7): low-pass the accumulated path, correct the difference."""

import math
from typing import List, Optional, Tuple

import torch
from torch import Tensor, nn

from stn_stab.planning.camera_path import (
    PATH_MODELS,
    accumulate_path,
    homographies_from_path,
    path_from_homographies,
)
from stn_stab.planning.still_camera import is_still_camera

#: ``still_camera`` values of :class:`PathSmoothingPlanner`
STILL_CAMERA_MODES: List[str] = ["off", "auto", "on"]
#: frames the detrended path is extended by at both ends before filtering (:func:`smooth_detrended`)
DEFAULT_END_PAD = 60
END_PAD_SECONDS = 2.0


def end_pad_frames(fps: float) -> int:
    """The extension for a video at ``fps``: :data:`END_PAD_SECONDS` of frames (the filters' cut-offs are in Hz,
    so their transients last a number of seconds), at least 1."""
    return max(1, round(END_PAD_SECONDS * fps))


def corrections_from_paths(path: Tensor, smooth_path: Tensor, model: str, height: int, width: int) -> Tensor:
    """Corrections ``stable_homo_cur`` ``(T, 3, 3)`` that move each frame from ``path`` onto ``smooth_path``.

    Args:
        path: ``(T, P)`` the actual camera trajectory ``X_act`` (:func:`path_from_homographies`).
        smooth_path: ``(T, P)`` the low-passed trajectory ``X_lpf``.
        model: the trajectories' parameterisation.
        height: frame height in pixels.
        width: frame width in pixels.

    Returns:
        Pixel homographies mapping frame ``t`` to output frame ``t``, ``h33 = 1``. Both paths go through
        the same model, so equal paths give the identity and the translation model gives pure translations
        by ``path - smooth_path`` (what the whole-pixel synthesis needs).
    """
    first_homo_cur = homographies_from_path(path, model, height, width)
    first_homo_stable = homographies_from_path(smooth_path, model, height, width)
    # the virtual stable camera at t sees frame t through X_lpf^-1 X_act (Eq. 2.1's V_cor as a warp)
    stable_homo_cur = torch.linalg.solve(first_homo_stable, first_homo_cur)
    return stable_homo_cur / stable_homo_cur[:, 2:3, 2:3]


def crop_corners(height: int, width: int, crop_ratio: float, like: Tensor) -> Tensor:
    """``(4, 3)`` homogeneous output-frame pixel centres of the corners of the border crop's window
    (:func:`stn_stab.synthesis.crop.crop_box`'s window: ``floor(ratio / 2 * size)`` per side, even sizes)."""
    margin_y = int(math.floor(crop_ratio * height / 2.0 + 1e-9))
    margin_x = int(math.floor(crop_ratio * width / 2.0 + 1e-9))
    out_h = height - 2 * margin_y
    out_w = width - 2 * margin_x
    out_h -= out_h % 2
    out_w -= out_w % 2
    x0, y0 = float(margin_x), float(margin_y)
    x1, y1 = float(margin_x + out_w - 1), float(margin_y + out_h - 1)
    return torch.tensor([[x0, y0, 1.0], [x1, y0, 1.0], [x1, y1, 1.0], [x0, y1, 1.0]], dtype=like.dtype,
                        device=like.device)


def crop_inside(stable_homo_cur: Tensor, height: int, width: int, crop_ratio: float) -> Tensor:
    """``(T,)`` bool: whether each correction keeps the crop window inside the moved frame (no black border).

    The window's corners, mapped back into the input frame by ``stable_homo_cur^-1``, must lie within the pixel
    centres ``[0, W - 1] x [0, H - 1]`` (up to 1e-6 px); window and frame are convex, so then every output pixel
    samples inside the frame. For the whole-pixel synthesis it is safe but conservative: the margins are whole
    pixels, so a shift within them still is after rounding, and one up to half a pixel beyond them may be too.
    """
    corners = crop_corners(height, width, crop_ratio, stable_homo_cur)
    source = torch.linalg.solve(stable_homo_cur, corners.t().unsqueeze(0).expand(stable_homo_cur.shape[0], 3, 4))
    w = source[:, 2]
    x, y = source[:, 0] / w, source[:, 1] / w
    tol = 1e-6
    inside = (w > 0) & (x >= -tol) & (x <= width - 1 + tol) & (y >= -tol) & (y <= height - 1 + tol)
    return inside.all(dim=1)


def smallest_inside_crop(stable_homo_cur: Tensor, height: int, width: int, max_ratio: float = 0.2,
                         iterations: int = 30) -> Tuple[float, int]:
    """The smallest crop ratio whose window stays inside every corrected frame (as vid.stab's ``optzoom``).

    Bisection over the ratio with :func:`crop_inside` (a larger ratio crops a window inside a smaller one, so the
    test is monotone), to within ``max_ratio / 2^iterations``.

    Args:
        stable_homo_cur: ``(T, 3, 3)`` corrections.
        height: frame height in pixels.
        width: frame width in pixels.
        max_ratio: the largest crop allowed, in ``[0, 1)``.

    Returns:
        ``(ratio, frames)``: the ratio (``max_ratio`` when even that is not enough), and how many frames still
        show a border at it (0 unless ``max_ratio`` was not enough).
    """
    if not 0.0 <= max_ratio < 1.0:
        raise ValueError(f"max_ratio must be in [0, 1), got {max_ratio}")
    outside = int((~crop_inside(stable_homo_cur, height, width, max_ratio)).sum())
    if outside > 0:
        return max_ratio, outside
    if bool(crop_inside(stable_homo_cur, height, width, 0.0).all()):
        return 0.0, 0
    low, high = 0.0, max_ratio
    for _ in range(iterations):
        mid = 0.5 * (low + high)
        if bool(crop_inside(stable_homo_cur, height, width, mid).all()):
            high = mid
        else:
            low = mid
    return high, 0


def keep_inside_crop(path: Tensor, smooth_path: Tensor, model: str, height: int, width: int, crop_ratio: float,
                     iterations: int = 24) -> Tuple[Tensor, Tensor]:
    """Move each frame's target back toward the camera until the crop window lies inside the moved frame.

    Frame ``t``'s target becomes ``path + k_t (smooth_path - path)`` with the largest ``k_t`` in ``[0, 1]`` (by
    bisection, ``iterations`` halvings) whose correction passes :func:`crop_inside`; ``k_t = 1`` (unchanged)
    where the smoothed target already does, and ``k_t = 0`` (no correction) always does. Frames whose target
    moved keep some shake, but show no black border.

    Returns:
        The clamped target ``(T, P)`` and ``(T,)`` bool: which frames needed it.
    """
    corrections = corrections_from_paths(path, smooth_path, model, height, width)
    ok = crop_inside(corrections, height, width, crop_ratio)
    # eager and TorchScript: bisect only the frames that need it (usually none); torch.export cannot branch on
    # data or index by it, so there every frame is bisected (the same result)
    subset = True
    if not torch.jit.is_scripting():
        if torch.compiler.is_exporting():
            subset = False
    if subset:
        if bool(ok.all()):
            return smooth_path, ~ok
        index = torch.nonzero(~ok).flatten()
        low = _largest_inside_factor(path[index], smooth_path[index], model, height, width, crop_ratio, iterations)
        kept = smooth_path.clone()
        kept[index] = path[index] + low[:, None] * (smooth_path[index] - path[index])
        return kept, ~ok
    low = _largest_inside_factor(path, smooth_path, model, height, width, crop_ratio, iterations)
    # frames that fit keep their target bit for bit
    return torch.where(ok[:, None], smooth_path, path + low[:, None] * (smooth_path - path)), ~ok


def _largest_inside_factor(path: Tensor, smooth_path: Tensor, model: str, height: int, width: int,
                           crop_ratio: float, iterations: int) -> Tensor:
    """``(T,)`` the largest ``k`` in ``[0, 1]`` found by bisection whose target ``path + k (smooth - path)`` keeps the
    crop inside (``k = 0``, no correction, always does)."""
    low = torch.zeros_like(path[:, 0])
    high = torch.ones_like(path[:, 0])
    for _ in range(iterations):
        mid = 0.5 * (low + high)
        target = path + mid[:, None] * (smooth_path - path)
        fits = crop_inside(corrections_from_paths(path, target, model, height, width), height, width, crop_ratio)
        low = torch.where(fits, mid, low)
        high = torch.where(fits, high, mid)
    return low


def end_point_trend(path: Tensor) -> Tensor:
    """The straight line ``(T, P)`` through the first and last samples of ``path`` ``(T, P)``."""
    num = path.shape[0]
    if num < 2:
        return torch.zeros_like(path)
    ramp = torch.linspace(0.0, 1.0, num, dtype=path.dtype, device=path.device)[:, None]
    return path[:1] + ramp * (path[-1:] - path[:1])


def least_squares_trend(path: Tensor) -> Tensor:
    """The least-squares straight line ``(T, P)`` through ``path`` ``(T, P)``, per parameter, over the frame index.

    Unlike :func:`end_point_trend` it does not pass through the shaky first and last frames: it averages
    the whole path. A path of one frame is its own trend.
    """
    num = path.shape[0]
    if num < 2:
        return path.clone()
    t = torch.arange(num, dtype=path.dtype, device=path.device)[:, None]
    t_centred = t - t.mean()
    mean = path.mean(dim=0, keepdim=True)
    slope = (t_centred * (path - mean)).sum(dim=0, keepdim=True) / (t_centred * t_centred).sum()
    return mean + slope * t_centred


def smooth_detrended(path: Tensor, smoother: nn.Module, end_pad: int) -> Tensor:
    """``X_lpf`` ``(T, P)``: ``path`` ``(T, P)`` minus its least-squares line, extended by ``end_pad`` zeros at
    both ends, filtered by ``smoother``, cut back to ``T`` frames, plus the line.

    Why: a filter has to assume something beyond the clip's ends. The filters' own padding (odd extension for
    Butterworth, reflection for Gaussian) makes the smoothed path pass through, or near, the first and last
    frames' *shaky* positions, so the shake of the frames near both ends stays (about a second's worth at
    Table 7.1's levels). Here the path is assumed to go on along its straight line: a pan stays a pan and a
    still camera stays still up to the ends. On the 5-clip dataset it raised SSIM on every clip, against both
    the line through the end points and the filters' own padding (docs/benchmarks.md, "Dataset evaluation").
    """
    trend = least_squares_trend(path)
    residual = path - trend
    pad = torch.zeros(end_pad, path.shape[1], dtype=path.dtype, device=path.device)
    smooth = smoother(torch.cat([pad, residual, pad], dim=0).unsqueeze(0)).squeeze(0)
    return smooth[end_pad:end_pad + path.shape[0]] + trend


def _check_still_camera(still_camera: str, detrend: bool) -> None:
    if still_camera not in STILL_CAMERA_MODES:
        raise ValueError(f"still_camera must be one of {STILL_CAMERA_MODES}, got {still_camera!r}")
    if still_camera != "off" and not detrend:
        raise ValueError("still_camera needs the whole path (offline): use detrend=True, or still_camera='off'")


def plan_path_smoothing(prev_homo_cur: Tensor, smoother: nn.Module, model: str, height: int,
                        width: int, detrend: bool = True, end_pad: int = DEFAULT_END_PAD,
                        still_camera: str = "off", crop_ratio: Optional[float] = None) -> Tensor:
    """Corrections ``stable_homo_cur`` ``(T, 3, 3)`` from frame-to-frame motion ``(T - 1, 3, 3)``.

    With ``detrend`` the path's least-squares line is taken out before filtering, the rest is extended by
    ``end_pad`` zeros at both ends, and the line is put back after (:func:`smooth_detrended`), so that the
    ends follow the path's line instead of the shaky end frames, and a pan stays a pan up to the clip's ends;
    the filters are linear, so nothing else changes. Without it the path is filtered as it is (causal use).
    ``still_camera`` and ``crop_ratio`` are :class:`PathSmoothingPlanner`'s.

    Eager-mode convenience (TorchScript can't take a module argument): :class:`PathSmoothingPlanner`
    runs the same steps.
    """
    _check_still_camera(still_camera, detrend)

    def smooth(path: Tensor) -> Tensor:
        return smooth_detrended(path, smoother, end_pad) if detrend else smoother(path.unsqueeze(0)).squeeze(0)

    first_homo_cur = accumulate_path(prev_homo_cur)
    path = path_from_homographies(first_homo_cur, model, height, width)                     # X_act
    lock = still_camera == "on" or (still_camera == "auto" and bool(is_still_camera(
        smooth(path_from_homographies(first_homo_cur, "similarity", height, width)), height, width)))
    smooth_path = path.mean(dim=0, keepdim=True).expand_as(path) if lock else smooth(path)   # X_lpf
    if crop_ratio is not None:
        smooth_path = keep_inside_crop(path, smooth_path, model, height, width, crop_ratio)[0]
    return corrections_from_paths(path, smooth_path, model, height, width)


class PathSmoothingPlanner(nn.Module):
    """Plan corrections by smoothing the accumulated camera path (frame-position smoothing, Eq. 2.1).

    The accumulated global motion ``X_act`` is parameterised by ``model`` (translation, similarity or the
    8 homography parameters), each parameter is low-passed by ``smoother`` (any ``(B, T, P)`` filter of
    :mod:`stn_stab.smoothing`) into ``X_lpf``, and each frame is warped from ``X_act`` onto ``X_lpf``.

    Args:
        smoother: the path filter.
        model: ``"translation"``, ``"similarity"`` or ``"homography"``.
        detrend: filter the path minus its least-squares line, extended by ``end_pad`` zeros at both ends
            (:func:`smooth_detrended`). Only for offline (non-causal) use: the line depends on the future.
        end_pad: frames of the extension (default 60: two seconds at 30 fps, longer than the filters'
            transients at Table 7.1's levels).
        still_camera: ``"off"``; ``"on"``: lock the view, i.e. every frame is moved onto the path's mean
            (a tripod); ``"auto"``: lock it when the smoothed path stays still
            (:func:`~stn_stab.planning.still_camera.is_still_camera`), else smooth. Offline only, as ``detrend``.
        crop_ratio: the border crop of the output (as :class:`~stn_stab.stabilizer.StabilizerModule`'s); given,
            every frame whose correction would show a black border inside the crop window is moved back toward
            the camera path just enough (:func:`keep_inside_crop`); ``None``: corrections as filtered.

    Raises:
        ValueError: an unknown ``model`` or ``still_camera``, a bad ``end_pad``, or ``still_camera`` without
            ``detrend``.
    """

    lags: List[int]
    model: str
    detrend: bool
    end_pad: int
    still_camera: str
    crop_ratio: Optional[float]

    def __init__(self, smoother: nn.Module, model: str = "similarity", detrend: bool = True,
                 end_pad: int = DEFAULT_END_PAD, still_camera: str = "off",
                 crop_ratio: Optional[float] = None) -> None:
        super().__init__()
        if model not in PATH_MODELS:
            raise ValueError(f"model must be one of {PATH_MODELS}, got {model!r}")
        if isinstance(end_pad, bool) or not isinstance(end_pad, int) or end_pad < 0:
            raise ValueError(f"end_pad must be an int >= 0, got {end_pad!r}")
        _check_still_camera(still_camera, detrend)
        if crop_ratio is not None and not 0.0 <= crop_ratio < 1.0:
            raise ValueError(f"crop_ratio must be None or in [0, 1), got {crop_ratio}")
        self.crop_ratio = None if crop_ratio is None else float(crop_ratio)
        self.smoother = smoother
        self.model = model
        self.detrend = detrend
        self.end_pad = end_pad
        self.still_camera = still_camera
        self.lags = [1]

    def extra_repr(self) -> str:
        smoother = f"{type(self.smoother).__name__}({self.smoother.extra_repr()})"
        return f"{smoother}, model={self.model}, still_camera={self.still_camera}"

    def _smooth(self, path: Tensor) -> Tensor:
        """``X_lpf`` ``(T, P)`` of ``path`` ``(T, P)``: :func:`smooth_detrended`'s steps with ``detrend`` (TorchScript
        can't pass the smoother module to a function), else the filter alone."""
        if not self.detrend:
            return self.smoother(path.unsqueeze(0)).squeeze(0)
        trend = least_squares_trend(path)
        pad = torch.zeros(self.end_pad, path.shape[1], dtype=path.dtype, device=path.device)
        extended = torch.cat([pad, path - trend, pad], dim=0)
        return self.smoother(extended.unsqueeze(0)).squeeze(0)[self.end_pad:self.end_pad + path.shape[0]] + trend

    def _lock(self, first_homo_cur: Tensor, height: int, width: int) -> Tensor:
        # a 0-dim bool tensor, so that torch.export keeps the choice data-dependent
        if self.still_camera == "on":
            return torch.ones((), dtype=torch.bool, device=first_homo_cur.device)
        similarity = self._smooth(path_from_homographies(first_homo_cur, "similarity", height, width))
        return is_still_camera(similarity, height, width)

    @torch.jit.export
    def locks_view(self, past_homo_cur: Tensor, height: int, width: int) -> bool:
        """Whether :meth:`forward` locks the view for this motion (``still_camera`` on, or auto and still)."""
        if self.still_camera == "off":
            return False
        return bool(self._lock(accumulate_path(past_homo_cur[1:, 0]), height, width))

    def _targets(self, past_homo_cur: Tensor, height: int, width: int) -> Tuple[Tensor, Tensor]:
        """``(X_act, X_lpf)`` ``(T, P)``: the path and its target before the crop clamp (lock included)."""
        first_homo_cur = accumulate_path(past_homo_cur[1:, 0])
        path = path_from_homographies(first_homo_cur, self.model, height, width)
        smooth_path = self._smooth(path)
        if self.still_camera != "off":
            # one fixed view, the mean position, where the camera stood still
            locked = path.mean(dim=0, keepdim=True).expand_as(path)
            smooth_path = torch.where(self._lock(first_homo_cur, height, width), locked, smooth_path)
        return path, smooth_path

    @torch.jit.export
    def frames_kept_inside(self, past_homo_cur: Tensor, height: int, width: int) -> int:
        """How many frames :meth:`forward` pulls back inside the crop window (0 without ``crop_ratio``)."""
        crop_ratio = self.crop_ratio
        if crop_ratio is None:
            return 0
        path, smooth_path = self._targets(past_homo_cur, height, width)
        corrections = corrections_from_paths(path, smooth_path, self.model, height, width)
        return int((~crop_inside(corrections, height, width, crop_ratio)).sum())

    def forward(self, past_homo_cur: Tensor, valid: Tensor, height: int, width: int) -> Tensor:
        """Corrections ``stable_homo_cur`` ``(T, 3, 3)``.

        Args:
            past_homo_cur: ``(T, 1, 3, 3)`` motion to the previous frame (row 0 unused).
            valid: ``(T, 1)`` validity mask (unused: row 0 is the only invalid one).
            height: frame height in pixels.
            width: frame width in pixels.
        """
        path, smooth_path = self._targets(past_homo_cur, height, width)
        crop_ratio = self.crop_ratio
        if crop_ratio is not None:
            smooth_path = keep_inside_crop(path, smooth_path, self.model, height, width, crop_ratio)[0]
        return corrections_from_paths(path, smooth_path, self.model, height, width)
