"""Averages against the previous n frames (thesis Ch. 5 moving average, Ch. 6 EWMA)."""

from typing import List

import torch
from torch import Tensor, nn


def lag_weights(lags: int, weighting: str, dtype: torch.dtype, device: torch.device) -> Tensor:
    """Weights ``(lags,)`` over lags 1..n: equal (``"mean"``) or exponentially decaying (``"ewma"``, span n)."""
    if weighting == "mean":
        return torch.ones(lags, dtype=dtype, device=device)
    alpha = 2.0 / (lags + 1.0)
    return (1.0 - alpha) ** torch.arange(lags, dtype=dtype, device=device)


def weighted_lag_mean(values: Tensor, valid: Tensor, weights: Tensor) -> Tensor:
    """Weighted mean over the lag axis of ``values`` ``(T, L, ...)``, counting only ``valid`` ``(T, L)`` lags.

    Rows without any valid lag (the first frame) get zeros.
    """
    w = weights[None, :] * valid.to(values.dtype)
    total = w.sum(dim=1, keepdim=True).clamp_min(1e-12)
    w = w / total
    shape = [w.shape[0], w.shape[1]] + [1] * (values.dim() - 2)
    return (values * w.reshape(shape)).sum(dim=1)


class LagAveragePlanner(nn.Module):
    """Correct each frame towards the (weighted) mean of its motions to the previous n frames.

    Thesis Ch. 5 (``weighting="mean"``, homography model) and Ch. 6 (``weighting="ewma"``, translation
    model): the current frame is compared with each of the previous ``window`` frames; output i warps it by
    the average of those motions, output ii (``dual=True``) by the mean of the averages over ``window`` and
    ``window // 2`` lags. The averages are taken over the thesis's 8 homography parameters (``h33 = 1``),
    or over the translations.

    Args:
        window: n, the number of previous frames (thesis: 20).
        weighting: ``"mean"`` (moving average) or ``"ewma"`` (exponential weights, span n).
        dual: output ii instead of output i.
        model: ``"homography"`` or ``"translation"``.
    """

    lags: List[int]
    window: int
    weighting: str
    dual: bool
    model: str

    def __init__(self, window: int = 20, weighting: str = "mean", dual: bool = False,
                 model: str = "homography") -> None:
        super().__init__()
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        if weighting not in ("mean", "ewma"):
            raise ValueError(f"weighting must be 'mean' or 'ewma', got {weighting!r}")
        if model not in ("homography", "translation"):
            raise ValueError(f"model must be 'homography' or 'translation', got {model!r}")
        self.window = window
        self.weighting = weighting
        self.dual = dual
        self.model = model
        self.lags = list(range(1, window + 1))

    def _average(self, values: Tensor, valid: Tensor, lags: int) -> Tensor:
        weights = lag_weights(lags, self.weighting, values.dtype, values.device)
        return weighted_lag_mean(values[:, :lags], valid[:, :lags], weights)

    def forward(self, past_homo_cur: Tensor, valid: Tensor, height: int, width: int) -> Tensor:
        """Corrections ``stable_homo_cur`` ``(T, 3, 3)`` from ``past_homo_cur`` ``(T, n, 3, 3)`` and ``valid``."""
        h = past_homo_cur / past_homo_cur[:, :, 2:3, 2:3]
        if self.model == "translation":
            cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
            centre = torch.tensor([cx, cy, 1.0], dtype=h.dtype, device=h.device)
            mapped = h @ centre
            values = mapped[..., :2] / mapped[..., 2:3] - centre[:2]           # (T, L, 2)
        else:
            values = h.reshape(h.shape[0], h.shape[1], 9)
        mean = self._average(values, valid, self.window)
        if self.dual:
            mean = 0.5 * (mean + self._average(values, valid, max(self.window // 2, 1)))
        eye = torch.eye(3, dtype=h.dtype, device=h.device)
        has_past = valid.any(dim=1)
        if self.model == "translation":
            out = eye.repeat(h.shape[0], 1, 1)
            out[:, 0, 2] = mean[:, 0]
            out[:, 1, 2] = mean[:, 1]
        else:
            out = mean.reshape(-1, 3, 3)
        return torch.where(has_past[:, None, None], out, eye.expand_as(out))
