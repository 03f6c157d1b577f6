import numpy as np
import pytest
import torch

from stn_stab.smoothing._convolve import causal_convolve, correlate_valid, path_to_rows, rows_to_path

from ._helpers import random_path


class TestCausalConvolve:
    @pytest.mark.parametrize("frames, taps", [(1, 1), (10, 3), (10, 10), (7, 40), (300, 97)])
    def test_numpy_convolve(self, frames, taps):
        generator = torch.Generator().manual_seed(1)
        x = torch.randn(3, frames, generator=generator, dtype=torch.float64)
        kernel = torch.randn(taps, generator=generator, dtype=torch.float64)
        expected = np.stack([np.convolve(row, kernel.numpy())[:frames] for row in x.numpy()])
        np.testing.assert_allclose(causal_convolve(x, kernel).numpy(), expected, rtol=0, atol=1e-12)

    def test_dtype_follows_rows(self):
        out = causal_convolve(torch.ones(2, 5), torch.ones(3, dtype=torch.float64))
        assert out.dtype == torch.float32
        np.testing.assert_allclose(out.numpy(), [[1, 2, 3, 3, 3]] * 2, atol=1e-6)


class TestCorrelateValid:
    def test_numpy_correlate(self):
        x = torch.arange(12.0, dtype=torch.float64).view(1, 12) ** 2
        weights = torch.tensor([0.5, -1.0, 2.0], dtype=torch.float64)
        expected = np.correlate(x[0].numpy(), weights.numpy(), mode="valid")
        np.testing.assert_allclose(correlate_valid(x, weights)[0].numpy(), expected, atol=1e-12)


class TestRows:
    def test_round_trip(self):
        path = random_path(3, 7, 4)
        rows = path_to_rows(path)
        assert rows.shape == (12, 7)
        torch.testing.assert_close(rows[1 * 4 + 2], path[1, :, 2])
        torch.testing.assert_close(rows_to_path(rows, 3, 4), path)
