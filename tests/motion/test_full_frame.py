import numpy as np
import pytest
import torch
from scipy.ndimage import uniform_filter

from stn_stab.motion.full_frame import (
    crop_to_full_normalized,
    full_frame_size,
    full_normalized_to_frame_pixels,
    local_contrast_normalize,
    pack_prepared,
    prepare_full_frames,
    prepare_packed,
    unpack_prepared,
)
from stn_stab.motion.localization import crop_normalized_to_frame_pixels, prepare_frames


def _homo(batch: int = 3, seed: int = 0, dtype=torch.float32) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.eye(3, dtype=dtype) + 0.02 * torch.randn(batch, 3, 3, generator=g, dtype=dtype) * torch.tensor(
        [[1.0, 1.0, 1.0], [1.0, 1.0, 1.0], [0.1, 0.1, 0.0]], dtype=dtype)


class TestFullFrameSize:
    @pytest.mark.parametrize("size,expected", [((272, 640), (120, 282)), ((720, 1280), (120, 213)),
                                               ((480, 640), (120, 160)), ((144, 176), (131, 160)),
                                               ((640, 360), (284, 160))])
    def test_sizes(self, size, expected):
        assert full_frame_size(*size) == expected


class TestLocalContrastNormalize:
    def test_against_scipy(self):
        x = torch.rand(2, 1, 20, 30, dtype=torch.float64)
        out = local_contrast_normalize(x, 5, 0.1)
        ref = []
        for img in x[:, 0].numpy():
            mean = uniform_filter(img, 5, mode="nearest")
            var = uniform_filter(img * img, 5, mode="nearest") - mean ** 2
            ref.append((img - mean) / (np.sqrt(np.clip(var, 0, None) + 1e-12) + 0.1))
        np.testing.assert_allclose(out[:, 0].numpy(), np.stack(ref), atol=1e-8)

    def test_contrast_invariant(self):
        x = torch.rand(1, 1, 24, 24, dtype=torch.float64)
        a = local_contrast_normalize(x, 9, 1e-6)
        b = local_contrast_normalize(0.1 * x + 3.0, 9, 1e-7)
        assert torch.allclose(a, b, atol=1e-4)

    def test_gradcheck(self):
        x = torch.rand(1, 1, 7, 8, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(lambda t: local_contrast_normalize(t, 3, 0.1), (x,))


class TestPacking:
    @pytest.mark.parametrize("size", [(272, 640), (144, 176), (120, 160), (480, 640), (300, 200)])
    def test_round_trip(self, size):
        frames = torch.rand(2, 3, *size)
        packed = prepare_packed(frames)
        net, full = unpack_prepared(packed)
        assert torch.equal(net, prepare_frames(frames))
        assert torch.equal(full, prepare_full_frames(frames))
        assert full.shape[-2:] == full_frame_size(*size)
        assert torch.equal(pack_prepared(net, full), packed)

    def test_errors(self):
        with pytest.raises(ValueError):
            unpack_prepared(torch.zeros(1, 1, 120, 160))
        with pytest.raises(ValueError):
            prepare_full_frames(torch.rand(3, 40, 40))
        with pytest.raises(ValueError):
            prepare_full_frames(torch.rand(1, 2, 40, 40))

    def test_scripted(self):
        frames = torch.rand(2, 3, 90, 200)
        assert torch.equal(torch.jit.script(prepare_packed)(frames), prepare_packed(frames))


class TestCoordinates:
    def test_exact_for_4_3_frames(self):
        # the whole 4:3 frame is the network crop: both conversions agree exactly
        homo = _homo(dtype=torch.float64)
        full = crop_to_full_normalized(homo, 120, 160)
        assert torch.allclose(full, homo, atol=1e-12)
        assert torch.allclose(full_normalized_to_frame_pixels(full, 480, 640),
                              crop_normalized_to_frame_pixels(homo, 480, 640), atol=1e-9)

    @pytest.mark.parametrize("size", [(272, 640), (720, 1280), (144, 176)])
    def test_close_for_other_aspects(self, size):
        homo = _homo(dtype=torch.float64)
        full_h, full_w = full_frame_size(*size)
        via_full = full_normalized_to_frame_pixels(crop_to_full_normalized(homo, full_h, full_w), *size)
        direct = crop_normalized_to_frame_pixels(homo, *size)
        h, w = size
        corners = torch.tensor([[0.0, 0.0, 1.0], [w - 1.0, 0.0, 1.0], [w - 1.0, h - 1.0, 1.0]], dtype=torch.float64)
        a = corners @ via_full.transpose(1, 2)
        b = corners @ direct.transpose(1, 2)
        # only the rounding of the crop box differs (well under a pixel at the corners)
        assert (a[..., :2] / a[..., 2:] - b[..., :2] / b[..., 2:]).norm(dim=-1).max() < 0.6

    def test_pixels_match_resize_geometry(self):
        # a pure shift of one small-image pixel is (W / Wf) frame pixels
        full_h, full_w = full_frame_size(272, 640)
        shift = torch.eye(3, dtype=torch.float64)[None].clone()
        shift[0, 0, 2] = 2.0 / (full_w - 1)
        pix = full_normalized_to_frame_pixels(shift, 272, 640)
        assert torch.allclose(pix[0, 0, 2], torch.tensor(640.0 / full_w, dtype=torch.float64))
        assert torch.allclose(pix[0, :2, :2], torch.eye(2, dtype=torch.float64))
