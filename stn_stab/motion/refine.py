"""Direct (Lucas-Kanade / Gauss-Newton) refinement of the STN's estimate, as a differentiable layer.

The localisation network gives a robust estimate from any starting point, but regressing 8 numbers from
a 160x120 pair has an accuracy floor near a pixel (docs/benchmarks.md, "Motion estimation accuracy, image
pairs"). Starting from it, a few Gauss-Newton steps on the
photometric error between ``ref`` and the warped ``cur`` reach sub-pixel accuracy (the classical
complement of a learned initialisation, as in CLKN / deep Lucas-Kanade). Each step is plain torch
(warp, gradients, an 8x8 solve), so gradients still flow back to the network.

Each step is iteratively reweighted least squares: per-pixel weights from the residuals by an M-estimator
(:func:`robust_weights`: Huber, Tukey's biweight or Geman-McClure, the last two with the pair's own MAD
scale), so that content moving on its own (a car, a passer-by) does not pull the camera's motion. The
``*_with_confidence`` forms also return the share of pixels that the estimate explains (a per-pair confidence).
"""

from typing import Tuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from stn_stab.geometry import normalized_from_pixel_matrix, pixel_from_normalized_matrix


def _smooth(images: Tensor) -> Tensor:
    # binomial 5-tap blur (sigma ~1 px): widens the basin of convergence and tames noise. As sums of shifted
    # slices: on single-channel images that is faster than conv2d on the CPU (oneDNN), with the same values.
    x = F.pad(images, [2, 2, 2, 2], mode="replicate")
    x = (x[..., :-4] + x[..., 4:] + 4.0 * (x[..., 1:-3] + x[..., 3:-1]) + 6.0 * x[..., 2:-2]) / 16.0
    return (x[..., :-4, :] + x[..., 4:, :] + 4.0 * (x[..., 1:-3, :] + x[..., 3:-1, :]) + 6.0 * x[..., 2:-2, :]) / 16.0


def _gradients(images: Tensor) -> Tuple[Tensor, Tensor]:
    x = F.pad(images, [1, 1, 1, 1], mode="replicate")
    gx = 0.5 * (x[:, :, 1:-1, 2:] - x[:, :, 1:-1, :-2])
    gy = 0.5 * (x[:, :, 2:, 1:-1] - x[:, :, :-2, 1:-1])
    return gx, gy


LOSSES = ("huber", "tukey", "geman_mcclure")


def check_loss(loss: str) -> None:
    if loss != "huber" and loss != "tukey" and loss != "geman_mcclure":
        raise ValueError("loss must be one of huber, tukey, geman_mcclure, got " + loss)


def robust_weights(residual: Tensor, inside: Tensor, loss: str, huber: float, tukey_c: float = 4.685) -> Tensor:
    """IRLS weights ``(B, N)`` of residuals ``(B, N)`` for an M-estimator (1 = plain least squares).

    * ``"huber"``: ``min(1, huber / |r|)``, a fixed threshold in the images' units; outliers keep an influence
      that grows with ``|r|``, so a large, textured moving object still pulls;
    * ``"tukey"``: the biweight ``(1 - (r / c)^2)^2`` for ``|r| < c``, else 0, with ``c = tukey_c * s`` and
      ``s = 1.4826 * median(|r|)`` over the overlap (the MAD scale of the pair, at least ``huber / 4``): pixels
      far off the current motion get no weight at all, the standard 95 %-efficient choice;
    * ``"geman_mcclure"``: ``1 / (1 + (r / s')^2)^2`` with ``s' = 2 s``: redescending without a hard cut.

    ``inside`` ``(B, N)`` (1 where the warp samples inside the image) masks the weights and the scale.
    Differentiable in the residuals (the median passes its gradient to one residual).
    """
    abs_r = residual.abs()
    if loss == "huber":
        return torch.where(abs_r <= huber, torch.ones_like(abs_r), huber / abs_r.clamp_min(1e-12)) * inside
    # the scale from the overlap's pixels only (NaN elsewhere); no overlap at all: the floor
    masked = torch.where(inside > 0, abs_r, torch.full_like(abs_r, float("nan")))
    median = torch.nan_to_num(torch.nanmedian(masked, dim=1, keepdim=True).values, nan=0.0)
    scale = (1.4826 * median).clamp_min(0.25 * huber)
    if loss == "tukey":
        u = abs_r / (tukey_c * scale)
        weight = torch.where(u < 1.0, (1.0 - u * u) ** 2, torch.zeros_like(u))
    else:
        u = abs_r / (2.0 * scale)
        weight = 1.0 / (1.0 + u * u) ** 2
    return weight * inside


def _gauss_newton(ref_prepared: Tensor, cur_prepared: Tensor, ref_homo_cur_norm: Tensor, iterations: int,
                  huber: float, damping: float, margin: int, cost_clip: float = 0.0,
                  starts: int = 1, stride: int = 1, loss: str = "huber",
                  inlier_px: float = 0.5) -> Tuple[Tensor, Tensor, Tensor]:
    """Refine ``ref_homo_cur_norm`` ``(B, 3, 3)`` by Gauss-Newton on the photometric error.

    Args:
        ref_prepared: ``(B, 1, 120, 160)`` standardised grey reference images (see ``prepare_frames``).
        cur_prepared: ``(B, 1, 120, 160)`` standardised grey current images.
        ref_homo_cur_norm: ``(B, 3, 3)`` initial motion, normalised network coordinates.
        iterations: Gauss-Newton steps.
        huber: Huber threshold on the residual (in standard deviations) against moving objects.
        damping: Levenberg-Marquardt damping, relative to the diagonal of the normal matrix.
        margin: pixels at the border ignored (where the warp samples outside ``cur``).
        cost_clip: > 0: also measure the truncated quadratic cost ``mean(min(|r|, cost_clip) ** 2)`` over the
            overlap at the refined estimate (one more warp); 0: skip it (zeros).
        starts: ``ref_homo_cur_norm`` holds ``starts`` initial motions per image pair, ``(starts * B, 3, 3)``,
            start-major; the images are smoothed once and shared by all of them.
        stride: use every ``stride``-th pixel of every ``stride``-th row (sampled from the full-resolution,
            smoothed images): 8 parameters need far fewer than the ~25,000 pixels of a whole 120 px frame.
        loss: the M-estimator of the per-pixel IRLS weights (:func:`robust_weights`).
        inlier_px: residual (images' units) below which a pixel counts as an inlier in the confidence.

    Returns:
        ``(B, 3, 3)`` refined ``ref_homo_cur_norm``, its cost ``(B,)`` and its confidence ``(B,)``: the share of
        the overlap's pixels whose residual is below ``inlier_px`` (at the refined estimate when ``cost_clip``
        > 0, else at the last step's start; 1 when there were no steps).
    """
    height, width = ref_prepared.shape[-2], ref_prepared.shape[-1]
    ref = _smooth(ref_prepared)
    cur = _smooth(cur_prepared)
    gx, gy = _gradients(cur)
    stack = torch.cat([cur, gx, gy], dim=1)                                      # (B, 3, H, W)
    if starts > 1:
        ref = ref.repeat(starts, 1, 1, 1)
        stack = stack.repeat(starts, 1, 1, 1)
    dtype, device = ref.dtype, ref.device
    # only the pixels inside the margin take part (the border's weight was 0): the grids cover just those. The
    # steps may use every stride-th pixel; the scoring pass uses them all, because close costs decide the choice
    # between starts (at stride 2 two frames of a 120-frame clip flipped to the worse start).
    step_grid = _pixel_grid(ref, margin, stride)
    score_grid = _pixel_grid(ref, margin, 1) if stride > 1 else step_grid
    # G = cur_homo_ref maps ref pixels into cur; the warped cur is cur(G x)
    pix_from_norm = pixel_from_normalized_matrix(height, width, ref)
    norm_from_pix = normalized_from_pixel_matrix(height, width, ref)
    cur_homo_ref = torch.linalg.inv(pix_from_norm @ ref_homo_cur_norm @ norm_from_pix)
    cur_homo_ref = cur_homo_ref / cur_homo_ref[:, 2:3, 2:3]
    eye8 = torch.eye(8, dtype=dtype, device=device)
    cost = torch.zeros(ref.shape[0], dtype=dtype, device=device)
    confidence = torch.ones(ref.shape[0], dtype=dtype, device=device)
    steps = iterations + 1 if cost_clip > 0.0 else iterations
    for it in range(steps):
        scoring = it == iterations
        points, target, grid_h, grid_w = score_grid if scoring else step_grid
        u = points[0:1]
        v = points[1:2]
        mapped = cur_homo_ref @ points                                              # (B, 3, N): G x
        iw = 1.0 / mapped[:, 2]
        xp = mapped[:, 0] * iw
        yp = mapped[:, 1] * iw
        # sample cur and its gradients at G x directly (one grid_sample, no matrix inverse)
        grid = torch.stack([xp * (2.0 / (width - 1)) - 1.0, yp * (2.0 / (height - 1)) - 1.0], dim=-1)
        sampled = stack[:, :1] if scoring else stack  # scoring needs the values only, not the gradients
        warped = F.grid_sample(sampled, grid.reshape(-1, grid_h, grid_w, 2), mode="bilinear",
                               padding_mode="zeros", align_corners=True).reshape(stack.shape[0], sampled.shape[1], -1)
        value = warped[:, 0]
        inside = ((xp >= 0) & (xp <= width - 1) & (yp >= 0) & (yp <= height - 1)).to(dtype)
        residual = value - target
        abs_r = residual.abs()
        overlap = inside.sum(dim=1).clamp_min(1.0)
        confidence = ((abs_r < inlier_px).to(dtype) * inside).sum(dim=1) / overlap
        if scoring:
            # the last pass only scores the refined estimate
            clipped = abs_r.clamp(max=cost_clip)
            cost = (clipped * clipped * inside).sum(dim=1) / overlap
            break
        wgx, wgy = warped[:, 1], warped[:, 2]
        uw = u * iw
        vw = v * iw
        # d(warped)/d(g) = gx * d(xp)/dg + gy * d(yp)/dg, one row per parameter; the last two share
        # gx * xp + gy * yp. Built row-major (B, 8, N): no zero rows, one pass over the pixels per row.
        radial = wgx * xp + wgy * yp
        jac_t = torch.stack([wgx * uw, wgx * vw, wgx * iw, wgy * uw, wgy * vw, wgy * iw,
                             -radial * uw, -radial * vw], dim=1)                   # (B, 8, N)
        weight = robust_weights(residual, inside, loss, huber)
        jw_t = jac_t * weight[:, None, :]
        normal = jw_t @ jac_t.transpose(1, 2)                                      # (B, 8, 8)
        rhs = -(jw_t @ residual[..., None])                                       # (B, 8, 1)
        diag = torch.diagonal(normal, dim1=1, dim2=2)
        normal = normal + damping * torch.diag_embed(diag) + 1e-6 * eye8
        step = torch.linalg.solve(normal, rhs).squeeze(-1)
        delta = torch.cat([step, torch.zeros_like(step[:, :1])], dim=1).reshape(-1, 3, 3)
        cur_homo_ref = cur_homo_ref + delta
    return norm_from_pix @ torch.linalg.inv(cur_homo_ref) @ pix_from_norm, cost, confidence


def _pixel_grid(ref: Tensor, margin: int, stride: int) -> Tuple[Tensor, Tensor, int, int]:
    """Every ``stride``-th pixel of ``ref`` ``(B, 1, H, W)`` inside ``margin``: homogeneous pixel coordinates
    ``(3, N)``, ``ref``'s values there ``(B, N)``, and the grid's rows and columns."""
    height, width = ref.shape[-2], ref.shape[-1]
    rows = torch.arange(margin, height - margin, stride, dtype=ref.dtype, device=ref.device)
    cols = torch.arange(margin, width - margin, stride, dtype=ref.dtype, device=ref.device)
    ys, xs = torch.meshgrid(rows, cols, indexing="ij")
    points = torch.stack([xs.reshape(-1), ys.reshape(-1), torch.ones_like(xs).reshape(-1)], dim=0)
    target = ref[:, 0, margin:height - margin:stride, margin:width - margin:stride].reshape(ref.shape[0], -1)
    return points, target, rows.shape[0], cols.shape[0]


def lucas_kanade_refine(ref_prepared: Tensor, cur_prepared: Tensor, ref_homo_cur_norm: Tensor,
                        iterations: int = 1, coarse_iterations: int = 3, huber: float = 0.5,
                        damping: float = 1e-3, margin: int = 4, max_shift: float = 0.1,
                        fine_stride: int = 2, coarse_stride: int = 2, loss: str = "huber") -> Tensor:
    """Refine ``ref_homo_cur_norm`` ``(B, 3, 3)`` by Gauss-Newton on the photometric error, coarse to fine.

    Args:
        ref_prepared: ``(B, 1, h, w)`` standardised grey reference images (``prepare_frames``: 120x160).
        cur_prepared: ``(B, 1, h, w)`` standardised grey current images.
        ref_homo_cur_norm: ``(B, 3, 3)`` initial motion in normalised coordinates (resolution independent).
        iterations: Gauss-Newton steps at full resolution.
        coarse_iterations: steps at half resolution first (4x cheaper, wider basin).
        huber: Huber threshold on the residual (in standard deviations) against moving objects.
        damping: Levenberg-Marquardt damping, relative to the diagonal of the normal matrix.
        margin: pixels at the border ignored.
        max_shift: a refinement that moves a corner further than this (normalised units; 0.1 = 8 px at
            160 px) is treated as diverged and the initial estimate is kept.
        fine_stride: pixel stride of the full-resolution steps. 2 (a quarter of the pixels) measured the
            same mean corner error as every pixel on the skimage pairs of ``bench/bench_alignment.py``, in less
            of the refinement's time.
        coarse_stride: the same for the half-resolution steps; 2 likewise kept the corner error and saved
            time.
        loss: the M-estimator of the IRLS weights, ``"huber"``, ``"tukey"`` or ``"geman_mcclure"``
            (:func:`robust_weights`).

    Returns:
        ``(B, 3, 3)`` refined ``ref_homo_cur_norm``.
    """
    return lucas_kanade_refine_with_confidence(ref_prepared, cur_prepared, ref_homo_cur_norm, iterations,
                                               coarse_iterations, huber, damping, margin, max_shift, fine_stride,
                                               coarse_stride, loss)[0]


def lucas_kanade_refine_with_confidence(ref_prepared: Tensor, cur_prepared: Tensor, ref_homo_cur_norm: Tensor,
                                        iterations: int = 1, coarse_iterations: int = 3, huber: float = 0.5,
                                        damping: float = 1e-3, margin: int = 4, max_shift: float = 0.1,
                                        fine_stride: int = 2, coarse_stride: int = 2,
                                        loss: str = "huber") -> Tuple[Tensor, Tensor]:
    """:func:`lucas_kanade_refine` and its confidence ``(B,)`` in ``[0, 1]``.

    The confidence is the share of the overlap's pixels whose photometric residual was below 0.5 (the images'
    units: standard deviations) at the start of the last step, 0 where the refinement diverged and the start
    was kept; 1 with no steps. A moving object, occlusion or a failed estimate lowers it.
    """
    check_loss(loss)
    homo = ref_homo_cur_norm
    confidence = torch.ones(homo.shape[0], dtype=homo.dtype, device=homo.device)
    if coarse_iterations + iterations == 0:
        return homo, confidence
    if coarse_iterations > 0:
        homo, _, confidence = _gauss_newton(F.avg_pool2d(ref_prepared, 2), F.avg_pool2d(cur_prepared, 2), homo,
                                            coarse_iterations, huber, damping, max(margin // 2, 1),
                                            stride=coarse_stride, loss=loss)
    if iterations > 0:
        homo, _, confidence = _gauss_newton(ref_prepared, cur_prepared, homo, iterations, huber, damping, margin,
                                            stride=fine_stride, loss=loss)
    ok = _converged(ref_homo_cur_norm, homo, max_shift)
    return (torch.where(ok[:, None, None], homo, ref_homo_cur_norm),
            torch.where(ok, confidence, torch.zeros_like(confidence)))




def dominant_motion_refine(ref_full: Tensor, cur_full: Tensor, ref_homo_cur_norm: Tensor, iterations: int = 1,
                           coarse_iterations: int = 3, huber: float = 0.5, damping: float = 1e-3, margin: int = 4,
                           max_shift: float = 0.1, cost_clip: float = 0.5,
                           fine_stride: int = 2, loss: str = "huber") -> Tensor:
    """Refine towards the dominant (background) motion of whole frames, robust to large moving objects.

    Two starts are refined by the same coarse-to-fine Gauss-Newton as :func:`lucas_kanade_refine`: the given
    estimate (the network's, which a large object filling the network's crop can capture) and the identity
    (no camera motion). The one with the lower truncated quadratic photometric cost over the whole frame
    wins: the truncation bounds what any misaligned object can cost, so the motion that explains most of the
    frame (usually the background) is kept. The choice is a ``torch.where``; each branch is differentiable.

    Args:
        ref_full: ``(B, 1, Hf, Wf)`` whole reference frames, locally contrast-normalised
            (:func:`stn_stab.motion.full_frame.prepare_full_frames`).
        cur_full: ``(B, 1, Hf, Wf)`` whole current frames.
        ref_homo_cur_norm: ``(B, 3, 3)`` initial motion in the whole frame's normalised coordinates.
        iterations: Gauss-Newton steps at full resolution.
        coarse_iterations: steps at half resolution first.
        huber: Huber threshold on the residual (in the images' units).
        damping: Levenberg-Marquardt damping, relative to the diagonal of the normal matrix.
        margin: pixels at the border ignored.
        max_shift: a start whose refinement moves a corner further than this (normalised units) keeps its
            starting value.
        cost_clip: truncation of the residual in the selection cost (in the images' units).
        fine_stride: pixel stride of the full-resolution step; the selection cost always uses every pixel (with
            the cost strided too, close costs flipped the choice on a few frames of bikes). 2 measured the same
            mean corner error as every pixel on the skimage pairs of ``bench/bench_alignment.py``.
        loss: the M-estimator of the IRLS weights (:func:`robust_weights`); the selection cost is the same.

    Returns:
        ``(B, 3, 3)`` refined ``ref_homo_cur_norm``.
    """
    return dominant_motion_refine_with_confidence(ref_full, cur_full, ref_homo_cur_norm, iterations,
                                                  coarse_iterations, huber, damping, margin, max_shift, cost_clip,
                                                  fine_stride, loss)[0]


def dominant_motion_refine_with_confidence(ref_full: Tensor, cur_full: Tensor, ref_homo_cur_norm: Tensor,
                                           iterations: int = 1, coarse_iterations: int = 3, huber: float = 0.5,
                                           damping: float = 1e-3, margin: int = 4, max_shift: float = 0.1,
                                           cost_clip: float = 0.5, fine_stride: int = 2,
                                           loss: str = "huber") -> Tuple[Tensor, Tensor]:
    """:func:`dominant_motion_refine` and its confidence ``(B,)`` in ``[0, 1]``.

    The confidence is the share of the whole frame's overlapping pixels whose photometric residual at the chosen
    estimate is below 0.5 (the locally normalised images' units), measured on every pixel by the selection
    pass; 0 where both starts diverged. A moving object covering a share ``a`` of the frame, an occlusion or a
    wrong estimate lowers it (to at most about ``1 - a`` for a correct one).
    """
    check_loss(loss)
    num = ref_homo_cur_norm.shape[0]
    eye = torch.eye(3, dtype=ref_homo_cur_norm.dtype, device=ref_homo_cur_norm.device)
    starts = torch.cat([ref_homo_cur_norm, eye.expand(num, 3, 3)], dim=0)
    homo = starts
    # both starts share the images: they are pooled, smoothed and differentiated once
    if coarse_iterations > 0:
        homo, _, _ = _gauss_newton(F.avg_pool2d(ref_full, 2), F.avg_pool2d(cur_full, 2), homo, coarse_iterations,
                                   huber, damping, max(margin // 2, 1), starts=2, loss=loss)
    homo, cost, confidence = _gauss_newton(ref_full, cur_full, homo, iterations, huber, damping, margin, cost_clip,
                                           starts=2, stride=fine_stride, loss=loss)
    ok = _converged(starts, homo, max_shift)
    homo = torch.where(ok[:, None, None], homo, starts)
    # a start that diverged keeps its value but loses the choice (its cost was measured at the divergence);
    # where both diverge the given estimate is kept
    cost = torch.where(ok, cost, torch.full_like(cost, float("inf")))
    confidence = torch.where(ok, confidence, torch.zeros_like(confidence))
    background = cost[num:] < cost[:num]
    return (torch.where(background[:, None, None], homo[num:], homo[:num]),
            torch.where(background, confidence[num:], confidence[:num]))


def _converged(initial: Tensor, refined: Tensor, max_shift: float) -> Tensor:
    """``(B,)`` True where ``refined`` is finite and moved no corner of ``initial`` by more than ``max_shift``."""
    corners = torch.tensor([[-1.0, -1.0, 1.0], [1.0, -1.0, 1.0], [1.0, 1.0, 1.0], [-1.0, 1.0, 1.0]],
                           dtype=initial.dtype, device=initial.device)
    a = corners @ initial.transpose(1, 2)
    b = corners @ refined.transpose(1, 2)
    moved = torch.linalg.vector_norm(a[..., :2] / a[..., 2:3] - b[..., :2] / b[..., 2:3], dim=-1).amax(dim=-1)
    return torch.isfinite(refined).flatten(1).all(dim=1) & (moved <= max_shift)


class LucasKanadeRefiner(nn.Module):
    """Module form of :func:`lucas_kanade_refine` (both iteration counts 0 = off)."""

    iterations: int
    coarse_iterations: int
    huber: float
    loss: str

    def __init__(self, iterations: int = 1, coarse_iterations: int = 3, huber: float = 0.5,
                 loss: str = "huber") -> None:
        super().__init__()
        if iterations < 0 or coarse_iterations < 0:
            raise ValueError(f"iterations must be >= 0, got {iterations}, {coarse_iterations}")
        check_loss(loss)
        self.iterations = iterations
        self.coarse_iterations = coarse_iterations
        self.huber = huber
        self.loss = loss

    def forward(self, ref_prepared: Tensor, cur_prepared: Tensor, ref_homo_cur_norm: Tensor) -> Tensor:
        return lucas_kanade_refine(ref_prepared, cur_prepared, ref_homo_cur_norm, self.iterations,
                                   self.coarse_iterations, self.huber, loss=self.loss)


class DominantMotionRefiner(nn.Module):
    """Module form of :func:`dominant_motion_refine`."""

    iterations: int
    coarse_iterations: int
    huber: float
    cost_clip: float
    loss: str

    def __init__(self, iterations: int = 1, coarse_iterations: int = 3, huber: float = 0.5,
                 cost_clip: float = 0.5, loss: str = "huber") -> None:
        super().__init__()
        if iterations < 0 or coarse_iterations < 0:
            raise ValueError(f"iterations must be >= 0, got {iterations}, {coarse_iterations}")
        if cost_clip <= 0.0:
            raise ValueError(f"cost_clip must be > 0, got {cost_clip}")
        check_loss(loss)
        self.iterations = iterations
        self.coarse_iterations = coarse_iterations
        self.huber = huber
        self.cost_clip = cost_clip
        self.loss = loss

    def forward(self, ref_full: Tensor, cur_full: Tensor, ref_homo_cur_norm: Tensor) -> Tensor:
        return dominant_motion_refine(ref_full, cur_full, ref_homo_cur_norm, self.iterations,
                                      self.coarse_iterations, self.huber, cost_clip=self.cost_clip, loss=self.loss)
