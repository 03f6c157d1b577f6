import numpy as np
import pytest
import torch

from stn_stab.stabilizer import crop_offset
from stn_stab.synthesis import BorderCrop, border_crop, crop_size
from stn_stab.synthesis.crop import crop_box


def reference_window(size: int, permille: int, even: bool):
    """Exact integer arithmetic: ``floor(ratio / 2 * size)`` per side with ``ratio = permille / 1000``."""
    margin = (size * permille) // 2000
    length = size - 2 * margin
    if even and length % 2:
        length -= 1
    return margin, length


class TestCropSize:
    @pytest.mark.parametrize(
        ("height", "width", "ratio", "even", "expected"),
        [
            (720, 1280, 0.1, True, (648, 1152)),
            (1080, 1920, 0.1, True, (972, 1728)),
            (480, 640, 0.1, True, (432, 576)),
            (21, 41, 0.1, True, (18, 36)),  # margins 1 and 2, then one more row / column for evenness
            (21, 41, 0.1, False, (19, 37)),
            (5, 6, 0.4, True, (2, 4)),
            (7, 9, 0.0, True, (6, 8)),
            (7, 9, 0.0, False, (7, 9)),
            (1500, 750, 0.072, False, (1392, 696)),  # 0.072 * 1500 / 2 is 53.999... in floating point
        ],
    )
    def test_values(self, height, width, ratio, even, expected):
        assert crop_size(height, width, ratio, even) == expected

    @pytest.mark.parametrize("permille", [0, 50, 100, 150, 200, 300])
    @pytest.mark.parametrize("even", [True, False])
    def test_matches_exact_rounding(self, permille, even):
        for size in range(4, 2200, 3):
            expected = reference_window(size, permille, even)[1]
            assert crop_size(size, size, permille / 1000.0, even) == (expected, expected), size

    def test_even_outputs(self):
        for height in range(2, 200):
            out_height, out_width = crop_size(height, height + 1, 0.1, even=True)
            assert out_height % 2 == 0 and out_width % 2 == 0

    @pytest.mark.parametrize(
        ("height", "width", "ratio", "even"),
        [
            (10, 10, -0.1, True),
            (10, 10, 1.0, True),
            (10, 10, float("nan"), True),
            (0, 10, 0.1, True),
            (10, -1, 0.1, True),
            (1, 10, 0.1, True),
            (10, 1, 0.5, True),
        ],
    )
    def test_errors(self, height, width, ratio, even):
        with pytest.raises(ValueError):
            crop_size(height, width, ratio, even)


class TestBorderCrop:
    def test_shapes(self):
        assert border_crop(torch.zeros(2, 3, 720, 1280)).shape == (2, 3, 648, 1152)
        assert border_crop(torch.zeros(720, 1280)).shape == (648, 1152)
        assert border_crop(torch.zeros(2, 4, 3, 21, 41)).shape == (2, 4, 3, 18, 36)
        assert border_crop(torch.zeros(21, 41), even=False).shape == (19, 37)

    @pytest.mark.parametrize("ratio_permille", [0, 100, 250])
    @pytest.mark.parametrize("even", [True, False])
    def test_matches_numpy_slicing(self, ratio_permille, even):
        frames = torch.randint(0, 256, (2, 3, 37, 50), dtype=torch.uint8)
        top, out_height = reference_window(37, ratio_permille, even)
        left, out_width = reference_window(50, ratio_permille, even)
        expected = frames.numpy()[..., top : top + out_height, left : left + out_width]
        out = border_crop(frames, ratio_permille / 1000.0, even)
        assert out.dtype == torch.uint8
        assert np.array_equal(out.numpy(), expected)

    def test_crops_five_percent_per_side(self):
        frames = torch.zeros(1, 1, 100, 200)
        frames[..., 5:95, 10:190] = 1.0  # the kept window at ratio 0.1
        out = border_crop(frames, 0.1)
        assert out.shape[-2:] == (90, 180)
        assert bool((out == 1.0).all())

    def test_output_is_a_view(self):
        frames = torch.rand(1, 3, 20, 30)
        out = border_crop(frames)
        assert out._base is frames

    def test_size_matches_crop_size(self):
        for height, width in [(20, 30), (33, 47), (720, 1280), (9, 11)]:
            out = border_crop(torch.zeros(height, width), 0.15)
            assert tuple(out.shape) == crop_size(height, width, 0.15)

    @pytest.mark.parametrize(
        ("frames", "ratio", "error"),
        [
            (np.zeros((10, 10)), 0.1, TypeError),
            (torch.zeros(10), 0.1, ValueError),
            (torch.zeros(10, 10), 1.5, ValueError),
            (torch.zeros(10, 10), -0.01, ValueError),
            (torch.zeros(1, 10), 0.1, ValueError),  # even=True leaves zero rows
        ],
    )
    def test_errors(self, frames, ratio, error):
        with pytest.raises(error):
            border_crop(frames, ratio)

    def test_module_rejects_bad_ratio(self):
        with pytest.raises(ValueError):
            BorderCrop(ratio=1.0)

    def test_gradcheck(self):
        frames = torch.rand(1, 1, 5, 6, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(lambda f: border_crop(f, 0.4), (frames,))
        out = border_crop(frames, 0.4)
        out.sum().backward()
        assert frames.grad.sum() == out.numel() == 8

    def test_module_equals_function(self):
        frames = torch.rand(2, 3, 40, 62)
        assert torch.equal(BorderCrop(0.2, even=False)(frames), border_crop(frames, 0.2, even=False))
        assert torch.equal(BorderCrop()(frames), border_crop(frames))

    @pytest.mark.filterwarnings("ignore::FutureWarning")
    def test_jit_script(self):
        frames = torch.randint(0, 256, (2, 3, 41, 63), dtype=torch.uint8)
        module = BorderCrop(0.1)
        scripted = torch.jit.script(module)
        assert torch.equal(scripted(frames), module(frames))
        assert torch.equal(scripted(frames[0]), module(frames[0]))


class TestCropBox:
    @pytest.mark.parametrize("ratio", [0.0, 0.1, 0.15, 0.2, 0.5])
    @pytest.mark.parametrize("size", [(48, 64), (37, 53), (720, 1280), (324, 576)])
    def test_matches_border_crop(self, ratio, size):
        height, width = size
        top, left, out_h, out_w = crop_box(height, width, ratio)
        assert (top, left, out_h, out_w) == crop_offset(height, width, ratio)
        rows = torch.arange(height)[:, None].expand(height, width)
        cols = torch.arange(width)[None, :].expand(height, width)
        cropped_rows, cropped_cols = border_crop(rows, ratio), border_crop(cols, ratio)
        assert cropped_rows[0, 0].item() == top and cropped_cols[0, 0].item() == left
        assert cropped_rows.shape == (out_h, out_w)

    def test_errors(self):
        with pytest.raises(ValueError, match="ratio"):
            crop_box(10, 10, 1.0)
        with pytest.raises(ValueError, match="positive"):
            crop_box(0, 10, 0.1)
