import math

import pytest
import torch

from stn_stab.selection.candidates import SELECTION_SYSTEMS, table_7_1_candidates
from stn_stab.selection.sweep import _with_first_row, selection_picks, sweep_frames


class TestSweepFrames:
    def test_covers_table_7_1_per_system(self, shaken_clip):
        unstable, ground_truth, prev = shaken_clip
        past, valid = _with_first_row(prev)
        results = sweep_frames(unstable, ground_truth, past, valid, 30.0, batch_size=8)
        assert len(results) == 40
        for system in SELECTION_SYSTEMS:
            got = [(r.filter_name, r.level) for r in results if r.system == system]
            assert got == [tuple(c) for c in table_7_1_candidates()]
        for r in results:
            assert 0.0 <= r.dx < 0.1 and 0.0 <= r.dy < 0.1
            assert 0.0 < r.en_low <= 1.0
        # SSIM only for the oracle / default / auto picks of each system
        for system in SELECTION_SYSTEMS:
            picks = set(selection_picks(results, system, prev, unstable.shape[-2], unstable.shape[-1], 30.0, 0.1)
                        .values())
            for r in (r for r in results if r.system == system):
                assert math.isnan(r.ssim) != ((r.filter_name, r.level) in {tuple(p) for p in picks})
        # filtering the known shake must beat the weakest filter on D_f (strong vs weak smoothing of +-2 px jitter)
        trans = {(r.filter_name, r.level): r for r in results if r.system == "translation-filter"}
        assert trans[("gaussian", 12.0)].dx < trans[("fft", 100.0)].dx + 0.01

    def test_errors(self, shaken_clip):
        unstable, ground_truth, prev = shaken_clip
        past, valid = _with_first_row(prev)
        with pytest.raises(ValueError, match="unknown system"):
            sweep_frames(unstable, ground_truth, past, valid, 30.0, systems=("homography-ma",))
        with pytest.raises(ValueError, match="same number"):
            sweep_frames(unstable[:10], ground_truth, past, valid, 30.0)
        with pytest.raises(ValueError, match="ssim"):
            sweep_frames(unstable, ground_truth, past, valid, 30.0, ssim="some")

    def test_with_first_row(self):
        past, valid = _with_first_row(torch.eye(3).repeat(4, 1, 1) * 2)
        assert past.shape == (5, 1, 3, 3) and valid.shape == (5, 1)
        assert not bool(valid[0, 0]) and bool(valid[1:].all())
        torch.testing.assert_close(past[0, 0], torch.eye(3, dtype=torch.float64))
