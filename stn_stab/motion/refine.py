"""Direct (Lucas-Kanade / Gauss-Newton) refinement of the STN's estimate, as a differentiable layer.

The localisation network gives a robust estimate from any starting point, but regressing 8 numbers from
a 160x120 pair has a floor of about a pixel. Starting from it, a few Gauss-Newton steps on the
photometric error between ``ref`` and the warped ``cur`` reach sub-pixel accuracy (the classical
complement of a learned initialisation, as in CLKN / deep Lucas-Kanade). Each step is plain torch
(warp, gradients, an 8x8 solve), so gradients still flow back to the network.
"""

from typing import Tuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from stn_stab.geometry import normalized_from_pixel_matrix, pixel_from_normalized_matrix


def _smooth(images: Tensor) -> Tensor:
    # binomial 5-tap blur (sigma ~1 px): widens the basin of convergence and tames noise. As sums of shifted
    # slices: on single-channel images that is ~6x faster than conv2d on the CPU (oneDNN), same values.
    x = F.pad(images, [2, 2, 2, 2], mode="replicate")
    x = (x[..., :-4] + x[..., 4:] + 4.0 * (x[..., 1:-3] + x[..., 3:-1]) + 6.0 * x[..., 2:-2]) / 16.0
    return (x[..., :-4, :] + x[..., 4:, :] + 4.0 * (x[..., 1:-3, :] + x[..., 3:-1, :]) + 6.0 * x[..., 2:-2, :]) / 16.0


def _gradients(images: Tensor) -> Tuple[Tensor, Tensor]:
    x = F.pad(images, [1, 1, 1, 1], mode="replicate")
    gx = 0.5 * (x[:, :, 1:-1, 2:] - x[:, :, 1:-1, :-2])
    gy = 0.5 * (x[:, :, 2:, 1:-1] - x[:, :, :-2, 1:-1])
    return gx, gy


def _gauss_newton(ref_prepared: Tensor, cur_prepared: Tensor, ref_homo_cur_norm: Tensor, iterations: int,
                  huber: float, damping: float, margin: int, cost_clip: float = 0.0,
                  starts: int = 1, stride: int = 1) -> Tuple[Tensor, Tensor]:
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

    Returns:
        ``(B, 3, 3)`` refined ``ref_homo_cur_norm`` and its cost ``(B,)``.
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
        if scoring:
            # the last pass only scores the refined estimate
            clipped = residual.abs().clamp(max=cost_clip)
            cost = (clipped * clipped * inside).sum(dim=1) / inside.sum(dim=1).clamp_min(1.0)
            break
        wgx, wgy = warped[:, 1], warped[:, 2]
        uw = u * iw
        vw = v * iw
        # d(warped)/d(g) = gx * d(xp)/dg + gy * d(yp)/dg, one row per parameter; the last two share
        # gx * xp + gy * yp. Built row-major (B, 8, N): no zero rows, one pass over the pixels per row.
        radial = wgx * xp + wgy * yp
        jac_t = torch.stack([wgx * uw, wgx * vw, wgx * iw, wgy * uw, wgy * vw, wgy * iw,
                             -radial * uw, -radial * vw], dim=1)                   # (B, 8, N)
        abs_r = residual.abs()
        robust = torch.where(abs_r <= huber, torch.ones_like(abs_r), huber / abs_r.clamp_min(1e-12))
        weight = robust * inside
        jw_t = jac_t * weight[:, None, :]
        normal = jw_t @ jac_t.transpose(1, 2)                                      # (B, 8, 8)
        rhs = -(jw_t @ residual[..., None])                                       # (B, 8, 1)
        diag = torch.diagonal(normal, dim1=1, dim2=2)
        normal = normal + damping * torch.diag_embed(diag) + 1e-6 * eye8
        step = torch.linalg.solve(normal, rhs).squeeze(-1)
        delta = torch.cat([step, torch.zeros_like(step[:, :1])], dim=1).reshape(-1, 3, 3)
        cur_homo_ref = cur_homo_ref + delta
    return norm_from_pix @ torch.linalg.inv(cur_homo_ref) @ pix_from_norm, cost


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
                        fine_stride: int = 2, coarse_stride: int = 2) -> Tensor:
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
            same mean corner error on 300 skimage pairs per condition (0.422 / 0.712 / 0.517 / 0.453 px
            against 0.421 / 0.718 / 0.517 / 0.452 px with every pixel; clean / dark / blurred / low contrast)
            at about half the refinement's time.
        coarse_stride: the same for the half-resolution steps. 2 measured 0.401 / 0.710 / 0.498 / 0.434 px on
            600 other skimage pairs per condition (seed 1), against 0.400 / 0.714 / 0.498 / 0.425 px with every
            pixel, and took 35 % less of the refinement's time (batches of 32 pairs, 2 cores).

    Returns:
        ``(B, 3, 3)`` refined ``ref_homo_cur_norm``.
    """
    homo = ref_homo_cur_norm
    if coarse_iterations + iterations == 0:
        return homo
    if coarse_iterations > 0:
        homo, _ = _gauss_newton(F.avg_pool2d(ref_prepared, 2), F.avg_pool2d(cur_prepared, 2), homo,
                                coarse_iterations, huber, damping, max(margin // 2, 1), stride=coarse_stride)
    if iterations > 0:
        homo, _ = _gauss_newton(ref_prepared, cur_prepared, homo, iterations, huber, damping, margin,
                                stride=fine_stride)
    return _keep_if_diverged(ref_homo_cur_norm, homo, max_shift)


def dominant_motion_refine(ref_full: Tensor, cur_full: Tensor, ref_homo_cur_norm: Tensor, iterations: int = 1,
                           coarse_iterations: int = 3, huber: float = 0.5, damping: float = 1e-3, margin: int = 4,
                           max_shift: float = 0.1, cost_clip: float = 0.5,
                           fine_stride: int = 2) -> Tensor:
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
            the cost strided too, close costs flipped the choice on 2 frames of bikes). 2 measured the same mean
            corner error on 300 skimage pairs per condition (0.207 / 0.650 / 0.205 / 0.244 px against 0.207 /
            0.648 / 0.204 / 0.243 px with every pixel; clean / dark / blurred / low contrast).

    Returns:
        ``(B, 3, 3)`` refined ``ref_homo_cur_norm``.
    """
    num = ref_homo_cur_norm.shape[0]
    eye = torch.eye(3, dtype=ref_homo_cur_norm.dtype, device=ref_homo_cur_norm.device)
    starts = torch.cat([ref_homo_cur_norm, eye.expand(num, 3, 3)], dim=0)
    homo = starts
    # both starts share the images: they are pooled, smoothed and differentiated once
    if coarse_iterations > 0:
        homo, _ = _gauss_newton(F.avg_pool2d(ref_full, 2), F.avg_pool2d(cur_full, 2), homo, coarse_iterations,
                                huber, damping, max(margin // 2, 1), starts=2)
    homo, cost = _gauss_newton(ref_full, cur_full, homo, iterations, huber, damping, margin, cost_clip, starts=2,
                               stride=fine_stride)
    ok = _converged(starts, homo, max_shift)
    homo = torch.where(ok[:, None, None], homo, starts)
    # a start that diverged keeps its value but loses the choice (its cost was measured at the divergence);
    # where both diverge the given estimate is kept
    cost = torch.where(ok, cost, torch.full_like(cost, float("inf")))
    background = cost[num:] < cost[:num]
    return torch.where(background[:, None, None], homo[num:], homo[:num])


def _keep_if_diverged(initial: Tensor, refined: Tensor, max_shift: float) -> Tensor:
    """Fall back to ``initial`` where refinement blew up (non-finite) or moved a corner by > ``max_shift``
    normalised units: Gauss-Newton can run away on textureless or occluded pairs; the network cannot."""
    ok = _converged(initial, refined, max_shift)
    return torch.where(ok[:, None, None], refined, initial)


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

    def __init__(self, iterations: int = 1, coarse_iterations: int = 3, huber: float = 0.5) -> None:
        super().__init__()
        if iterations < 0 or coarse_iterations < 0:
            raise ValueError(f"iterations must be >= 0, got {iterations}, {coarse_iterations}")
        self.iterations = iterations
        self.coarse_iterations = coarse_iterations
        self.huber = huber

    def forward(self, ref_prepared: Tensor, cur_prepared: Tensor, ref_homo_cur_norm: Tensor) -> Tensor:
        return lucas_kanade_refine(ref_prepared, cur_prepared, ref_homo_cur_norm, self.iterations,
                                   self.coarse_iterations, self.huber)


class DominantMotionRefiner(nn.Module):
    """Module form of :func:`dominant_motion_refine`."""

    iterations: int
    coarse_iterations: int
    huber: float
    cost_clip: float

    def __init__(self, iterations: int = 1, coarse_iterations: int = 3, huber: float = 0.5,
                 cost_clip: float = 0.5) -> None:
        super().__init__()
        if iterations < 0 or coarse_iterations < 0:
            raise ValueError(f"iterations must be >= 0, got {iterations}, {coarse_iterations}")
        if cost_clip <= 0.0:
            raise ValueError(f"cost_clip must be > 0, got {cost_clip}")
        self.iterations = iterations
        self.coarse_iterations = coarse_iterations
        self.huber = huber
        self.cost_clip = cost_clip

    def forward(self, ref_full: Tensor, cur_full: Tensor, ref_homo_cur_norm: Tensor) -> Tensor:
        return dominant_motion_refine(ref_full, cur_full, ref_homo_cur_norm, self.iterations,
                                      self.coarse_iterations, self.huber, cost_clip=self.cost_clip)
