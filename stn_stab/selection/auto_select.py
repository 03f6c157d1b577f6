r"""Choose the filter and level per video without ground truth, from the estimated camera path alone.

The thesis (Sec. 7.2) picks the filter-level by Stab (Eq. 7.1), which needs the ground truth for D_f, and
leaves a per-video automatic choice to future work. This module predicts Stab without ground truth:

* **D_f from the path's spectrum.** The raw path (detrended by its end-point line, so that its periodogram sees
  no jump at the ends; the planner itself now detrends by the least-squares line) is
  ``x = x_int + x_jit``: intended motion plus jitter. Jitter is taken as white with a floor ``S_jit`` measured in
  the band above ``jitter_hz`` (2 Hz: hand-held jitter is 2-10 Hz, intended camera motion below 1 Hz; see
  :mod:`stn_stab.smoothing.units`) as the median periodogram bin divided by ``ln 2`` (the median of an exponential
  variable is ``ln 2`` times its mean); the intended motion is what is left below the band,
  ``S_int = max(P_x - S_jit, 0)``. A linear filter with frequency response ``H`` (measured from its impulse response,
  so every registered filter works, causal ones with their lag) leaves the error
  ``E|s - x_int|^2 = sum_k w_k (|1 - H_k|^2 S_int,k + |H_k|^2 S_jit)`` (one-sided Parseval weights ``w_k``). The
  error of each parameter is turned into mean x / y pixel displacements over the frame (translation: x, y; the 8
  homography parameters: their lever arms over a uniform frame) and, as for Gaussian errors, ``E|e| =
  sqrt(2 / pi) * rms``, divided by the width / height: a predicted ``D_f(x)``, ``D_f(y)``.
* **En_low** of the planned output path needs no ground truth: it is computed exactly as in the sweep.
* **No black borders:** a candidate whose corrections pull the output window out of the frame
  (:func:`~stn_stab.selection.border.border_excess` > ``border_tolerance_px``) is only chosen when every
  candidate does, and then the one with the smallest excess.

The choice is the feasible candidate with the lowest predicted ``Stab = D_f(x) + D_f(y) + alpha / En_low``.
"""

import math
from typing import List, NamedTuple, Optional, Sequence, Tuple

import torch
from torch import Tensor, nn

from stn_stab.planning.camera_path import accumulate_path, path_from_homographies
from stn_stab.planning.path_smoothing import PathSmoothingPlanner, end_pad_frames, end_point_trend
from stn_stab.selection.border import border_excess
from stn_stab.selection.candidates import Candidate, path_model, table_7_1_candidates
from stn_stab.selection.output_path import output_path, path_en_low
from stn_stab.smoothing import build_smoother

DEFAULT_JITTER_HZ: float = 2.0
#: default ``alpha`` of Eq. 7.1 (see :func:`stn_stab.selection.ranking.stab_score`)
DEFAULT_ALPHA: float = 0.01


class NoReferenceScore(NamedTuple):
    """The ground-truth-free prediction for one candidate (:func:`score_without_ground_truth`).

    Attributes:
        filter_name: Table 7.1 filter.
        level: its level.
        predicted_dx: predicted D_f(x) (fraction of the width).
        predicted_dy: predicted D_f(y) (fraction of the height).
        en_low: En_low of the planned output path (as in the sweep).
        border_px: largest black-border excess of the plan, pixels.
        noise_gain: ``sum_k w_k |H_k|^2 / T``: the fraction of white jitter power the filter lets through
            (lower = stronger smoothing).
        score: predicted Stab (lower is better).
        feasible: ``border_px <= border_tolerance_px``.
    """

    filter_name: str
    level: float
    predicted_dx: float
    predicted_dy: float
    en_low: float
    border_px: float
    noise_gain: float
    score: float
    feasible: bool


def _one_sided_weights(num_frames: int, dtype: torch.dtype) -> Tensor:
    num_bins = num_frames // 2 + 1
    weights = torch.full((num_bins,), 2.0, dtype=dtype)
    weights[0] = 1.0
    if num_frames % 2 == 0:
        weights[-1] = 1.0  # the Nyquist bin has no mirror
    return weights


def frequency_response(smoother: nn.Module, num_frames: int) -> Tensor:
    """Complex frequency response ``(T // 2 + 1,)`` of a path filter at the ``rfft`` frequencies of ``T`` frames.

    Measured from the response to a unit impulse in the middle of a ``T``-frame path (so the filter's own padding
    and, for causal filters, its lag are included), phase-referenced to the impulse's position.
    """
    middle = num_frames // 2
    impulse = torch.zeros(1, num_frames, 1, dtype=torch.float64)
    impulse[0, middle, 0] = 1.0
    with torch.no_grad():
        response = smoother(impulse)[0, :, 0]
    spectrum = torch.fft.rfft(response)
    k = torch.arange(spectrum.shape[0], dtype=torch.float64)
    return spectrum * torch.exp(1j * 2.0 * math.pi * k * middle / num_frames)


def jitter_spectra(path: Tensor, fps: float, jitter_hz: float = DEFAULT_JITTER_HZ) -> Tuple[Tensor, Tensor]:
    """Split the periodogram of a detrended path ``(T, P)`` into intended motion and a white jitter floor.

    Returns:
        ``(s_int, s_jit)``: ``(T // 2 + 1, P)`` intended-motion power per ``rfft`` bin (``norm="forward"``), zero in
        the jitter band, and the ``(P,)`` white jitter power per bin.
    """
    num_frames = path.shape[0]
    spectrum = torch.fft.rfft(path, dim=0, norm="forward")
    power = spectrum.real ** 2 + spectrum.imag ** 2
    freqs = torch.fft.rfftfreq(num_frames, d=1.0 / fps, dtype=path.dtype)
    band = freqs >= jitter_hz
    if int(band.sum()) < 2:  # slow frame rates: the top quarter of the bins
        band = torch.arange(freqs.shape[0]) >= max(1, (3 * freqs.shape[0]) // 4)
    s_jit = power[band].median(dim=0).values / math.log(2.0)
    s_int = torch.clamp(power - s_jit, min=0.0)
    s_int[band] = 0.0
    return s_int, s_jit


def _pixel_levers(model: str, height: int, width: int) -> Tuple[Tensor, Tensor]:
    """Per path parameter, the mean squared x / y pixel displacement over the frame per unit squared error."""
    if model == "translation":
        return torch.tensor([1.0, 0.0], dtype=torch.float64), torch.tensor([0.0, 1.0], dtype=torch.float64)
    # normalised coordinates u, v uniform in [-1, 1]: E[u^2] = 1/3, E[u^4] = 1/5, E[u^2 v^2] = 1/9;
    # x_px = cx (u + h11' u + h12 v + h13 - u (h31 u + h32 v)) to first order, likewise y
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    lever_x = torch.tensor([1 / 3, 1 / 3, 1.0, 0.0, 0.0, 0.0, 1 / 5, 1 / 9], dtype=torch.float64) * cx * cx
    lever_y = torch.tensor([0.0, 0.0, 0.0, 1 / 3, 1 / 3, 1.0, 1 / 9, 1 / 5], dtype=torch.float64) * cy * cy
    return lever_x, lever_y


def _check_motion(prev_homo_cur: Tensor) -> None:
    if not isinstance(prev_homo_cur, Tensor):
        raise TypeError(f"prev_homo_cur must be a torch.Tensor, got {type(prev_homo_cur).__name__}")
    if not prev_homo_cur.is_floating_point():
        raise TypeError(f"prev_homo_cur must be a floating-point tensor, got {prev_homo_cur.dtype}")
    if prev_homo_cur.dim() != 3 or prev_homo_cur.shape[-2:] != (3, 3) or prev_homo_cur.shape[0] < 2:
        raise ValueError(f"prev_homo_cur must be (T - 1, 3, 3) with T >= 3, got {list(prev_homo_cur.shape)}")
    if not bool(torch.isfinite(prev_homo_cur).all()):
        raise ValueError("prev_homo_cur has non-finite entries")


def score_without_ground_truth(prev_homo_cur: Tensor, system: str, height: int, width: int, fps: float = 30.0,
                               crop_ratio: float = 0.1, candidates: Optional[Sequence[Candidate]] = None,
                               alpha: float = DEFAULT_ALPHA, jitter_hz: float = DEFAULT_JITTER_HZ,
                               border_tolerance_px: float = 0.5) -> List[NoReferenceScore]:
    """Predict each candidate's Stab from the estimated motion alone (module docstring).

    Args:
        prev_homo_cur: ``(T - 1, 3, 3)`` estimated pixel motion, element ``t`` maps frame ``t + 1`` to frame ``t``.
        system: ``"translation-filter"`` or ``"homography-filter"``.
        height: frame height in pixels.
        width: frame width in pixels.
        fps: frame rate.
        crop_ratio: the stabiliser's border crop (the margin the corrections may use).
        candidates: filter-levels; default Table 7.1's 20.
        alpha: ``alpha`` of Eq. 7.1.
        jitter_hz: lower edge of the band where the path is taken to hold jitter only.
        border_tolerance_px: border excess still counted as no border.

    Returns:
        One :class:`NoReferenceScore` per candidate, in the candidates' order.

    Raises:
        TypeError: ``prev_homo_cur`` is not a float tensor.
        ValueError: bad shape or values, an unknown system.
    """
    _check_motion(prev_homo_cur)
    model = path_model(system)
    if candidates is None:
        candidates = table_7_1_candidates()
    prev = prev_homo_cur.detach().double().cpu()
    num_frames = prev.shape[0] + 1
    path = path_from_homographies(accumulate_path(prev), model, height, width)
    s_int, s_jit = jitter_spectra(path - end_point_trend(path), fps, jitter_hz)
    weights = _one_sided_weights(num_frames, torch.float64)
    lever_x, lever_y = _pixel_levers(model, height, width)
    eye = torch.eye(3, dtype=torch.float64)
    past_homo_cur = torch.cat([eye[None], prev], dim=0)[:, None]
    valid = torch.ones(num_frames, 1, dtype=torch.bool)
    valid[0] = False
    out: List[NoReferenceScore] = []
    for cand in candidates:
        smoother = build_smoother(cand.filter_name, cand.level, fps)
        response = frequency_response(smoother, num_frames)
        kept = (response.real ** 2 + response.imag ** 2)[:, None]
        missed = ((1.0 - response.real) ** 2 + response.imag ** 2)[:, None]
        mse = (weights[:, None] * (missed * s_int + kept * s_jit[None])).sum(dim=0)   # (P,)
        gauss_mean_abs = math.sqrt(2.0 / math.pi)
        dx = gauss_mean_abs * math.sqrt(float((lever_x * mse).sum())) / width
        dy = gauss_mean_abs * math.sqrt(float((lever_y * mse).sum())) / height
        with torch.no_grad():
            planner = PathSmoothingPlanner(smoother, model, end_pad=end_pad_frames(fps))
            corrections = planner(past_homo_cur, valid, height, width)
        en_low = path_en_low(output_path(prev, corrections, model, height, width))
        border = float(border_excess(corrections, height, width, crop_ratio).max())
        score = dx + dy + alpha / en_low
        out.append(NoReferenceScore(cand.filter_name, float(cand.level), dx, dy, en_low, border,
                                    float((weights * kept[:, 0]).sum()) / num_frames, score,
                                    border <= border_tolerance_px))
    return out


def pick_from_scores(scores: Sequence[NoReferenceScore]) -> NoReferenceScore:
    """The lowest predicted Stab among the feasible scores, else the smallest border excess (first on ties)."""
    if len(scores) == 0:
        raise ValueError("no candidates to choose from")
    feasible = [s for s in scores if s.feasible]
    if feasible:
        return min(feasible, key=lambda s: s.score)
    return min(scores, key=lambda s: (s.border_px, s.score))


def choose_filter(prev_homo_cur: Tensor, system: str, height: int, width: int, fps: float = 30.0,
                  crop_ratio: float = 0.1, candidates: Optional[Sequence[Candidate]] = None,
                  alpha: float = DEFAULT_ALPHA, jitter_hz: float = DEFAULT_JITTER_HZ) -> Candidate:
    """Choose the Table 7.1 filter-level for one video from its estimated motion, without ground truth.

    Args: as :func:`score_without_ground_truth`.

    Returns:
        The chosen :class:`~stn_stab.selection.candidates.Candidate` ``(filter_name, level)``; deterministic.

    Example:
        >>> prev_homo_cur = torch.eye(3, dtype=torch.float64).repeat(29, 1, 1)
        >>> choose_filter(prev_homo_cur, "translation-filter", 72, 96).filter_name in ("butterworth", "gaussian",
        ...                                                                          "kalman", "fft")
        True
    """
    best = pick_from_scores(score_without_ground_truth(prev_homo_cur, system, height, width, fps, crop_ratio,
                                                       candidates, alpha, jitter_hz))
    return Candidate(best.filter_name, best.level)


class FilterSelector(nn.Module):
    """Stores the settings of :func:`choose_filter`; ``forward(prev_homo_cur, height, width)`` delegates to it.

    Args:
        system: ``"translation-filter"`` or ``"homography-filter"``.
        fps: frame rate.
        crop_ratio: the stabiliser's border crop.
        alpha: ``alpha`` of Eq. 7.1.
        jitter_hz: lower edge of the jitter band.
    """

    def __init__(self, system: str = "translation-filter", fps: float = 30.0, crop_ratio: float = 0.1,
                 alpha: float = DEFAULT_ALPHA, jitter_hz: float = DEFAULT_JITTER_HZ) -> None:
        super().__init__()
        path_model(system)
        self.system = system
        self.fps = float(fps)
        self.crop_ratio = float(crop_ratio)
        self.alpha = float(alpha)
        self.jitter_hz = float(jitter_hz)

    def forward(self, prev_homo_cur: Tensor, height: int, width: int) -> Candidate:
        return choose_filter(prev_homo_cur, self.system, height, width, self.fps, self.crop_ratio,
                             alpha=self.alpha, jitter_hz=self.jitter_hz)
