"""Export a stabiliser for other applications: TorchScript, ``torch.export`` and ONNX, each loadable without stn_stab.

Three formats, one :class:`~stn_stab.stabilizer.StabilizerModule` (see ``docs/embedding.md`` for which to use):

- :func:`export_torchscript` (``.pt``): ``torch.jit.load(path)(video)`` for any ``(T, 3, H, W)``; also from C++.
- :func:`export_program` (``.pt2``): ``torch.export.load(path).module()(video)``, a graph specialised to one clip
  shape (below); saved without the example input that ``torch.export.save`` would otherwise store with it.
- :func:`export_onnx` (``.onnx``): for onnxruntime and other ONNX runtimes; the same shape rule. Needs the
  ``[onnx]`` extra (``onnx``, ``onnxscript``; ``onnxruntime`` to run it).

Why the ``torch.export`` and ONNX graphs have a fixed ``(T, H, W)``: several steps choose their work from the
shape with Python arithmetic, which ``torch.export`` must turn into constants: the network's 4:3 centre crop
and the border crop round pixel counts (``W`` and ``H``), and the keyframe schedule, the pair batching and the
path filters' impulse responses are Python lists and loops over ``T``. Exporting with ``torch.export.Dim`` for
those axes fails with "marked as dynamic but your code specialized it". Feed these graphs fixed-length windows,
or use TorchScript, which keeps the Python control flow and takes any shape.

The frame rate is fixed in every format (the path filters' cut-offs are in Hz): pass the video's ``fps``.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import warnings
from typing import Iterator, Optional, Tuple

import torch
from torch import Tensor

from stn_stab.catalogue import DEFAULT_KEYFRAME_INTERVAL, DEFAULT_LAG_MOTION
from stn_stab.motion.estimator import MotionEstimator
from stn_stab.stabilizer import StabilizerModule
from stn_stab.systems import DEFAULT_METHOD, build_stabilizer, uses_full_frame

__all__ = ["build_for_export", "example_video", "export_onnx", "export_program", "export_torchscript"]


def build_for_export(fps: float, method: str = DEFAULT_METHOD, filter_name: Optional[str] = None,
                     level: Optional[float] = None, crop_ratio: float = 0.1, refine_iterations: int = 0,
                     weights: Optional[str] = None, lag_motion: str = DEFAULT_LAG_MOTION,
                     keyframe_interval: int = DEFAULT_KEYFRAME_INTERVAL, still_camera: str = "auto",
                     cutoff_hz: Optional[float] = None, window_s: Optional[float] = None) -> StabilizerModule:
    """The named stabiliser with the shipped (or ``weights``) network, in eval mode, for video at ``fps``.

    Arguments as :func:`stn_stab.systems.build_stabilizer` and
    :meth:`stn_stab.motion.estimator.MotionEstimator.pretrained`.
    """
    estimator = MotionEstimator.pretrained(refine_iterations=refine_iterations, weights=weights,
                                           full_frame=uses_full_frame(method), keyframe_interval=keyframe_interval)
    module = build_stabilizer(method, filter_name, level, fps=fps, estimator=estimator, crop_ratio=crop_ratio,
                              lag_motion=lag_motion, still_camera=still_camera, cutoff_hz=cutoff_hz,
                              window_s=window_s)
    return module.eval()


def example_video(num_frames: int, height: int, width: int) -> Tensor:
    """A seeded random clip ``(num_frames, 3, height, width)`` to trace an export with."""
    if num_frames < 2:
        raise ValueError(f"the clip length must be >= 2 frames, got {num_frames}")
    if height < 16 or width < 16:
        raise ValueError(f"the frame size must be at least 16x16, got {width}x{height}")
    return torch.rand(num_frames, 3, height, width, generator=torch.Generator().manual_seed(0))


def export_torchscript(module: StabilizerModule, path: str) -> torch.jit.ScriptModule:
    """Script ``module`` and save it to ``path`` atomically. Returns the scripted module."""
    _check_folder(path)
    with warnings.catch_warnings():
        # torch deprecates TorchScript; the file is still the one format that takes any clip shape
        warnings.simplefilter("ignore", FutureWarning)
        scripted = torch.jit.script(module.eval())
        _save_atomic(path, scripted.save)
    return scripted


def export_program(module: StabilizerModule, path: str, shape: Tuple[int, int, int]) -> torch.export.ExportedProgram:
    """``torch.export`` ``module`` for clips of ``shape = (T, H, W)`` and save it to ``path`` (a ``.pt2``).

    The file holds the graph, the weights and the constants, not the example clip it was traced with (which
    ``torch.export.save`` stores by default: a whole clip of raw frames, most of the file; docs/embedding.md).

    Returns:
        The exported program; ``program.module()(video)`` runs it.
    """
    _check_folder(path)
    program = _export(module, shape)
    program.example_inputs = None
    _save_atomic(path, lambda tmp: torch.export.save(program, tmp))
    return program


def export_onnx(module: StabilizerModule, path: str, shape: Tuple[int, int, int], opset: Optional[int] = None) -> None:
    """Export ``module`` for clips of ``shape = (T, H, W)`` to ONNX (``torch.onnx.export(dynamo=True)``).

    The graph takes one input, ``video`` ``(T, 3, H, W)`` float32 in [0, 1], and returns ``stable``
    ``(T, 3, H', W')``. ONNX has no linear solver: the small systems of the homography fit and the Gauss-Newton
    refinement are traced as Gauss-Jordan elimination (:func:`onnx_friendly_linalg`).

    Raises:
        ImportError: ``onnx`` / ``onnxscript`` are not installed (``pip install "stn_stab[onnx]"``).
    """
    for name in ("onnx", "onnxscript"):
        try:
            __import__(name)
        except ImportError as err:
            raise ImportError(f"ONNX export needs {name}: pip install \"stn_stab[onnx]\"") from err
    _check_folder(path)
    with onnx_friendly_linalg():
        program = _export(module, shape)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", (FutureWarning, DeprecationWarning))
        onnx_program = torch.onnx.export(program, dynamo=True, input_names=["video"], output_names=["stable"],
                                         opset_version=opset, verbose=False)
    _save_atomic(path, onnx_program.save)


def solve_gauss_jordan(a: Tensor, b: Tensor) -> Tensor:
    """``torch.linalg.solve(a, b)`` by Gauss-Jordan elimination with partial pivoting, in elementwise, gather
    and argmax operations only (no data-dependent control flow), so that it exports to ONNX.

    Args:
        a: ``(..., n, n)``, with a static ``n`` (it is unrolled).
        b: ``(..., n)`` or ``(..., n, k)``, broadcastable against ``a``'s batch.

    Returns:
        ``x`` with ``a @ x = b``, ``b``'s shape (batch broadcast).
    """
    vector = b.dim() == a.dim() - 1
    rhs = b.unsqueeze(-1) if vector else b
    n = a.shape[-1]
    batch = torch.broadcast_shapes(a.shape[:-2], rhs.shape[:-2])
    aug = torch.cat([a.expand(*batch, n, n), rhs.expand(*batch, n, rhs.shape[-1])], -1)
    rows = torch.arange(n, device=a.device)
    for k in range(n):
        pivot = aug[..., k:, k].abs().argmax(-1, keepdim=True) + k  # (..., 1)
        swap = torch.where(rows == k, pivot, torch.where(rows == pivot, k, rows))  # exchange rows k and pivot
        aug = torch.gather(aug, -2, swap.unsqueeze(-1).expand(aug.shape))
        pivot_row = aug[..., k:k + 1, :] / aug[..., k:k + 1, k:k + 1]
        others = (rows != k).to(aug.dtype).unsqueeze(-1)
        aug = aug - others * aug[..., :, k:k + 1] * pivot_row
        aug = torch.where((rows == k).unsqueeze(-1), pivot_row, aug)
    x = aug[..., n:]
    return x.squeeze(-1) if vector else x


@contextlib.contextmanager
def onnx_friendly_linalg() -> Iterator[None]:
    """While tracing, ``torch.linalg.solve`` and ``torch.linalg.inv`` are :func:`solve_gauss_jordan` (ONNX has
    neither; the torch.onnx exporter has no translation for ``aten._linalg_solve_ex``)."""
    solve, inv = torch.linalg.solve, torch.linalg.inv

    def patched_inv(a: Tensor, *args, **kwargs) -> Tensor:
        eye = torch.eye(a.shape[-1], dtype=a.dtype, device=a.device).expand(a.shape)
        return solve_gauss_jordan(a, eye)

    torch.linalg.solve = lambda a, b, *args, **kwargs: solve_gauss_jordan(a, b)
    torch.linalg.inv = patched_inv
    try:
        yield
    finally:
        torch.linalg.solve, torch.linalg.inv = solve, inv


def _export(module: StabilizerModule, shape: Tuple[int, int, int]) -> torch.export.ExportedProgram:
    num_frames, height, width = shape
    example = example_video(num_frames, height, width)
    with torch.no_grad():
        return torch.export.export(module.eval(), (example,), strict=False)


def _check_folder(path: str) -> None:
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise FileNotFoundError(f"output folder does not exist: {folder}")


def _save_atomic(path: str, save) -> None:
    """``save(tmp)`` to a hidden file beside ``path`` with the same extension (torch warns about others), then
    rename it onto ``path``; the partial file is removed on failure."""
    folder = os.path.dirname(os.path.abspath(path))
    stem, ext = os.path.splitext(os.path.basename(path))
    fd, tmp = tempfile.mkstemp(prefix=f".{stem}.tmp-", suffix=ext, dir=folder)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    try:
        save(tmp)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it private; the file gets the mode a plain open() gives
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
