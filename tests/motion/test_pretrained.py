"""The shipped weights load with no network access and keep their accuracy on held-out photos."""

import numpy as np
import pytest
import torch

from lightning_modules.alignment import corner_error_px
from stn_stab.data.random_warp_pairs import JitterRange, RandomWarpPairs
from stn_stab.motion.checkpoint import DEFAULT_WEIGHTS, checkpoint_metrics, load_localization
from stn_stab.motion.estimator import MotionEstimator
from stn_stab.motion.localization import prepare_frames
from stn_stab.motion.refine import lucas_kanade_refine
from stn_stab.motion.transformer import estimate_prepared

skimage_data = pytest.importorskip("skimage.data")


def _photos():
    out = []
    for name in ("astronaut", "coffee", "rocket", "chelsea"):
        image = np.asarray(getattr(skimage_data, name)(), dtype=np.float32) / 255.0
        out.append(torch.from_numpy(np.ascontiguousarray(image[..., :3])).permute(2, 0, 1))
    return out


@pytest.fixture(scope="module")
def pairs():
    ds = RandomWarpPairs(_photos(), length=48, jitter=JitterRange(), seed=2024)
    items = ds.__getitems__(list(range(48)))
    return tuple(torch.stack([it[k] for it in items]) for k in range(3))


class TestShippedWeights:
    def test_file_is_small_and_loads(self):
        import os

        assert os.path.getsize(DEFAULT_WEIGHTS) < 8 * 1024 * 1024
        net = load_localization()
        assert not net.training
        assert "global_step" in checkpoint_metrics()

    def test_loaded_tensors_are_the_stored_ones_on_the_cpu(self):
        # the net is built on the meta device and given the stored tensors: none may stay on meta or be
        # left out, and each must equal the file's value (float16 on disk, float32 loaded)
        net = load_localization()
        stored = torch.load(DEFAULT_WEIGHTS, map_location="cpu", weights_only=True)["state_dict"]
        loaded = net.state_dict()
        assert set(loaded) == set(stored)
        for name, value in stored.items():
            assert loaded[name].device.type == "cpu", name
            expected = value.float() if value.is_floating_point() else value
            torch.testing.assert_close(loaded[name], expected, rtol=0, atol=0, msg=name)
        assert all(p.requires_grad for p in net.parameters())  # fine-tuning still works
        assert not any(t.is_meta for t in list(net.parameters()) + list(net.buffers()))

    def test_a_tensor_left_unset_is_an_error(self, monkeypatch):
        # a buffer outside the state dict (non-persistent) would stay on the meta device: refused, not returned
        from stn_stab.motion import checkpoint

        class WithScratch(checkpoint.LocalizationNet):
            def __init__(self, **config):
                super().__init__(**config)
                self.register_buffer("scratch", torch.zeros(3), persistent=False)

        monkeypatch.setattr(checkpoint, "LocalizationNet", WithScratch)
        with pytest.raises(ValueError, match="leaves tensors of the network unset"):
            load_localization()

    def test_pretrained_estimator(self):
        est = MotionEstimator.pretrained()
        frames = torch.rand(3, 3, 90, 120)
        assert est(frames).shape == (2, 3, 3)

    def test_corner_error_regression(self, pairs):
        ref, cur, true = pairs
        net = load_localization()
        with torch.no_grad():
            rp, cp = prepare_frames(ref), prepare_frames(cur)
            identity = corner_error_px(torch.eye(3).expand_as(true), true).mean()
            stn = estimate_prepared(net, rp, cp, 0)
            refined = lucas_kanade_refine(rp, cp, stn)
        stn_err = corner_error_px(stn, true).mean()
        refined_err = corner_error_px(refined, true).mean()
        # thresholds sit above the measured values of the shipped model (docs/benchmarks.md) so that a
        # regression (e.g. wrong direction, broken preprocessing, untrained weights) fails
        assert identity > 4.0
        assert stn_err < 2.5, f"STN corner error {stn_err:.2f} px"
        assert refined_err < 1.0, f"STN + LK corner error {refined_err:.2f} px"

    def test_wrong_file(self, tmp_path):
        bad = tmp_path / "bad.pt"
        torch.save({"hello": 1}, bad)
        with pytest.raises(ValueError):
            load_localization(str(bad))
        with pytest.raises(FileNotFoundError):
            load_localization(str(tmp_path / "missing.pt"))
