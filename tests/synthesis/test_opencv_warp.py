import numpy as np
import pytest
import torch

from stn_stab.synthesis import homography_warp
from stn_stab.synthesis.opencv_warp import warp_perspective_uint8


def smooth_frames(batch: int = 3, channels: int = 3, height: int = 48, width: int = 64) -> torch.Tensor:
    # smooth content, so that 1/32-pixel fixed-point weights change a value by at most a grey level or two
    gen = torch.Generator().manual_seed(0)
    coarse = torch.rand(batch, channels, height // 8, width // 8, generator=gen)
    frames = torch.nn.functional.interpolate(coarse, size=(height, width), mode="bicubic", align_corners=False)
    return frames.clamp(0, 1)


def homographies(batch: int = 3) -> torch.Tensor:
    gen = torch.Generator().manual_seed(1)
    homo = torch.eye(3).repeat(batch, 1, 1) + 0.02 * torch.randn(batch, 3, 3, generator=gen) * torch.tensor(
        [[1.0, 1.0, 100.0], [1.0, 1.0, 100.0], [0.001, 0.001, 0.0]])
    return homo.double()


class TestWarpPerspectiveUint8:
    @pytest.mark.parametrize("channels", [1, 3])
    def test_matches_the_torch_warp(self, channels):
        frames = smooth_frames(channels=channels)
        homo = homographies()
        expected = homography_warp(frames.double(), homo, (40, 56)).clamp(0, 1) * 255.0
        out = warp_perspective_uint8((frames * 255.0).round().to(torch.uint8), homo, (40, 56))
        assert out.shape == (3, channels, 40, 56) and out.dtype == torch.uint8
        diff = (out.double() - expected).abs()
        assert diff.max() <= 3.0 and diff.mean() < 0.6

    def test_identity_is_exact_and_outside_is_black(self):
        frames = (smooth_frames() * 255).to(torch.uint8)
        assert torch.equal(warp_perspective_uint8(frames, torch.eye(3).repeat(3, 1, 1), (48, 64)), frames)
        shift = torch.eye(3).repeat(3, 1, 1)
        shift[:, 0, 2] = 10.0  # content moves 10 px right: the first 10 columns have no source
        out = warp_perspective_uint8(frames, shift, (48, 64))
        assert out[..., :9].max() == 0
        assert torch.equal(out[..., 10:], frames[..., :-10])

    def test_errors(self):
        frames = torch.zeros(2, 3, 8, 8, dtype=torch.uint8)
        with pytest.raises(TypeError, match="uint8"):
            warp_perspective_uint8(frames.float(), torch.eye(3).repeat(2, 1, 1), (8, 8))
        with pytest.raises(ValueError, match="shape"):
            warp_perspective_uint8(frames, torch.eye(3).repeat(3, 1, 1), (8, 8))
        with pytest.raises(ValueError, match="dsize"):
            warp_perspective_uint8(frames, torch.eye(3).repeat(2, 1, 1), (0, 8))
        assert np.array_equal(warp_perspective_uint8(frames, torch.eye(3).repeat(2, 1, 1), (8, 8)).numpy(), frames)
