import math

import numpy as np
import pytest
import torch

from stn_stab.metrics import Stab
from stn_stab.metrics.functional import feature_displacement, low_frequency_energy_ratio, stab


def _cos(num_frames: int, k: int, amplitude: float = 1.0) -> torch.Tensor:
    t = torch.arange(num_frames, dtype=torch.float64)
    return amplitude * torch.cos(2 * math.pi * k * t / num_frames)


def _numpy_ratio(path: np.ndarray, num_low: int = 5, eps: float = 1e-6) -> np.ndarray:
    """The DIFRINT recipe (|fft|^2, drop DC, keep the first half, first num_low over all), our scaling."""
    num_frames = path.shape[0]
    energy = np.abs(np.fft.fft(path, axis=0) / num_frames) ** 2
    energy = np.delete(energy, 0, axis=0)[: (num_frames - 1) // 2]
    return (energy[:num_low].sum(axis=0) + eps) / (energy.sum(axis=0) + eps)


class TestLowFrequencyEnergyRatio:
    def test_hand_values(self):
        # All the energy at frequency 1 ("2nd frequency") -> 1; equal energy at 1 and 10 -> 0.5.
        assert low_frequency_energy_ratio(_cos(40, 1), eps=0.0).item() == pytest.approx(1.0)
        assert low_frequency_energy_ratio(_cos(40, 1) + _cos(40, 10), eps=0.0).item() == pytest.approx(0.5)
        # Frequency 5 is still low, 6 is not.
        assert low_frequency_energy_ratio(_cos(40, 5) + _cos(40, 6), eps=0.0).item() == pytest.approx(0.5)
        # A constant offset (DC) is ignored.
        assert low_frequency_energy_ratio(_cos(40, 2) + 7.0, eps=0.0).item() == pytest.approx(1.0)
        # The Nyquist bin of an even length is left out, as in the reference code.
        nyquist = _cos(40, 20)
        assert low_frequency_energy_ratio(nyquist + _cos(40, 1), eps=0.0).item() == pytest.approx(1.0)
        high_only = low_frequency_energy_ratio(nyquist + _cos(40, 12), eps=0.0).item()
        assert high_only == pytest.approx(0.0, abs=1e-12)

    def test_static_path_is_one(self):
        assert low_frequency_energy_ratio(torch.zeros(30, 3)).tolist() == [1.0, 1.0, 1.0]
        assert low_frequency_energy_ratio(1e-9 * torch.randn(30, 2, dtype=torch.float64)).min() > 0.999

    def test_against_numpy(self):
        path = torch.randn(37, 4, dtype=torch.float64).cumsum(0)
        expected = _numpy_ratio(path.numpy())
        torch.testing.assert_close(low_frequency_energy_ratio(path), torch.from_numpy(expected))
        even = torch.randn(40, 2, dtype=torch.float64)
        torch.testing.assert_close(low_frequency_energy_ratio(even, num_low=3, eps=0.0),
                                   torch.from_numpy(_numpy_ratio(even.numpy(), num_low=3, eps=0.0)))

    def test_shapes(self):
        assert low_frequency_energy_ratio(torch.randn(20)).shape == ()
        assert low_frequency_energy_ratio(torch.randn(20, 3)).shape == (3,)
        assert low_frequency_energy_ratio(torch.randn(2, 5, 20, 3)).shape == (2, 5, 3)
        assert low_frequency_energy_ratio(torch.randn(20, 3, dtype=torch.float64)).dtype == torch.float64

    def test_errors(self):
        with pytest.raises(TypeError):
            low_frequency_energy_ratio(torch.arange(10))
        with pytest.raises(ValueError):
            low_frequency_energy_ratio(torch.randn(2, 3))
        with pytest.raises(ValueError):
            low_frequency_energy_ratio(torch.randn(10, 3), num_low=0)
        with pytest.raises(ValueError):
            low_frequency_energy_ratio(torch.randn(10, 3), eps=-1.0)

    def test_gradcheck(self):
        path = torch.randn(12, 2, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(lambda p: low_frequency_energy_ratio(p, num_low=2), (path,))

    def test_jit(self):
        scripted = torch.jit.script(low_frequency_energy_ratio)
        path = torch.randn(25, 3)
        torch.testing.assert_close(scripted(path, 4, 1e-6), low_frequency_energy_ratio(path, 4, 1e-6))


class TestStab:
    def test_hand_numbers(self):
        dx, dy = torch.tensor(0.01, dtype=torch.float64), torch.tensor(0.02, dtype=torch.float64)
        smooth = _cos(40, 1).unsqueeze(-1)
        half = (_cos(40, 1) + _cos(40, 10)).unsqueeze(-1)
        assert stab(dx, dy, smooth, alpha=0.01, eps=0.0).item() == pytest.approx(0.01 + 0.02 + 0.01 / 1.0)
        assert stab(dx, dy, half, alpha=0.01, eps=0.0).item() == pytest.approx(0.01 + 0.02 + 0.01 / 0.5)
        # En_low is the minimum over the parameters: the shaky column decides.
        both = torch.cat([smooth, half], dim=-1)
        assert stab(dx, dy, both, alpha=0.1, eps=0.0).item() == pytest.approx(0.03 + 0.1 / 0.5)
        # A 1-D path works like one parameter.
        assert stab(dx, dy, half.squeeze(-1), alpha=0.01, eps=0.0).item() == pytest.approx(0.05)

    def test_lower_for_smoother_paths(self):
        dx = dy = torch.tensor(0.0)
        shaky = stab(dx, dy, torch.randn(60, 2, generator=torch.Generator().manual_seed(0)))
        smooth = stab(dx, dy, torch.randn(60, 2, generator=torch.Generator().manual_seed(0)).cumsum(0))
        assert smooth < shaky

    def test_batch_shape(self):
        out = stab(torch.rand(4), torch.rand(4), torch.randn(4, 30, 2))
        assert out.shape == (4,)

    def test_errors(self):
        with pytest.raises(TypeError):
            stab(torch.tensor(1), torch.tensor(0.0), torch.randn(10, 2))
        with pytest.raises(ValueError):
            stab(torch.tensor(0.0), torch.tensor(0.0), torch.randn(10, 2), alpha=-1.0)
        with pytest.raises(ValueError):
            stab(torch.tensor(0.0), torch.tensor(0.0), torch.randn(2, 2))

    def test_gradcheck(self):
        dx = torch.tensor(0.02, dtype=torch.float64, requires_grad=True)
        dy = torch.tensor(0.01, dtype=torch.float64, requires_grad=True)
        path = torch.randn(14, 2, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(lambda a, b, p: stab(a, b, p, 0.05, 3), (dx, dy, path))

    def test_jit(self):
        scripted = torch.jit.script(stab)
        args = (torch.tensor(0.01), torch.tensor(0.03), torch.randn(30, 2))
        torch.testing.assert_close(scripted(*args, 0.02, 5, 1e-6), stab(*args, alpha=0.02))

    def test_metric_equals_functional(self, texture, windows):
        tex = texture(160, 200, seed=4)
        offsets = [(30 + i, 40) for i in range(8)]
        gt = windows(tex, offsets)
        st = windows(tex, [(r + 1, c - 2) for r, c in offsets])
        path = torch.randn(8, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(1)).cumsum(0)
        displacement = feature_displacement(st.double(), gt.double())
        expected = stab(displacement["dx"], displacement["dy"], path, alpha=0.01)
        metric = Stab(alpha=0.01)
        for s, g, p in zip(st.split(3), gt.split(3), path.split(3), strict=True):
            metric.update(s, g, p)
        assert metric.compute().item() == pytest.approx(expected.item(), rel=1e-6)
        # The path may also come in a single update.
        metric.reset()
        metric.update(st[:5], gt[:5], path)
        metric.update(st[5:], gt[5:])
        assert metric.compute().item() == pytest.approx(expected.item(), rel=1e-6)

    def test_metric_errors(self, video):
        metric = Stab()
        metric.update(video, video)
        with pytest.raises(ValueError, match="path"):
            metric.compute()
        with pytest.raises(TypeError):
            metric.update(video, video, torch.arange(10))
        with pytest.raises(ValueError):
            Stab(alpha=-0.1)
