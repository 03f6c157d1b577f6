import functools

import pytest
import torch
from kornia.geometry.transform import warp_perspective

from stn_stab.data.procedural import photometric_augment
from stn_stab.data.random_warp_pairs import (
    ImageFolderSource,
    JitterRange,
    ProceduralSource,
    RandomWarpPairs,
    render_pair,
    sample_ref_homo_cur_norm,
)
from stn_stab.geometry import normalized_to_pixel


def _smooth_image(seed: int = 0, size=(192, 256)) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(1, 3, size[0] // 8, size[1] // 8, generator=g)
    return torch.nn.functional.interpolate(x, size=size, mode="bicubic", align_corners=False)[0].clamp(0, 1)


class TestSampleMotion:
    def test_shape_and_bounds(self):
        jitter = JitterRange()
        homo = sample_ref_homo_cur_norm(500, jitter, torch.Generator().manual_seed(0))
        assert homo.shape == (500, 3, 3)
        corners = torch.tensor([[-1.0, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]])
        mapped = corners @ homo.transpose(1, 2)
        moved = (mapped[..., :2] / mapped[..., 2:3] - corners[:, :2]).abs()
        assert moved.max() <= jitter.reach() + 1e-5
        assert moved.mean() > 0.02  # not degenerate

    def test_zero_range_is_identity(self):
        jitter = JitterRange(0, 0, 0, 0)
        homo = sample_ref_homo_cur_norm(4, jitter, torch.Generator().manual_seed(0))
        assert torch.allclose(homo, torch.eye(3).expand(4, 3, 3), atol=1e-6)

    def test_errors(self):
        with pytest.raises(ValueError):
            JitterRange(max_angle_deg=-1)
        with pytest.raises(ValueError):
            JitterRange(small_fraction=2.0)


class TestRenderPair:
    def test_parameters_reproduce_the_warp(self):
        image = _smooth_image()
        homo = sample_ref_homo_cur_norm(1, JitterRange(), torch.Generator().manual_seed(3))[0]
        ref, cur = render_pair(image, homo, torch.Generator().manual_seed(1), margin=JitterRange().reach())
        assert ref.shape == cur.shape == (3, 120, 160)
        aligned = warp_perspective(cur[None], normalized_to_pixel(homo[None], 120, 160), (120, 160),
                                   align_corners=True)[0]
        interior = (slice(None), slice(12, -12), slice(16, -16))
        err = (aligned - ref)[interior].abs().mean()
        before = (cur - ref)[interior].abs().mean()
        assert err < 0.01 and err < before / 5

    def test_no_black_borders(self):
        image = _smooth_image() * 0.5 + 0.25
        homo = sample_ref_homo_cur_norm(1, JitterRange(), torch.Generator().manual_seed(5))[0]
        ref, cur = render_pair(image, homo, torch.Generator().manual_seed(2), margin=JitterRange().reach())
        assert ref.min() > 0.2 and cur.min() > 0.2


class TestRandomWarpPairs:
    def test_items_deterministic_and_batched_equal(self):
        ds = RandomWarpPairs([_smooth_image(0), _smooth_image(1)], length=8, seed=4)
        single = ds[3]
        batch = ds.__getitems__([1, 3, 5])
        assert torch.equal(single[0], batch[1][0]) and torch.equal(single[2], batch[1][2])
        assert len(ds) == 8

    def test_grey_and_photometric(self):
        photometric = functools.partial(photometric_augment, p_color=0.0, p_dark=1.0)
        ds = RandomWarpPairs([_smooth_image(0)], length=4, photometric=photometric, augment_fraction=1.0,
                             grey=True)
        ref, cur, homo = ds[0]
        clean = RandomWarpPairs([_smooth_image(0)], length=4, grey=True)[0][0]
        assert ref.shape == (1, 120, 160) and homo.shape == (3, 3)
        assert ref.mean() < clean.mean()

    def test_epoch_changes_samples(self):
        ds = RandomWarpPairs([_smooth_image(0)], length=4)
        first = ds[0][2]
        ds.set_epoch(1)
        assert not torch.equal(first, ds[0][2])

    def test_errors(self):
        with pytest.raises(ValueError):
            RandomWarpPairs([_smooth_image()], length=0)
        with pytest.raises(ValueError):
            RandomWarpPairs([_smooth_image()], length=2, augment_fraction=1.5)


class TestSources:
    def test_procedural_pool(self):
        source = ProceduralSource(3, 48, 64, seed=1)
        assert len(source) == 3 and source[2].shape == (3, 48, 64)
        assert torch.equal(source[1], ProceduralSource(3, 48, 64, seed=1)[1])

    def test_image_folder(self, tmp_path):
        import cv2
        import numpy as np

        cv2.imwrite(str(tmp_path / "a.png"), (np.random.default_rng(0).random((30, 40, 3)) * 255).astype("uint8"))
        (tmp_path / "notes.txt").write_text("not an image")
        source = ImageFolderSource(str(tmp_path))
        assert len(source) == 1 and source[0].shape == (3, 30, 40)
        with pytest.raises(FileNotFoundError):
            ImageFolderSource(str(tmp_path / "missing"))
        empty = tmp_path / "empty"
        empty.mkdir()
        with pytest.raises(ValueError):
            ImageFolderSource(str(empty))
