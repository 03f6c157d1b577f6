"""Synthetic videos for the metric tests: smooth random textures and windows moving over them."""

from typing import Callable, Sequence, Tuple

import numpy as np
import pytest
import torch
from scipy.ndimage import gaussian_filter

HEIGHT = 96
WIDTH = 128


def _texture(height: int, width: int, seed: int = 0, sigma: float = 2.0) -> torch.Tensor:
    """``(3, H, W)`` float32 texture in [0, 1]: Gaussian-filtered uniform noise, stretched to [0, 1]."""
    noise = np.random.default_rng(seed).uniform(size=(3, height, width))
    smooth = gaussian_filter(noise, sigma=(0.0, sigma, sigma))
    smooth = (smooth - smooth.min()) / (smooth.max() - smooth.min())
    return torch.from_numpy(smooth).float()


def _windows(texture: torch.Tensor, offsets: Sequence[Tuple[int, int]], height: int = HEIGHT,
             width: int = WIDTH) -> torch.Tensor:
    """``(T, 3, height, width)`` video of windows whose top-left corners are the ``(row, col)`` offsets."""
    return torch.stack([texture[:, r:r + height, c:c + width] for r, c in offsets])


@pytest.fixture
def texture() -> Callable[..., torch.Tensor]:
    """Factory ``texture(height, width, seed=0, sigma=2.0)``."""
    return _texture


@pytest.fixture
def windows() -> Callable[..., torch.Tensor]:
    """Factory ``windows(texture, offsets, height=96, width=128)``."""
    return _windows


@pytest.fixture
def video() -> torch.Tensor:
    """Ten 96x128 RGB frames of a texture panning slowly down."""
    return _windows(_texture(160, 200), [(20 + i, 30) for i in range(10)])
