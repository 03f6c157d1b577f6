import numpy as np
import pytest
import torch

from stn_stab.smoothing._padding import pad_nearest, pad_odd, pad_symmetric


def rows(frames: int) -> torch.Tensor:
    return torch.arange(1.0, 2 * frames + 1, dtype=torch.float64).view(2, frames) ** 2


class TestPadNearest:
    @pytest.mark.parametrize("frames, left, right", [(5, 2, 3), (2, 7, 0), (1, 3, 3), (4, 0, 0)])
    def test_numpy_edge(self, frames, left, right):
        x = rows(frames)
        expected = np.pad(x.numpy(), ((0, 0), (left, right)), mode="edge")
        np.testing.assert_array_equal(pad_nearest(x, left, right).numpy(), expected)


class TestPadSymmetric:
    @pytest.mark.parametrize("frames, left, right", [(5, 2, 3), (5, 5, 5), (3, 8, 11), (1, 4, 2), (2, 0, 5)])
    def test_numpy_symmetric(self, frames, left, right):
        # numpy's 'symmetric' pads longer than the signal by reflecting again, like scipy.ndimage 'reflect'.
        x = rows(frames)
        expected = np.pad(x.numpy(), ((0, 0), (left, right)), mode="symmetric")
        np.testing.assert_array_equal(pad_symmetric(x, left, right).numpy(), expected)

    def test_gradient(self):
        x = rows(4).requires_grad_(True)
        pad_symmetric(x, 2, 2).sum().backward()
        np.testing.assert_array_equal(x.grad.numpy(), [[2.0, 2.0, 2.0, 2.0]] * 2)


class TestPadOdd:
    @pytest.mark.parametrize("frames, length", [(5, 0), (5, 2), (5, 4), (2, 1)])
    def test_scipy_odd_ext(self, frames, length):
        from scipy.signal._arraytools import odd_ext

        x = rows(frames)
        expected = odd_ext(x.numpy(), length, axis=-1) if length > 0 else x.numpy()
        np.testing.assert_allclose(pad_odd(x, length).numpy(), expected, rtol=0, atol=1e-12)

    def test_errors(self):
        with pytest.raises(ValueError, match="odd extension"):
            pad_odd(rows(3), 3)
        with pytest.raises(ValueError, match="odd extension"):
            pad_odd(rows(3), -1)
