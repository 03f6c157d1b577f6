"""Scalar Kalman filter (and Rauch-Tung-Striebel smoother) for camera trajectories (thesis Ch. 2.6.3, 7).

Every parameter of the trajectory is filtered independently with the random-walk model::

    x_t = x_{t-1} + w_t,   w_t ~ N(0, Q)      (process: the intended camera path)
    z_t = x_t + v_t,       v_t ~ N(0, R)      (measurement: the jittery path)

started at ``x_0 = z_0`` with variance ``P_0 = R``. The thesis' "prediction error covariance" levels
(Table 7.1: 1, 5, 10, 30, 50) are read as the smoothing ratio ``r = R / Q``; :class:`Kalman` uses ``R = 1``,
``Q = 1 / r``. The gain converges to ``K = (sqrt(1 + 4 r) - 1) / (2 r)`` (the root of ``r K^2 + K - 1 = 0``),
after which the filter is an EWMA with ``alpha = K`` and time constant ``-1 / ln(1 - K) ~ sqrt(r)`` frames:
1.0 frame for r = 1 up to 7.1 frames for r = 50.

The variances and gains do not depend on the data, so they are computed once in float64; the filter runs
as a time loop only while the gain is still changing (a few dozen frames for the thesis' levels) and as an
exact FFT convolution (:func:`~stn_stab.smoothing._iir.first_order_lowpass`) once it has settled to
1e-12 relative.
"""

import math
from typing import List, Optional

import torch
from torch import Tensor, nn

from stn_stab.smoothing._checks import check_positive, check_trajectory
from stn_stab.smoothing._convolve import path_to_rows, rows_to_path
from stn_stab.smoothing._iir import first_order_lowpass


def steady_state_gain(ratio: float) -> float:
    """Steady-state Kalman gain of the random-walk model with ``ratio = R / Q``.

    Args:
        ratio: measurement over process noise variance, > 0.

    Returns:
        ``K = (sqrt(1 + 4 ratio) - 1) / (2 ratio)`` in (0, 1).
    """
    check_positive(ratio, "ratio R / Q")
    return 2.0 / (1.0 + math.sqrt(1.0 + 4.0 * ratio))  # the same root, without cancellation


def kalman(
    path: Tensor,
    process_variance: float,
    measurement_variance: float = 1.0,
    smoother: bool = False,
    initial_variance: Optional[float] = None,
) -> Tensor:
    """Per-parameter random-walk Kalman filter along time, optionally followed by the RTS smoother.

    Filter, for ``t >= 1``: ``P- = P + Q``, ``K = P- / (P- + R)``, ``x = x + K (z_t - x)``,
    ``P = (1 - K) P-``, starting from ``x = z_0``, ``P = initial_variance``. The filter is causal (it lags
    the input); the Rauch-Tung-Striebel smoother adds the backward pass
    ``x^s_t = x_t + G_t (x^s_{t+1} - x_t)`` with ``G_t = P_t / (P_t + Q)``, which removes the lag but uses
    future frames.

    Args:
        path: measured trajectory ``z``, ``(B, T, P)``, float32/float64.
        process_variance: ``Q`` > 0, how far the intended path may move per frame.
        measurement_variance: ``R`` > 0, the jitter variance.
        smoother: add the RTS backward pass.
        initial_variance: ``P_0`` > 0; ``None`` for ``R`` (the first measurement is the first estimate).

    Returns:
        The filtered (or smoothed) trajectory, ``(B, T, P)``, same dtype and device.

    Raises:
        TypeError: if ``path`` is not a float32/float64 tensor.
        ValueError: if ``path`` is not ``(B, T, P)`` or not finite, or a variance is not > 0.
    """
    check_trajectory(path)
    check_positive(process_variance, "process_variance")
    check_positive(measurement_variance, "measurement_variance")
    q = process_variance
    r = measurement_variance
    p = r if initial_variance is None else initial_variance
    check_positive(p, "initial_variance")
    batch, frames, params = path.shape
    rows = path_to_rows(path)

    gain_inf = steady_state_gain(r / q)
    posterior_inf = r * gain_inf  # P = (1 - K) P- = R K at the fixed point
    # Gains and posterior variances until P has settled; from frame `settled` on, K = G = constant.
    gains: List[float] = [1.0]
    posteriors: List[float] = [p]
    settled = frames - 1
    for t in range(1, frames):
        prior = p + q
        gain = prior / (prior + r)
        p = (1.0 - gain) * prior
        gains.append(gain)
        posteriors.append(p)
        if abs(p - posterior_inf) <= 1e-12 * posterior_inf:
            settled = t
            break

    estimate = rows[:, 0]
    estimates: List[Tensor] = [estimate]
    for t in range(1, settled + 1):
        estimate = estimate + gains[t] * (rows[:, t] - estimate)
        estimates.append(estimate)
    filtered = torch.stack(estimates, dim=-1)
    if settled + 1 < frames:
        steady = first_order_lowpass(rows[:, settled + 1 :], gain_inf, filtered[:, -1:])
        filtered = torch.cat([filtered, steady], dim=-1)
    if not smoother:
        return rows_to_path(filtered, batch, params)

    # Backward pass: steady part (frames settled .. T-1, run from the end) as an EWMA of the reversed
    # filtered path with alpha = 1 - G, then the transient frames one by one.
    smoother_gain_inf = posterior_inf / (posterior_inf + q)
    reversed_tail = filtered[:, settled:].flip(-1)
    smoothed_tail = first_order_lowpass(reversed_tail, 1.0 - smoother_gain_inf, reversed_tail[:, :1]).flip(-1)
    smoothed = smoothed_tail[:, 0]
    smoothed_head: List[Tensor] = []
    for t in range(settled - 1, -1, -1):
        smoother_gain = posteriors[t] / (posteriors[t] + q)
        smoothed = filtered[:, t] + smoother_gain * (smoothed - filtered[:, t])
        smoothed_head.append(smoothed)
    if len(smoothed_head) > 0:
        head = torch.stack(smoothed_head, dim=-1).flip(-1)
        smoothed_tail = torch.cat([head, smoothed_tail], dim=-1)
    return rows_to_path(smoothed_tail, batch, params)


class Kalman(nn.Module):
    """Random-walk Kalman filter with a thesis "prediction error covariance" level; see :func:`kalman`.

    Args:
        prediction_error_covariance: the Table 7.1 level, read as the smoothing ratio ``r = R / Q`` (> 0):
            ``R = 1``, ``Q = 1 / r``. Larger is smoother: time constant ~ ``sqrt(r)`` frames. Table 7.2
            selects 1 (the default) for homographies, Table 7.3 selects 50 for translations.
        smoother: add the Rauch-Tung-Striebel backward pass (zero lag, non-causal).

    Shape:
        - Input: ``(B, T, P)``
        - Output: ``(B, T, P)``

    Raises:
        ValueError: if ``prediction_error_covariance`` is not > 0.
    """

    def __init__(self, prediction_error_covariance: float = 1.0, smoother: bool = False) -> None:
        super().__init__()
        check_positive(float(prediction_error_covariance), "prediction_error_covariance")
        self.prediction_error_covariance: float = float(prediction_error_covariance)
        self.smoother: bool = bool(smoother)

    def extra_repr(self) -> str:
        return f"prediction_error_covariance={self.prediction_error_covariance}, smoother={self.smoother}"

    def forward(self, path: Tensor) -> Tensor:
        return kalman(path, 1.0 / self.prediction_error_covariance, 1.0, self.smoother)
