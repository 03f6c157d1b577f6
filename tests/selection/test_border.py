import pytest
import torch

from stn_stab.selection.border import border_excess


class TestBorderExcess:
    def test_identity_and_shift(self):
        # 100x80 frame, crop 0.1: window from (5, 4) to (94, 75); a shift by s moves it to (5 - s, ...)
        homo = torch.eye(3, dtype=torch.float64).repeat(3, 1, 1)
        homo[1, 0, 2] = 4.0   # inside the 5 px margin
        homo[2, 0, 2] = 8.0   # 3 px beyond it
        out = border_excess(homo, 80, 100, 0.1)
        assert out.tolist() == pytest.approx([0.0, 0.0, 3.0])

    def test_shape_error(self):
        with pytest.raises(ValueError):
            border_excess(torch.eye(3), 80, 100, 0.1)
