"""L1-optimal camera paths inside the crop budget (Grundmann, Kwatra & Essa, "Auto-Directed Video Stabilization
with Robust L1 Optimal Camera Paths", CVPR 2011).

The problem. ``C_t`` is the camera path (``first_homo_cur``, frame ``t`` to frame 0), projected onto the path
model (translation or similarity). The planner looks for a smooth path ``P_t`` (``first_homo_stable``) that

    minimises  w1 |D P|_1 + w2 |D^2 P|_1 + w3 |D^3 P|_1  (+ w0 |P - C|_1, a tie-breaker, below)

with ``D`` the difference over frames, so that the optimum is made of still segments (``D P = 0``), constant
velocity (``D^2 P = 0``) and short eased transitions between them, subject to

* **inclusion**: the update ``B_t = C_t^-1 P_t`` (``cur_homo_stable``, the inverse of the correction) maps the
  four corners of the crop window into frame ``t`` (pixel centres ``[0, W - 1] x [0, H - 1]``). The window is
  convex and ``B_t`` is affine, so then every output pixel samples inside the frame: no black border. With
  ``P_t`` linear in its parameters (``[[a, -b, x], [b, a, y]]`` about the image centre) and ``C_t`` known,
  ``B_t`` is linear in them, and so are these constraints (the paper's formulation);
* **proximity**: the correction's zoom and rotation stay small: the linear part of ``B_t``,
  ``[[a, -b], [b, a]]``, has ``|a - 1| <= max_zoom`` and ``|b| <= max_rotation`` (the paper's bounds on the
  update's affine part; ``b`` is ``sin`` of the rotation times the scale).

As in the paper, the absolute values become slack variables ``e_k >= |D^k P|`` and the whole is a linear
programme, solved by HiGHS (``scipy.optimize.linprog(method="highs")``) with sparse constraint matrices. The
differences are taken of ``P`` itself in frame 0's coordinates; the paper takes them in frame ``t``'s
(``C_t^-1 (P_{t+1} - P_t)``, linearised). Both are linear; on a translation path they are equal.

Units: the path's translations are pixels; its ``a``, ``b`` are weighted by the half-diagonal of the frame, so
every term is about the pixels a frame corner moves.

The tie-breaker ``w0 |P - C|`` (default small): L1 optima are not unique (any constant inside every frame's
band is optimal for a still camera), and the solver returns a vertex, i.e. a path that touches the crop's
edge. Among equally smooth paths the tie-breaker takes the one that moves the frames least, which keeps the
next window's start away from the edge.

Long videos are solved in overlapping windows of ``window`` frames: each window's first three frames are fixed
to the previous window's solution (the third difference reaches three frames back), its last ``overlap``
frames are solved again by the next window. Time and memory grow linearly with the length.

Feasibility: following the camera (``P = C``, ``B = I``) satisfies every constraint for any crop ratio in
``[0, 1)`` and any non-negative bounds, so the programme is never infeasible. At ``crop_ratio = 0`` it is the
only solution of the translation model (no stabilisation); the similarity model can still zoom in by up to
``max_zoom`` to make room. A window where HiGHS stops without an optimum (a time limit, a numerical
failure) raises :class:`L1PlanError`, or, with ``on_failure="follow"``, follows the camera over that window's
new frames with a ``RuntimeWarning`` (still no border: ``B = I``).

Differentiability: the programme is solved outside the autograd graph. The corrections ``P^-1 C`` are
differentiable in the motion through ``C`` with ``P`` held constant (the solution's own dependence on the
motion is not), and the warp stays differentiable in the frames. Not scriptable (TorchScript) nor exportable
(``torch.export``): :class:`L1OptimalPlanner` says so with :class:`L1ExportError`.
"""

import math
import warnings
from typing import List, Optional, Sequence, Tuple

import numpy as np
import torch
from torch import Tensor, nn

from stn_stab.planning.camera_path import accumulate_path, path_from_homographies
from stn_stab.planning.path_smoothing import corrections_from_paths
from stn_stab.synthesis.crop import crop_box

#: path models the planner takes (their inclusion constraints are linear)
L1_MODELS: List[str] = ["translation", "similarity"]
#: ``(w1, w2, w3)`` of the paper: velocity, acceleration, jerk
DEFAULT_WEIGHTS: Tuple[float, float, float] = (10.0, 1.0, 100.0)
#: weight of ``|P - C|`` (px), the tie-breaker
DEFAULT_TIE_WEIGHT = 1e-4
#: the paper's bounds on the update's affine part (0.9 <= a <= 1.1, -0.1 <= b <= 0.1)
DEFAULT_MAX_ZOOM = 0.1
DEFAULT_MAX_ROTATION = 0.1
#: frames per programme, and frames of each window solved again by the next one
DEFAULT_WINDOW = 240
DEFAULT_OVERLAP = 60
#: highest difference order, hence the frames fixed at the start of every window after the first
ORDER = 3
ON_FAILURE: List[str] = ["raise", "follow"]

# coefficients of the k-th forward difference
_DIFFERENCES = {1: (-1.0, 1.0), 2: (1.0, -2.0, 1.0), 3: (-1.0, 3.0, -3.0, 1.0)}


class L1PlanError(RuntimeError):
    """HiGHS returned no optimal solution for a window of the L1 programme."""


class L1ExportError(ValueError):
    """The L1 planner solves a linear programme in SciPy: it cannot be scripted or exported."""


def _check_options(model: str, crop_ratio: float, weights: Sequence[float], max_zoom: float, max_rotation: float,
                   window: int, overlap: int, tie_weight: float, on_failure: str) -> None:
    if model not in L1_MODELS:
        raise ValueError(f"model must be one of {L1_MODELS}, got {model!r}")
    if not 0.0 <= crop_ratio < 1.0:
        raise ValueError(f"crop_ratio must be in [0, 1), got {crop_ratio}")
    if len(weights) != 3 or not all(math.isfinite(w) and w >= 0.0 for w in weights) or sum(weights) <= 0.0:
        raise ValueError(f"weights must be three finite values >= 0, not all 0, got {tuple(weights)}")
    if not (math.isfinite(max_zoom) and 0.0 <= max_zoom < 1.0):
        raise ValueError(f"max_zoom must be in [0, 1), got {max_zoom}")
    if not (math.isfinite(max_rotation) and 0.0 <= max_rotation < 1.0):
        raise ValueError(f"max_rotation must be in [0, 1), got {max_rotation}")
    if not (math.isfinite(tie_weight) and tie_weight >= 0.0):
        raise ValueError(f"tie_weight must be finite and >= 0, got {tie_weight}")
    if isinstance(overlap, bool) or not isinstance(overlap, int) or overlap < 0:
        raise ValueError(f"overlap must be an int >= 0, got {overlap!r}")
    if isinstance(window, bool) or not isinstance(window, int) or window <= overlap + ORDER:
        raise ValueError(f"window must be an int > overlap + {ORDER} = {overlap + ORDER}, got {window!r}")
    if on_failure not in ON_FAILURE:
        raise ValueError(f"on_failure must be one of {ON_FAILURE}, got {on_failure!r}")


def _linear_params(path: Tensor, model: str) -> np.ndarray:
    """``(T, n)`` float64 parameters in which ``P`` is linear: ``(x, y)``, or ``(a, b, x, y)`` of the similarity
    ``[[a, -b, x], [b, a, y]]`` about the image centre, from a model path (:func:`path_from_homographies`)."""
    values = path.detach().to(device="cpu", dtype=torch.float64).numpy()
    if model == "translation":
        return values.copy()
    scale = np.exp(values[:, 0])
    return np.stack([scale * np.cos(values[:, 1]), scale * np.sin(values[:, 1]), values[:, 2], values[:, 3]], axis=1)


def _model_path(params: np.ndarray, model: str) -> np.ndarray:
    """Inverse of :func:`_linear_params`."""
    if model == "translation":
        return params
    a, b = params[:, 0], params[:, 1]
    return np.stack([0.5 * np.log(a * a + b * b), np.arctan2(b, a), params[:, 2], params[:, 3]], axis=1)


def _difference_rows(num: int, order: int) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """COO ``(rows, cols, values)`` of the ``(num - order, num)`` difference matrix of ``order``."""
    coefficients = _DIFFERENCES[order]
    count = num - order
    rows = np.repeat(np.arange(count), len(coefficients))
    cols = (np.arange(count)[:, None] + np.arange(len(coefficients))[None, :]).reshape(-1)
    values = np.tile(np.asarray(coefficients), count)
    return rows, cols, values


class _Geometry:
    """The crop window's corners (about the centre) and the frame's half extents, for the inclusion rows."""

    def __init__(self, height: int, width: int, crop_ratio: float) -> None:
        top, left, out_h, out_w = crop_box(height, width, crop_ratio, True)
        self.cx, self.cy = (width - 1) / 2.0, (height - 1) / 2.0
        # translation bounds of B's shift (px): the window [left, left + out_w - 1] moved by it stays in [0, W - 1]
        self.shift_low = np.array([-left, -top], dtype=np.float64)
        self.shift_high = np.array([width - left - out_w, height - top - out_h], dtype=np.float64)
        xs = (left - self.cx, left + out_w - 1 - self.cx)
        ys = (top - self.cy, top + out_h - 1 - self.cy)
        self.corners = np.array([[xs[0], ys[0]], [xs[1], ys[0]], [xs[1], ys[1]], [xs[0], ys[1]]])
        self.half_diagonal = math.hypot(self.cx, self.cy)


def _solve_window(camera: np.ndarray, fixed: np.ndarray, model: str, geometry: _Geometry,
                  weights: Sequence[float], tie_weight: float, max_zoom: float, max_rotation: float,
                  time_limit: Optional[float], axes: Sequence[int] = (0, 1)) -> Optional[np.ndarray]:
    """The offsets ``u = P - C`` ``(N, n)`` of one window, or ``None`` where HiGHS found no optimum.

    The programme in equality form, which HiGHS solves several times faster than the paper's pairs of
    inequalities ``-e <= D^k P <= e``: every absolute value is a difference of two non-negative variables,
    ``D^k (C + u) = e+ - e-`` with cost ``w_k (e+ + e-)`` (one row per term instead of two), the offsets too
    (``u = u+ - u-``, cost ``w0 (u+ + u-)``: the tie-breaker without rows), and every two-sided linear bound
    ``lo <= g . u <= hi`` is one row ``g . u - s = 0`` with the bounds on the new variable ``s``.

    Args:
        camera: ``(N, n)`` linear parameters of ``C`` over the window.
        fixed: ``(F, n)`` offsets of the window's first ``F`` frames, kept as they are.
        axes: for translation, the axes (0: x, 1: y) of ``camera``'s columns.
    """
    num, dims = camera.shape
    num_fixed = fixed.shape[0]
    # every parameter's unit: px for translations, the half-diagonal (px of corner motion) for a and b; the
    # variables are in these units (u * unit), which also keeps the programme well scaled for the solver
    unit = np.ones(dims) if model == "translation" else np.array([geometry.half_diagonal] * 2 + [1.0, 1.0])
    builder = _Programme()
    # u = u+ - u-: columns [0, dims * num) and [dims * num, 2 * dims * num), parameter-major (j * num + t)
    tie = np.full(dims * num, tie_weight)
    low_u = np.full(dims * num, -np.inf)
    high_u = np.full(dims * num, np.inf)
    if model == "translation":
        # B_t = translation by u_t: the window moved by u_t stays inside the frame
        low_u = np.repeat(geometry.shift_low[list(axes)], num)
        high_u = np.repeat(geometry.shift_high[list(axes)], num)
    fixed_cols = (np.arange(dims)[:, None] * num + np.arange(num_fixed)[None, :]).reshape(-1)
    fixed_values = (fixed * unit).T.reshape(-1)
    low_u[fixed_cols] = fixed_values
    high_u[fixed_cols] = fixed_values
    tie[fixed_cols] = 0.0
    plus = builder.variables(tie, np.maximum(low_u, 0.0), np.maximum(high_u, 0.0))
    minus = builder.variables(tie, np.maximum(-high_u, 0.0), np.maximum(-low_u, 0.0))

    def u_terms(rows: np.ndarray, cols: np.ndarray, values: np.ndarray) -> None:
        # values are the coefficients of u (not of u * unit)
        scaled = values / unit[cols // num]
        builder.entries(rows, plus + cols, scaled)
        builder.entries(rows, minus + cols, -scaled)

    # D^k u - e+ + e- = -D^k C
    for order, weight in zip((1, 2, 3), weights, strict=True):
        count = num - order
        if weight <= 0.0 or count <= 0:
            continue
        d_rows, d_cols, d_vals = _difference_rows(num, order)
        diff_camera = np.diff(camera, n=order, axis=0).T  # (dims, count), the coefficients of _DIFFERENCES
        cost = np.full(dims * count, weight)
        e_plus = builder.variables(cost, 0.0, np.inf)
        e_minus = builder.variables(cost, 0.0, np.inf)
        for j in range(dims):
            rows = builder.rows(-unit[j] * diff_camera[j])
            u_terms(rows[d_rows], j * num + d_cols, unit[j] * d_vals)
            builder.entries(rows, e_plus + j * count + np.arange(count), -np.ones(count))
            builder.entries(rows, e_minus + j * count + np.arange(count), np.ones(count))
    free = np.arange(num_fixed, num)
    if model == "similarity" and free.size > 0:
        _similarity_rows(camera[free], free, num, geometry, max_zoom, max_rotation, builder, u_terms)
    result = builder.solve(time_limit)
    if result is None:
        return None
    return (result[plus:plus + dims * num] - result[minus:minus + dims * num]).reshape(dims, num).T / unit


class _Programme:
    """Collects a sparse equality-form linear programme: ``min c.x``, ``A x = b``, ``lo <= x <= hi``."""

    def __init__(self) -> None:
        self.cost: List[np.ndarray] = []
        self.low: List[np.ndarray] = []
        self.high: List[np.ndarray] = []
        self.row_index: List[np.ndarray] = []
        self.col_index: List[np.ndarray] = []
        self.values: List[np.ndarray] = []
        self.rhs: List[np.ndarray] = []
        self.num_vars = 0
        self.num_rows = 0

    def variables(self, cost: np.ndarray, low, high) -> int:
        """New variables with these costs and bounds; returns the first one's column."""
        start = self.num_vars
        self.num_vars += cost.size
        self.cost.append(cost)
        self.low.append(np.broadcast_to(np.asarray(low, dtype=np.float64), cost.shape))
        self.high.append(np.broadcast_to(np.asarray(high, dtype=np.float64), cost.shape))
        return start

    def rows(self, rhs: np.ndarray) -> np.ndarray:
        """New rows with these right-hand sides; returns their indices."""
        index = self.num_rows + np.arange(rhs.size)
        self.num_rows += rhs.size
        self.rhs.append(rhs)
        return index

    def entries(self, rows: np.ndarray, cols: np.ndarray, values: np.ndarray) -> None:
        self.row_index.append(rows)
        self.col_index.append(cols)
        self.values.append(values)

    def solve(self, time_limit: Optional[float]) -> Optional[np.ndarray]:
        # imported here: scipy.optimize takes a second or more to import, and only the L1 systems need it
        from scipy import sparse
        from scipy.optimize import linprog

        matrix = sparse.csr_matrix(
            (np.concatenate(self.values), (np.concatenate(self.row_index), np.concatenate(self.col_index))),
            shape=(self.num_rows, self.num_vars))
        bounds = np.stack([np.concatenate(self.low), np.concatenate(self.high)], axis=1)
        options = {} if time_limit is None else {"time_limit": time_limit}
        result = linprog(np.concatenate(self.cost), A_eq=matrix, b_eq=np.concatenate(self.rhs), bounds=bounds,
                         method="highs", options=options)
        if result.status != 0 or result.x is None:
            return None
        return result.x


def _similarity_rows(camera: np.ndarray, frames: np.ndarray, num: int, geometry: _Geometry, max_zoom: float,
                     max_rotation: float, builder: _Programme, u_terms) -> None:
    """Add the inclusion and zoom / rotation bounds of the similarity model for ``frames``.

    With ``C = [[ca, -cb, cx], [cb, ca, cy]]``, ``P = C + U`` and ``n = ca^2 + cb^2``, a crop corner ``q`` lands
    at ``B q = q + C_lin^-1 (U_lin q + u_shift)`` in frame ``t`` (about its centre), linear in
    ``u = (ua, ub, ux, uy)``; ``B``'s linear part is ``I + C_lin^-1 U_lin``.
    """
    ca, cb = camera[:, 0], camera[:, 1]
    norm = ca * ca + cb * cb
    count = frames.size

    def bounded(coefficients: List[np.ndarray], low: float, high: float) -> None:
        # low <= coefficients . u <= high, as coefficients . u - s = 0 with low <= s <= high
        rows = builder.rows(np.zeros(count))
        for j, coefficient in enumerate(coefficients):
            if isinstance(coefficient, np.ndarray):
                u_terms(rows, j * num + frames, coefficient)
        s = builder.variables(np.zeros(count), low, high)
        builder.entries(rows, s + np.arange(count), -np.ones(count))

    for qx, qy in geometry.corners:
        # x, then y of B q - q; B q inside [-cx, cx] x [-cy, cy]
        bounded([(ca * qx + cb * qy) / norm, (cb * qx - ca * qy) / norm, ca / norm, cb / norm],
                -geometry.cx - qx, geometry.cx - qx)
        bounded([(ca * qy - cb * qx) / norm, (ca * qx + cb * qy) / norm, -cb / norm, ca / norm],
                -geometry.cy - qy, geometry.cy - qy)
    bounded([ca / norm, cb / norm, None, None], -max_zoom, max_zoom)          # a - 1 of B
    bounded([-cb / norm, ca / norm, None, None], -max_rotation, max_rotation)  # b of B


def l1_optimal_path(path: Tensor, model: str, height: int, width: int, crop_ratio: float = 0.1,
                    weights: Sequence[float] = DEFAULT_WEIGHTS, max_zoom: float = DEFAULT_MAX_ZOOM,
                    max_rotation: float = DEFAULT_MAX_ROTATION, window: int = DEFAULT_WINDOW,
                    overlap: int = DEFAULT_OVERLAP, tie_weight: float = DEFAULT_TIE_WEIGHT,
                    on_failure: str = "raise", time_limit: Optional[float] = None) -> Tensor:
    """The L1-optimal smooth path ``P`` for the camera path ``C``, both as model trajectories.

    Args:
        path: ``(T, P)`` the camera path ``C`` (:func:`~stn_stab.planning.camera_path.path_from_homographies`
            with ``model``): ``(x, y)`` px for translation, ``(log scale, angle, x, y)`` for similarity.
        model: ``"translation"`` or ``"similarity"``.
        height: frame height in pixels.
        width: frame width in pixels.
        crop_ratio: the border crop the output gets (as :class:`~stn_stab.stabilizer.StabilizerModule`).
        weights: ``(w1, w2, w3)`` of the first, second and third differences.
        max_zoom: bound on ``|a - 1|`` of the update ``B = C^-1 P`` (similarity only).
        max_rotation: bound on ``|b|`` of ``B`` (about the sine of its rotation; similarity only).
        window: frames per linear programme.
        overlap: frames of each window solved again by the next.
        tie_weight: weight of ``|P - C|`` (px), the tie-breaker of the module docstring.
        on_failure: ``"raise"`` (:class:`L1PlanError`) or ``"follow"`` (follow the camera over the window's new
            frames, with a warning) where HiGHS returns no optimum.
        time_limit: seconds HiGHS may take per window (default none).

    Returns:
        ``(T, P)`` float64 on ``path``'s device: the smooth path ``P``, detached.

    Raises:
        ValueError: bad options or a path that is not ``(T, P)`` and finite.
        L1PlanError: a window without an optimum, with ``on_failure="raise"``.
    """
    _check_options(model, crop_ratio, weights, max_zoom, max_rotation, window, overlap, tie_weight, on_failure)
    dims = 2 if model == "translation" else 4
    if path.dim() != 2 or path.shape[1] != dims:
        raise ValueError(f"a {model} path must be (T, {dims}), got {list(path.shape)}")
    if not bool(torch.isfinite(path).all()):
        raise ValueError("path contains NaN or inf")
    camera = _linear_params(path, model)
    num = camera.shape[0]
    geometry = _Geometry(height, width, crop_ratio)
    offsets = np.zeros_like(camera)
    done = 0
    while done < num:
        start = max(0, done - ORDER)
        stop = min(num, start + window)
        keep = stop if stop == num else max(done + 1, stop - overlap)
        if model == "translation":
            # x and y are independent programmes: two of half the size solve faster than one
            parts = [_solve_window(camera[start:stop, [j]], offsets[start:done, [j]], model, geometry, weights,
                                   tie_weight, max_zoom, max_rotation, time_limit, axes=[j]) for j in (0, 1)]
            solved = None if any(part is None for part in parts) else np.concatenate(parts, axis=1)
        else:
            solved = _solve_window(camera[start:stop], offsets[start:done], model, geometry, weights, tie_weight,
                                   max_zoom, max_rotation, time_limit)
        if solved is None:
            if on_failure == "raise":
                raise L1PlanError(f"HiGHS found no optimal L1 path for frames {start}..{stop - 1} "
                                  "(time limit or numerical trouble); on_failure='follow' follows the camera there")
            warnings.warn(f"no optimal L1 path for frames {done}..{keep - 1}: they follow the camera (no "
                          "stabilisation there)", RuntimeWarning, stacklevel=2)
            solved = np.zeros((stop - start, dims))
        offsets[done:keep] = solved[done - start:keep - start]
        done = keep
    smooth = _model_path(camera + offsets, model)
    return torch.from_numpy(smooth).to(device=path.device)


def plan_l1_optimal(prev_homo_cur: Tensor, model: str, height: int, width: int, crop_ratio: float = 0.1,
                    **options) -> Tensor:
    """Corrections ``stable_homo_cur`` ``(T, 3, 3)`` onto the L1-optimal path, from motion ``(T - 1, 3, 3)``.

    ``options`` are :func:`l1_optimal_path`'s. The camera path is accumulated and projected onto ``model``;
    the corrections ``P^-1 C`` keep the graph of ``C`` (``P`` is a constant), in ``prev_homo_cur``'s dtype.
    """
    first_homo_cur = accumulate_path(prev_homo_cur)
    path = path_from_homographies(first_homo_cur, model, height, width)                     # C
    smooth = l1_optimal_path(path, model, height, width, crop_ratio, **options).to(path.dtype)  # P
    return corrections_from_paths(path, smooth, model, height, width)


class L1OptimalPlanner(nn.Module):
    """Plan corrections onto the L1-optimal camera path that the crop budget allows (:func:`l1_optimal_path`).

    Plugs into :class:`~stn_stab.stabilizer.StabilizerModule` like
    :class:`~stn_stab.planning.PathSmoothingPlanner` (lag-1 motion in, corrections out); give both the same
    ``crop_ratio``, since the inclusion constraints are the module's crop window. Offline: the whole path is
    planned at once. Runs in eager mode only (the programme is solved by SciPy).

    Args:
        model: ``"translation"`` or ``"similarity"``.
        crop_ratio: the border crop of the output, in ``[0, 1)``.
        weights, max_zoom, max_rotation, window, overlap, tie_weight, on_failure: :func:`l1_optimal_path`'s.

    Raises:
        ValueError: bad options.
    """

    lags: List[int]

    def __init__(self, model: str = "similarity", crop_ratio: float = 0.1,
                 weights: Sequence[float] = DEFAULT_WEIGHTS, max_zoom: float = DEFAULT_MAX_ZOOM,
                 max_rotation: float = DEFAULT_MAX_ROTATION, window: int = DEFAULT_WINDOW,
                 overlap: int = DEFAULT_OVERLAP, tie_weight: float = DEFAULT_TIE_WEIGHT,
                 on_failure: str = "raise") -> None:
        super().__init__()
        weights = tuple(float(w) for w in weights)
        _check_options(model, crop_ratio, weights, max_zoom, max_rotation, window, overlap, tie_weight, on_failure)
        self.model = model
        self.crop_ratio = float(crop_ratio)
        self.weights = weights
        self.max_zoom = float(max_zoom)
        self.max_rotation = float(max_rotation)
        self.window = window
        self.overlap = overlap
        self.tie_weight = float(tie_weight)
        self.on_failure = on_failure
        self.lags = [1]

    def extra_repr(self) -> str:
        return f"model={self.model}, crop_ratio={self.crop_ratio:g}, weights={self.weights}"

    def __prepare_scriptable__(self) -> nn.Module:
        # torch.jit.script calls this on every submodule first: a clear error instead of a compiler trace
        raise L1ExportError("the L1 planner solves a linear programme with SciPy and cannot be scripted or "
                            "exported; use a *-filter method for TorchScript / torch.export")

    def forward(self, past_homo_cur: Tensor, valid: Tensor, height: int, width: int) -> Tensor:
        """Corrections ``stable_homo_cur`` ``(T, 3, 3)``.

        Args:
            past_homo_cur: ``(T, 1, 3, 3)`` motion to the previous frame (row 0 unused).
            valid: ``(T, 1)`` validity mask (unused: row 0 is the only invalid one).
            height: frame height in pixels.
            width: frame width in pixels.

        Raises:
            L1ExportError: under ``torch.export``.
        """
        if torch.compiler.is_exporting():
            self.__prepare_scriptable__()
        return plan_l1_optimal(past_homo_cur[1:, 0], self.model, height, width, self.crop_ratio,
                               weights=self.weights, max_zoom=self.max_zoom, max_rotation=self.max_rotation,
                               window=self.window, overlap=self.overlap, tie_weight=self.tie_weight,
                               on_failure=self.on_failure)


__all__ = ["DEFAULT_WEIGHTS", "L1_MODELS", "L1ExportError", "L1OptimalPlanner", "L1PlanError", "l1_optimal_path",
           "plan_l1_optimal"]
