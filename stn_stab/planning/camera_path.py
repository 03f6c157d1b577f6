"""The camera path: accumulated frame-to-frame motion, and its parameterisation for smoothing.

All homographies here are in pixel coordinates. ``first_homo_cur[t]`` maps frame ``t`` to frame 0 (the
accumulated global motion of thesis Eq. 2.1, :math:`X_{act}`).
"""

from typing import List, Tuple

import torch
from torch import Tensor

from stn_stab.geometry import normalized_from_pixel_matrix, pixel_from_normalized_matrix

PATH_MODELS: List[str] = ["translation", "similarity", "homography"]


def accumulate_path(prev_homo_cur: Tensor) -> Tensor:
    """Accumulate frame-to-frame motion into the camera path.

    Args:
        prev_homo_cur: ``(T - 1, 3, 3)``, element ``t`` maps frame ``t + 1`` to frame ``t``.

    Returns:
        ``first_homo_cur`` ``(T, 3, 3)``: element ``t`` maps frame ``t`` to frame 0 (identity at ``t = 0``),
        normalised so that ``h33 = 1``.
    """
    eye = torch.eye(3, dtype=prev_homo_cur.dtype, device=prev_homo_cur.device)
    out: List[Tensor] = [eye]
    acc = eye
    for t in range(prev_homo_cur.shape[0]):
        acc = acc @ prev_homo_cur[t]
        acc = acc / acc[2, 2]
        out.append(acc)
    return torch.stack(out, dim=0)


def chain_lags(prev_homo_cur: Tensor, lags: List[int]) -> Tuple[Tensor, Tensor]:
    """The motion to the frames ``lags`` before each frame, composed from frame-to-frame motion.

    Lag ``k`` at frame ``t`` is lag ``k - 1`` at frame ``t - 1`` followed by lag 1 at frame ``t``:
    ``(t-k)_homo_t = (t-k)_homo_(t-1) @ (t-1)_homo_t``. This is the quantity the thesis's Ch. 5/6 systems
    estimate pair by pair (the network on frames ``t`` and ``t - k``), from one estimate per frame.

    Args:
        prev_homo_cur: ``(T, 3, 3)`` pixel homographies, element ``t`` maps frame ``t`` to frame ``t - 1``
            (the lag-1 column of ``past_homo_cur``; element 0 is not used).
        lags: positive lags, e.g. ``1..20``.

    Returns:
        ``past_homo_cur`` ``(T, L, 3, 3)``: element ``[t, i]`` maps frame ``t`` to frame ``t - lags[i]``,
        normalised so that ``h33 = 1`` (identity where that frame does not exist), and the validity mask
        ``(T, L)`` (``t >= lags[i]``), as :meth:`~stn_stab.motion.estimator.MotionEstimator.lagged` gives them.

    Raises:
        ValueError: no frames, or a lag that is not positive.
    """
    num = prev_homo_cur.shape[0]
    if prev_homo_cur.dim() != 3 or num == 0 or prev_homo_cur.shape[1] != 3 or prev_homo_cur.shape[2] != 3:
        raise ValueError(f"prev_homo_cur must be (T, 3, 3) with T > 0, got {list(prev_homo_cur.shape)}")
    if len(lags) == 0 or min(lags) < 1:
        raise ValueError(f"lags must be a non-empty list of positive integers, got {lags}")
    eye = torch.eye(3, dtype=prev_homo_cur.dtype, device=prev_homo_cur.device)
    frame_index = torch.arange(num, device=prev_homo_cur.device)
    # by_lag[k]: lag k at every frame (meaningful where t >= k)
    by_lag: List[Tensor] = [eye.expand(num, 3, 3)]
    for _ in range(max(lags)):
        previous = torch.cat([eye.unsqueeze(0), by_lag[-1][:-1]], dim=0)  # lag k - 1 at frame t - 1
        current = previous @ prev_homo_cur
        by_lag.append(current / current[:, 2:3, 2:3])
    columns: List[Tensor] = []
    masks: List[Tensor] = []
    for lag in lags:
        exists = frame_index >= lag
        columns.append(torch.where(exists[:, None, None], by_lag[lag], eye.expand(num, 3, 3)))
        masks.append(exists)
    return torch.stack(columns, dim=1), torch.stack(masks, dim=1)


def _centre_matrices(height: int, width: int, like: Tensor) -> List[Tensor]:
    # normalised coordinates about the centre, unit = half the image's width (x) or height (y)
    return [normalized_from_pixel_matrix(height, width, like), pixel_from_normalized_matrix(height, width, like)]


def path_from_homographies(first_homo_cur: Tensor, model: str, height: int, width: int) -> Tensor:
    """Parameterise a camera path ``(T, 3, 3)`` as a trajectory ``(T, P)`` for the smoothing filters.

    * ``"translation"`` (P = 2): displacement (px) of the image centre.
    * ``"similarity"`` (P = 4): ``(log scale, angle (rad), dx, dy)`` about the centre (the projection of
      :func:`stn_stab.geometry.homography_to_similarity`).
    * ``"homography"`` (P = 8): the thesis's 8 parameters (homography minus identity), in coordinates
      normalised to [-1, 1] about the centre so that all 8 have comparable magnitudes.
    """
    norm_from_pix, pix_from_norm = _centre_matrices(height, width, first_homo_cur)
    h = norm_from_pix @ first_homo_cur @ pix_from_norm
    h = h / h[:, 2:3, 2:3]
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    if model == "translation":
        # centre (0, 0) in normalised coordinates maps to (h13, h23) / h33
        return torch.stack([h[:, 0, 2] * cx, h[:, 1, 2] * cy], dim=1)
    if model == "similarity":
        # in isotropic (pixel) units about the centre
        a, b = h[:, 0, 0], h[:, 0, 1] * cx / cy
        c, d = h[:, 1, 0] * cy / cx, h[:, 1, 1]
        sc = 0.5 * (a + d)
        ss = 0.5 * (c - b)
        log_scale = 0.5 * torch.log(sc * sc + ss * ss)
        angle = torch.atan2(ss, sc)
        return torch.stack([log_scale, angle, h[:, 0, 2] * cx, h[:, 1, 2] * cy], dim=1)
    if model == "homography":
        eye = torch.eye(3, dtype=h.dtype, device=h.device)
        return (h - eye).reshape(-1, 9)[:, :8]
    raise ValueError(f"unknown path model {model}; choose translation, similarity or homography")


def homographies_from_path(path: Tensor, model: str, height: int, width: int) -> Tensor:
    """Inverse of :func:`path_from_homographies`: trajectories ``(T, P)`` to pixel homographies ``(T, 3, 3)``."""
    num = path.shape[0]
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    eye = torch.eye(3, dtype=path.dtype, device=path.device)
    if model == "translation":
        out = eye.repeat(num, 1, 1)
        out[:, 0, 2] = path[:, 0]
        out[:, 1, 2] = path[:, 1]
        return out
    norm_from_pix, pix_from_norm = _centre_matrices(height, width, path)
    if model == "similarity":
        scale = torch.exp(path[:, 0])
        cos = scale * torch.cos(path[:, 1])
        sin = scale * torch.sin(path[:, 1])
        # isotropic rotation expressed in normalised x / y units
        h = eye.repeat(num, 1, 1)
        h[:, 0, 0] = cos
        h[:, 0, 1] = -sin * cy / cx
        h[:, 1, 0] = sin * cx / cy
        h[:, 1, 1] = cos
        h[:, 0, 2] = path[:, 2] / cx
        h[:, 1, 2] = path[:, 3] / cy
    elif model == "homography":
        flat = torch.cat([path, torch.zeros_like(path[:, :1])], dim=1) + eye.reshape(1, 9)
        h = flat.reshape(num, 3, 3)
    else:
        raise ValueError(f"unknown path model {model}; choose translation, similarity or homography")
    out = pix_from_norm @ h @ norm_from_pix
    return out / out[:, 2:3, 2:3]
