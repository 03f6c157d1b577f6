import math

import pytest
import torch

from stn_stab.planning.path_smoothing import plan_path_smoothing
from stn_stab.selection.output_path import output_path, path_en_low
from stn_stab.smoothing import build_smoother


def _translations(xs, ys):
    first = torch.eye(3, dtype=torch.float64).repeat(len(xs), 1, 1)
    first[:, 0, 2] = torch.tensor(xs, dtype=torch.float64)
    first[:, 1, 2] = torch.tensor(ys, dtype=torch.float64)
    return torch.linalg.solve(first[:-1], first[1:])


class TestOutputPath:
    @pytest.mark.parametrize("model", ["translation", "homography"])
    def test_recovers_the_filtered_path(self, model):
        t = torch.arange(40, dtype=torch.float64)
        prev = _translations((0.5 * t + torch.sin(t)).tolist(), (0.2 * t + torch.cos(1.3 * t)).tolist())
        smoother = build_smoother("gaussian", 6)
        corrections = plan_path_smoothing(prev, smoother, model, 72, 96)
        got = output_path(prev, corrections, model, 72, 96)
        # no correction: the output path is the input path
        raw = output_path(prev, torch.eye(3, dtype=torch.float64).repeat(40, 1, 1), model, 72, 96)
        assert not torch.allclose(got, raw)
        from stn_stab.planning.camera_path import accumulate_path, path_from_homographies
        from stn_stab.planning.path_smoothing import DEFAULT_END_PAD, smooth_detrended
        path = path_from_homographies(accumulate_path(prev), model, 72, 96)
        expected = smooth_detrended(path, smoother, DEFAULT_END_PAD)
        torch.testing.assert_close(got, expected, atol=1e-9, rtol=1e-9)

    def test_shape_errors(self):
        with pytest.raises(ValueError):
            output_path(torch.eye(3).repeat(4, 1, 1), torch.eye(3).repeat(4, 1, 1), "translation", 72, 96)
        with pytest.raises(ValueError):
            output_path(torch.eye(3).repeat(4, 1, 1), torch.eye(3).repeat(5, 1, 1), "affine", 72, 96)


class TestPathEnLow:
    def test_min_over_parameters(self):
        t = torch.arange(60, dtype=torch.float64)
        slow = torch.cos(2 * math.pi * t / 60)          # all energy in the 2nd frequency
        fast = torch.cos(2 * math.pi * 20 * t / 60)     # none in the low band
        assert path_en_low(torch.stack([slow, slow], 1)) == pytest.approx(1.0)
        assert path_en_low(torch.stack([slow, fast], 1)) < 1e-3
