import time

import numpy as np
import pytest
import torch

from stn_stab.synthesis import IntegerTranslate, integer_translate


def reference_translate(frames: np.ndarray, shifts: np.ndarray) -> np.ndarray:
    """numpy reference: roll each frame by the whole-pixel shift and zero what wrapped around."""
    out = np.zeros_like(frames)
    height, width = frames.shape[-2:]
    for b, (dx, dy) in enumerate(shifts.astype(np.int64)):
        if abs(dx) >= width or abs(dy) >= height:
            continue
        moved = np.roll(frames[b], (dy, dx), axis=(-2, -1))
        if dy > 0:
            moved[..., :dy, :] = 0
        elif dy < 0:
            moved[..., dy:, :] = 0
        if dx > 0:
            moved[..., :, :dx] = 0
        elif dx < 0:
            moved[..., :, dx:] = 0
        out[b] = moved
    return out


def random_frames(shape, dtype: torch.dtype, seed: int = 0) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    if dtype.is_floating_point:
        return torch.rand(shape, generator=gen, dtype=dtype) + 0.1  # no zeros, so padding is visible
    return torch.randint(1, 120, shape, generator=gen).to(dtype)


SHIFTS = [
    [0, 0],
    [1, 0],
    [0, 1],
    [-1, 0],
    [0, -1],
    [3, -2],
    [-4, 5],
    [6, 1],
    [-6, -4],
    [7, 0],
    [0, 5],
    [-7, 2],
    [100, 100],
    [-9, 0],
    [2, -50],
]


class TestIntegerTranslate:
    @pytest.mark.parametrize("dtype", [torch.uint8, torch.float32])
    def test_exported_program_matches_numpy_reference(self, dtype):
        # torch.export takes the gather implementation (no value-dependent slicing)
        class Translate(torch.nn.Module):
            def forward(self, frames: torch.Tensor, shift: torch.Tensor) -> torch.Tensor:
                return integer_translate(frames, shift)

        frames = random_frames((len(SHIFTS), 3, 5, 7), dtype)
        shifts = torch.tensor(SHIFTS, dtype=torch.float32)
        program = torch.export.export(Translate(), (frames, shifts), strict=False)
        expected = torch.from_numpy(reference_translate(frames.numpy(), np.array(SHIFTS)))
        assert torch.equal(program.module()(frames, shifts), expected)

    def test_shape_and_dtype(self):
        frames = random_frames((2, 3, 5, 7), torch.uint8)
        out = integer_translate(frames, torch.tensor([[1.0, 2.0], [-1.0, 0.0]]))
        assert out.shape == frames.shape and out.dtype == torch.uint8

    @pytest.mark.parametrize("dtype", [torch.uint8, torch.int16, torch.float32, torch.float64])
    def test_matches_numpy_reference_bit_for_bit(self, dtype):
        height, width = 5, 7  # SHIFTS include 0, +-1, the frame size (7, 5) and beyond
        frames = random_frames((len(SHIFTS), 3, height, width), dtype)
        shifts = torch.tensor(SHIFTS, dtype=torch.float32)
        out = integer_translate(frames, shifts)
        expected = torch.from_numpy(reference_translate(frames.numpy(), np.array(SHIFTS)))
        assert torch.equal(out, expected)

    def test_direction_and_padding(self):
        frames = torch.arange(1, 13, dtype=torch.uint8).reshape(1, 1, 3, 4)
        out = integer_translate(frames, torch.tensor([[1, 1]]))  # content moves right and down
        expected = torch.tensor([[0, 0, 0, 0], [0, 1, 2, 3], [0, 5, 6, 7]], dtype=torch.uint8)
        assert torch.equal(out[0, 0], expected)
        out = integer_translate(frames, torch.tensor([[-2, 0]]))
        expected = torch.tensor([[3, 4, 0, 0], [7, 8, 0, 0], [11, 12, 0, 0]], dtype=torch.uint8)
        assert torch.equal(out[0, 0], expected)

    def test_outputs_are_copies_of_input_pixels(self):
        frames = torch.rand(1, 3, 16, 20, dtype=torch.float64)
        out = integer_translate(frames, torch.tensor([[2.7, -3.2]]))  # rounds to (3, -3)
        assert torch.equal(out[..., :-3, 3:], frames[..., 3:, :-3])
        assert out[..., -3:, :].abs().max() == 0 and out[..., :, :3].abs().max() == 0

    def test_rounding_is_torch_round(self):
        values = [0.5, 1.5, 2.5, -0.5, -1.5, 2.4999, 2.6, -2.6, 0.49]
        expected = [0, 2, 2, 0, -2, 2, 3, -3, 0]  # ties to even
        frames = random_frames((len(values), 1, 9, 9), torch.float32)
        shift = torch.tensor([[v, 0.0] for v in values])
        out = integer_translate(frames, shift)
        reference = reference_translate(frames.numpy(), np.array([[e, 0] for e in expected]))
        assert torch.equal(out, torch.from_numpy(reference))

    @pytest.mark.parametrize("shift_dtype", [torch.int64, torch.int32, torch.float64, torch.float16])
    def test_shift_dtypes(self, shift_dtype):
        frames = random_frames((2, 2, 6, 8), torch.uint8)
        shift = torch.tensor([[2, -1], [-3, 4]]).to(shift_dtype)
        expected = reference_translate(frames.numpy(), np.array([[2, -1], [-3, 4]]))
        assert torch.equal(integer_translate(frames, shift), torch.from_numpy(expected))

    def test_huge_shifts_give_zero_frames(self):
        frames = random_frames((3, 1, 4, 5), torch.float32)
        out = integer_translate(frames, torch.tensor([[1e30, 0.0], [0.0, -1e30], [5.0, 4.0]]))
        assert out.abs().max() == 0

    def test_non_contiguous_input(self):
        frames = random_frames((2, 6, 8, 3), torch.uint8).permute(0, 3, 1, 2)  # channels-last view
        shift = torch.tensor([[1, 2], [-2, -1]])
        expected = reference_translate(frames.contiguous().numpy(), shift.numpy())
        assert torch.equal(integer_translate(frames, shift), torch.from_numpy(expected))

    @pytest.mark.parametrize(
        ("frames", "shift", "error"),
        [
            (np.zeros((1, 1, 4, 4)), torch.zeros(1, 2), TypeError),
            (torch.zeros(1, 1, 4, 4), [[0.0, 0.0]], TypeError),
            (torch.zeros(1, 1, 4, 4), torch.zeros(1, 2, dtype=torch.bool), TypeError),
            (torch.zeros(1, 1, 4, 4), torch.zeros(1, 2, dtype=torch.complex64), TypeError),
            (torch.zeros(1, 4, 4), torch.zeros(1, 2), ValueError),
            (torch.zeros(1, 1, 4, 4), torch.zeros(2), ValueError),
            (torch.zeros(1, 1, 4, 4), torch.zeros(1, 3), ValueError),
            (torch.zeros(2, 1, 4, 4), torch.zeros(1, 2), ValueError),
            (torch.zeros(1, 1, 4, 4), torch.tensor([[float("nan"), 0.0]]), ValueError),
            (torch.zeros(1, 1, 4, 4), torch.tensor([[0.0, float("inf")]]), ValueError),
        ],
    )
    def test_errors(self, frames, shift, error):
        with pytest.raises(error):
            integer_translate(frames, shift)

    def test_gradcheck_frames(self):
        frames = torch.rand(1, 1, 5, 6, dtype=torch.float64, requires_grad=True)
        for shift in ([1.0, -2.0], [-3.4, 0.6], [9.0, 0.0]):
            shift = torch.tensor([shift], dtype=torch.float64)
            assert torch.autograd.gradcheck(lambda f, s=shift: integer_translate(f, s), (frames,))

    def test_no_gradient_reaches_shift(self):
        frames = torch.rand(1, 1, 5, 6, requires_grad=True)
        shift = torch.tensor([[1.2, -0.7]], requires_grad=True)
        integer_translate(frames, shift).sum().backward()
        assert shift.grad is None
        assert frames.grad is not None
        # each moved pixel receives exactly the gradient of its copy, padded ones none: 4 x 5 inputs survive
        assert frames.grad.sum() == 20

    def test_module_equals_function(self):
        frames = random_frames((2, 3, 6, 8), torch.uint8)
        shift = torch.tensor([[1.0, -2.0], [3.0, 0.0]])
        assert torch.equal(IntegerTranslate()(frames, shift), integer_translate(frames, shift))

    @pytest.mark.filterwarnings("ignore::FutureWarning")
    @pytest.mark.parametrize("dtype", [torch.uint8, torch.float32])
    def test_jit_script(self, dtype):
        frames = random_frames((len(SHIFTS), 3, 5, 7), dtype)
        shift = torch.tensor(SHIFTS, dtype=torch.float32) + 0.3
        module = IntegerTranslate()
        scripted = torch.jit.script(module)
        assert torch.equal(scripted(frames, shift), module(frames, shift))
        assert torch.equal(scripted(frames, shift.long()), module(frames, shift.long()))


@pytest.mark.slow
@pytest.mark.parametrize("dtype", [torch.uint8, torch.float32])
def test_benchmark_720p_batch_8(dtype):
    frames = random_frames((8, 3, 720, 1280), dtype)
    shift = torch.tensor([[(-1) ** b * 7.0 * b, 3.0 * b - 10.0] for b in range(8)])
    integer_translate(frames, shift)  # warm up
    runs = 10
    start = time.perf_counter()
    for _ in range(runs):
        out = integer_translate(frames, shift)
    ms = (time.perf_counter() - start) / runs * 1e3
    print(f"integer_translate 8x3x720x1280 {dtype}: {ms:.1f} ms")
    assert torch.equal(out[1, :, :-7, :-7], frames[1, :, 7:, 7:])  # b = 1 moves by (-7, -7)
    assert ms < 1000.0
