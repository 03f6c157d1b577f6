"""Error of estimated motion parameters against the dataset's true ones, functional form.

A synthetic clip (:func:`stn_stab.data.synthetic_video.make_unsteady_video`) comes with its true motion, so
the motion a stabiliser estimates can be scored directly, before any smoothing or warping. Two measures:

- the corner error, the mean distance in pixels between where the estimated and the true homography send
  the four image corners (the measure the alignment training logs as ``corner_px``);
- the MSE of the thesis' 8-parameter vectors (Ch. 4: the homography minus the identity, ``h33 = 1``) in
  Kornia's normalised coordinates, where all eight entries have comparable magnitude (the thesis' MSE3).

Like the other metrics it is split into an ``_update`` function giving additive statistics of a chunk and a
``_compute`` function, so that :class:`stn_stab.metrics.MotionParameterError` can stream a video.
"""

from typing import Dict, Tuple

import torch
from torch import Tensor

from stn_stab.geometry import (
    homography_to_params,
    image_corners,
    normalized_from_pixel_matrix,
    pixel_from_normalized_matrix,
    transform_points,
)


def _check_motion(estimated_prev_homo_cur: Tensor, true_prev_homo_cur: Tensor, height: int, width: int) -> None:
    if not isinstance(estimated_prev_homo_cur, Tensor) or not isinstance(true_prev_homo_cur, Tensor):
        raise TypeError("estimated_prev_homo_cur and true_prev_homo_cur must be torch.Tensor.")
    if not estimated_prev_homo_cur.is_floating_point() or not true_prev_homo_cur.is_floating_point():
        raise TypeError(f"the homographies must be floating point tensors, got {estimated_prev_homo_cur.dtype} "
                        f"and {true_prev_homo_cur.dtype}.")
    if estimated_prev_homo_cur.dim() != 3 or estimated_prev_homo_cur.shape[-2:] != (3, 3):
        raise ValueError(f"estimated_prev_homo_cur must have shape (T - 1, 3, 3), "
                         f"got {list(estimated_prev_homo_cur.shape)}.")
    if true_prev_homo_cur.shape != estimated_prev_homo_cur.shape:
        raise ValueError(f"true_prev_homo_cur must have the shape of estimated_prev_homo_cur "
                         f"{list(estimated_prev_homo_cur.shape)}, got {list(true_prev_homo_cur.shape)}.")
    if height < 2 or width < 2:
        raise ValueError(f"height and width must be >= 2 pixels, got {height} x {width}.")


def _usable(homographies: Tensor) -> Tensor:
    """``(N,)`` mask of the finite, non-singular homographies (those :func:`homography_to_params` accepts)."""
    finite = torch.isfinite(homographies).flatten(1).all(dim=1)
    safe = torch.where(finite[:, None, None], homographies, torch.eye(3, dtype=homographies.dtype,
                                                                      device=homographies.device))
    singular_eps = 1e-12  # the threshold of stn_stab.geometry.check_homography
    return finite & (torch.linalg.det(safe.detach().double()).abs() >= singular_eps)


def _motion_parameter_error_update(
    estimated_prev_homo_cur: Tensor, true_prev_homo_cur: Tensor, height: int, width: int
) -> Tuple[Tensor, Tensor, Tensor, Tensor]:
    """Per-pair corner errors of the usable pairs, the sum of their parameter MSEs, and the pair counts.

    Returns:
        ``(corner_px (N_valid,), sum_param_mse (), num_valid (), num_skipped ())``, the first two in the
        dtype of the inputs, the counts int64.
    """
    _check_motion(estimated_prev_homo_cur, true_prev_homo_cur, height, width)
    estimated = estimated_prev_homo_cur
    true = true_prev_homo_cur.to(estimated)
    valid = _usable(estimated) & _usable(true)
    # Unusable pairs are swapped for the identity so that the conversions below never see them; they are
    # dropped again before the reduction (masking the gradient too).
    eye = torch.eye(3, dtype=estimated.dtype, device=estimated.device).expand_as(estimated)
    estimated = torch.where(valid[:, None, None], estimated, eye)
    true = torch.where(valid[:, None, None], true, eye)

    corners = image_corners(height, width, estimated.dtype, estimated.device).expand(estimated.shape[0], 4, 2)
    offsets = transform_points(estimated, corners) - transform_points(true, corners)
    # vector_norm has a zero (not NaN) gradient where the two agree exactly.
    corner_px = torch.linalg.vector_norm(offsets, dim=-1).mean(dim=-1)

    norm_homo_pix = normalized_from_pixel_matrix(height, width, estimated)
    pix_homo_norm = pixel_from_normalized_matrix(height, width, estimated)
    estimated_params = homography_to_params(norm_homo_pix @ estimated @ pix_homo_norm)
    true_params = homography_to_params(norm_homo_pix @ true @ pix_homo_norm)
    param_mse = (estimated_params - true_params).pow(2).mean(dim=-1)

    # A finite but degenerate homography can still send a corner to infinity (h33 = 0 after the change of
    # coordinates, a corner on the horizon line): such pairs are skipped as well.
    valid = valid & torch.isfinite(corner_px) & torch.isfinite(param_mse)
    num_valid = valid.sum()
    num_skipped = (~valid).sum()
    return corner_px[valid], param_mse[valid].sum(), num_valid, num_skipped


def _motion_parameter_error_compute(
    corner_px: Tensor, sum_param_mse: Tensor, num_valid: Tensor, num_skipped: Tensor
) -> Dict[str, Tensor]:
    """The dict of :func:`motion_parameter_error` from the per-pair corner errors and the sums."""
    if corner_px.numel() == 0:
        nan = torch.full((), float("nan"), dtype=corner_px.dtype, device=corner_px.device)
        return {"corner_px": nan, "corner_px_median": nan, "corner_px_max": nan, "param_mse": nan,
                "num_valid": num_valid, "num_skipped": num_skipped}
    return {
        "corner_px": corner_px.mean(),
        # quantile interpolates: the median of an even number of pairs is the mean of the middle two.
        "corner_px_median": torch.quantile(corner_px, 0.5),
        "corner_px_max": corner_px.max(),
        "param_mse": sum_param_mse / num_valid.to(sum_param_mse.dtype),
        "num_valid": num_valid,
        "num_skipped": num_skipped,
    }


def motion_parameter_error(
    estimated_prev_homo_cur: Tensor, true_prev_homo_cur: Tensor, height: int, width: int
) -> Dict[str, Tensor]:
    """Error of the estimated motion between frames against the true motion of the dataset.

    Both inputs are pixel homographies in the same convention, e.g. ``prev_homo_cur[t]`` mapping pixels of
    frame ``t + 1`` to frame ``t`` (``x_prev ~ prev_homo_cur @ x_cur``), of ``height x width`` frames. For
    each pair:

    - the corner error: the four corner pixel centres (:func:`stn_stab.geometry.image_corners`) are mapped by
      both homographies and the L2 distances between the two images of each corner are averaged, in pixels;
    - the parameter error: both homographies are expressed in normalised coordinates (``[-1, 1]``,
      ``align_corners=True``) and turned into the thesis' 8-parameter vectors
      (:func:`stn_stab.geometry.homography_to_params`), whose squared differences are averaged.

    Pairs where either homography is non-finite or singular (e.g. a failed estimate stored as NaN) are
    skipped and counted. The corner error is reported as the mean, median and maximum over pairs; the
    parameter MSE as the mean over pairs (and the 8 entries).

    Args:
        estimated_prev_homo_cur: ``(T - 1, 3, 3)`` estimated homographies, pixel coordinates.
        true_prev_homo_cur: ``(T - 1, 3, 3)`` true homographies in the same convention.
        height: frame height in pixels.
        width: frame width in pixels.

    Returns:
        Dict of scalar tensors: ``corner_px``, ``corner_px_median``, ``corner_px_max`` (pixels),
        ``param_mse`` (normalised units squared), all NaN when no pair is usable, and ``num_valid``,
        ``num_skipped`` (int64). Differentiable in the homographies; 0 when they are equal.

    Raises:
        TypeError: an input is not a floating point tensor.
        ValueError: the inputs are not both ``(N, 3, 3)`` of the same shape, or ``height`` or ``width`` < 2.

    Example:
        >>> true = torch.eye(3).repeat(4, 1, 1)
        >>> estimated = true.clone()
        >>> estimated[:, 0, 2] = 2.0  # 2 px too far right
        >>> motion_parameter_error(estimated, true, 48, 64)["corner_px"]
        tensor(2.)
    """
    corner_px, sum_param_mse, num_valid, num_skipped = _motion_parameter_error_update(
        estimated_prev_homo_cur, true_prev_homo_cur, height, width)
    return _motion_parameter_error_compute(corner_px, sum_param_mse, num_valid, num_skipped)
