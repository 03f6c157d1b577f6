"""Shared data and checks for the smoothing tests (the tests generate all their data)."""

import warnings
from typing import Callable, Sequence

import numpy as np
import pytest
import torch
from torch import Tensor, nn

FRAME_COUNTS: Sequence[int] = (1, 2, 3, 5, 10, 31, 200)
"""Trajectory lengths of the reference comparisons: short ones are shorter than the filters' edges."""


def random_path(
    batch: int = 2, frames: int = 50, params: int = 3, dtype: torch.dtype = torch.float64, seed: int = 0
) -> Tensor:
    """A camera-path-like trajectory ``(B, T, P)``: a random walk plus white jitter."""
    generator = torch.Generator().manual_seed(seed)
    walk = torch.randn(batch, frames, params, generator=generator, dtype=torch.float64).cumsum(1)
    jitter = 0.3 * torch.randn(batch, frames, params, generator=generator, dtype=torch.float64)
    return (walk + jitter).to(dtype)


def assert_close(actual: Tensor, expected, atol: float = 1e-5, rtol: float = 0.0) -> None:
    expected_t = torch.as_tensor(np.array(expected, dtype=np.float64, copy=True), dtype=actual.dtype)
    torch.testing.assert_close(actual, expected_t, atol=atol, rtol=rtol)


def check_input_errors(smooth: Callable[[Tensor], Tensor]) -> None:
    """The typed errors every filter raises for a bad trajectory."""
    good = random_path(1, 6, 2)
    with pytest.raises(TypeError, match="torch.Tensor"):
        smooth(good.numpy())
    with pytest.raises(ValueError, match="shape"):
        smooth(good[0])
    with pytest.raises(ValueError, match="shape"):
        smooth(good[None])
    with pytest.raises(TypeError, match="float32 or float64"):
        smooth(good.to(torch.int64))
    with pytest.raises(ValueError, match="at least one frame"):
        smooth(good[:, :0])
    for bad in (float("nan"), float("inf")):
        broken = good.clone()
        broken[0, 3, 1] = bad
        with pytest.raises(ValueError, match="NaN or infinite"):
            smooth(broken)


def check_shapes(smooth: Callable[[Tensor], Tensor]) -> None:
    """Output shape, dtype and contiguity equal the input's (B >= 1, P in {1, 2, 8}, float32/64, empty)."""
    for batch, frames, params in ((1, 40, 1), (3, 17, 2), (2, 64, 8), (1, 1, 8)):
        for dtype in (torch.float32, torch.float64):
            path = random_path(batch, frames, params, dtype)
            out = smooth(path)
            assert out.shape == path.shape
            assert out.dtype == dtype
            assert out.is_contiguous()
            assert torch.isfinite(out).all()
    for empty in ((0, 10, 2), (2, 10, 0)):
        assert smooth(torch.zeros(empty)).shape == empty


def check_batch_independent(smooth: Callable[[Tensor], Tensor]) -> None:
    """Each sequence and parameter is filtered on its own: slicing commutes with the filter."""
    path = random_path(3, 30, 4)
    out = smooth(path)
    torch.testing.assert_close(smooth(path[1:2, :, 2:3]), out[1:2, :, 2:3], atol=1e-12, rtol=0.0)


def check_constant(smooth: Callable[[Tensor], Tensor]) -> None:
    """A constant trajectory comes out unchanged (to 1e-6), whatever its length and dtype."""
    for frames in (1, 2, 7, 300):
        for dtype in (torch.float32, torch.float64):
            level = torch.tensor([3.25, -120.5, 1e-3], dtype=dtype)
            path = level.expand(2, frames, 3).contiguous()
            out = smooth(path)
            torch.testing.assert_close(out, path, atol=1e-6, rtol=1e-6)


def check_single_frame(smooth: Callable[[Tensor], Tensor]) -> None:
    """T = 1 returns the input."""
    path = random_path(2, 1, 3)
    torch.testing.assert_close(smooth(path), path, atol=1e-12, rtol=0.0)


def check_gradcheck(smooth: Callable[[Tensor], Tensor], frames: int = 20) -> None:
    path = random_path(1, frames, 2).requires_grad_(True)
    assert torch.autograd.gradcheck(smooth, (path,), eps=1e-6, atol=1e-6)


def check_causal(smooth: Callable[[Tensor], Tensor]) -> None:
    """Changing the future does not change the past."""
    path = random_path(2, 40, 3)
    changed = path.clone()
    changed[:, 25:] += 10.0
    torch.testing.assert_close(smooth(changed)[:, :25], smooth(path)[:, :25], atol=1e-9, rtol=0.0)
    assert not torch.allclose(smooth(changed)[:, 25:], smooth(path)[:, 25:])


def check_scripted(module: nn.Module, function: Callable[[Tensor], Tensor]) -> None:
    """``torch.jit.script(module)`` and the scripted function give the eager result."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # torch.jit.script's deprecation notice
        scripted = torch.jit.script(module)
    for frames in (1, 4, 100):
        path = random_path(2, frames, 3)
        eager = module(path)
        torch.testing.assert_close(scripted(path), eager, atol=1e-12, rtol=0.0)
        torch.testing.assert_close(function(path), eager, atol=1e-12, rtol=0.0)


def script(function):
    """``torch.jit.script`` without its deprecation warning."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        return torch.jit.script(function)
