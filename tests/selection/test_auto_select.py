import math

import pytest
import torch

from stn_stab.selection.auto_select import (
    FilterSelector,
    choose_filter,
    frequency_response,
    jitter_spectra,
    pick_from_scores,
    score_without_ground_truth,
)
from stn_stab.selection.candidates import table_7_1_candidates
from stn_stab.smoothing import build_smoother


def _motion(num_frames, jitter_px, seed=0):
    """Frame-to-frame translations of a pan with a slow sway plus white jitter of ``jitter_px`` (std)."""
    gen = torch.Generator().manual_seed(seed)
    t = torch.arange(num_frames, dtype=torch.float64)
    x = 0.8 * t + 6 * torch.sin(2 * math.pi * t / 80) + jitter_px * torch.randn(num_frames, generator=gen,
                                                                                dtype=torch.float64)
    y = 0.3 * t + 3 * torch.sin(2 * math.pi * t / 120) + jitter_px * torch.randn(num_frames, generator=gen,
                                                                                 dtype=torch.float64)
    first = torch.eye(3, dtype=torch.float64).repeat(num_frames, 1, 1)
    first[:, 0, 2], first[:, 1, 2] = x, y
    return torch.linalg.solve(first[:-1], first[1:])


class TestFrequencyResponse:
    def test_fft_filter_is_a_step(self):
        # FFT 100 at 30 fps keeps bins up to 1 Hz: on 60 frames the bins 0, 0.5, 1 Hz
        response = frequency_response(build_smoother("fft", 100, 30.0), 60)
        torch.testing.assert_close(response.real[:3], torch.ones(3, dtype=torch.float64), atol=1e-9, rtol=0)
        assert float(response.abs()[3:].max()) < 1e-9

    def test_gaussian_matches_its_transform(self):
        sigma, num = 3.0, 128
        response = frequency_response(build_smoother("gaussian", sigma), num)
        omega = 2 * math.pi * torch.arange(num // 2 + 1, dtype=torch.float64) / num
        torch.testing.assert_close(response.real, torch.exp(-0.5 * (omega * sigma) ** 2), atol=1e-3, rtol=0)
        assert float(response.imag.abs().max()) < 1e-9  # zero phase

    def test_causal_kalman_has_a_lag(self):
        response = frequency_response(build_smoother("kalman", 50), 64)
        assert float(response.imag[1:10].abs().max()) > 1e-2


class TestJitterSpectra:
    def test_white_floor(self):
        gen = torch.Generator().manual_seed(1)
        noise = torch.randn(4096, 1, generator=gen, dtype=torch.float64)
        s_int, s_jit = jitter_spectra(noise, 30.0)
        # forward-normalised white noise of variance 1: power 1 / T per bin
        assert float(s_jit[0]) * 4096 == pytest.approx(1.0, rel=0.1)
        assert float(s_int[-100:].abs().max()) == 0.0


class TestChooseFilter:
    @pytest.mark.parametrize("system", ["translation-filter", "homography-filter"])
    def test_valid_and_deterministic(self, system):
        prev = _motion(60, 1.0)
        first = choose_filter(prev, system, 216, 384)
        assert first in table_7_1_candidates()
        assert choose_filter(prev.clone(), system, 216, 384) == first

    @pytest.mark.parametrize("system", ["translation-filter", "homography-filter"])
    def test_jitter_asks_for_stronger_smoothing(self, system):
        gains = {}
        for jitter in (0.0, 2.0):
            best = pick_from_scores(score_without_ground_truth(_motion(90, jitter), system, 216, 384))
            gains[jitter] = best.noise_gain
        assert gains[2.0] < 0.75 * gains[0.0]

    def test_border_constraint(self):
        # jitter of 2 px std against a 1 % crop (about 2 px per side): strong smoothing needs too much margin
        scores = score_without_ground_truth(_motion(90, 2.0), "translation-filter", 216, 384, crop_ratio=0.01)
        assert not all(s.feasible for s in scores)
        best = pick_from_scores(scores)
        feasible = [s for s in scores if s.feasible]
        if feasible:
            assert best.feasible
        else:
            assert best.border_px == min(s.border_px for s in scores)

    def test_module_equals_function(self):
        prev = _motion(40, 1.0)
        module = FilterSelector("homography-filter", fps=25.0, crop_ratio=0.1)
        assert module(prev, 72, 96) == choose_filter(prev, "homography-filter", 72, 96, fps=25.0)

    def test_errors(self):
        with pytest.raises(TypeError):
            choose_filter(torch.eye(3, dtype=torch.int64).repeat(5, 1, 1), "translation-filter", 72, 96)
        with pytest.raises(ValueError):
            choose_filter(torch.eye(3).repeat(1, 1, 1), "translation-filter", 72, 96)
        with pytest.raises(ValueError):
            choose_filter(torch.eye(3).repeat(5, 1, 1), "translation-ewma", 72, 96)
        bad = torch.eye(3).repeat(5, 1, 1)
        bad[2, 0, 2] = math.nan
        with pytest.raises(ValueError):
            choose_filter(bad, "translation-filter", 72, 96)
        with pytest.raises(ValueError):
            pick_from_scores([])
