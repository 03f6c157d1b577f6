import numpy as np
import pytest
import torch

from stn_stab.synthesis.crop import crop_offset
from stn_stab.synthesis.integer_translate import integer_translate
from stn_stab.synthesis.opencv_warp import warp_perspective_uint8
from stn_stab.synthesis.yuv420_render import chroma_homography, render_i420, split_i420


def planes(num: int = 3, height: int = 48, width: int = 64, seed: int = 0):
    gen = torch.Generator().manual_seed(seed)
    y = torch.randint(0, 256, (num, height, width), generator=gen, dtype=torch.uint8)
    u = torch.randint(0, 256, (num, height // 2, width // 2), generator=gen, dtype=torch.uint8)
    v = torch.randint(0, 256, (num, height // 2, width // 2), generator=gen, dtype=torch.uint8)
    return y, u, v


def packed(y, u, v) -> torch.Tensor:
    # written through split_i420's views; test_matches_pyav_layout checks the layout against PyAV
    num, height, width = y.shape
    out = torch.empty(num, height * 3 // 2, width, dtype=torch.uint8)
    for plane, values in zip(split_i420(out), (y, u, v), strict=True):
        plane.copy_(values)
    return out


def translations(shifts) -> torch.Tensor:
    homo = torch.eye(3).repeat(len(shifts), 1, 1)
    homo[:, 0, 2] = torch.tensor([s[0] for s in shifts], dtype=torch.float32)
    homo[:, 1, 2] = torch.tensor([s[1] for s in shifts], dtype=torch.float32)
    return homo


class TestSplitPack:
    @pytest.mark.parametrize("height", [48, 50])  # H / 2 odd: chroma planes straddle rows
    def test_round_trip(self, height):
        y, u, v = planes(height=height)
        frames = packed(y, u, v)
        assert frames.shape == (3, height * 3 // 2, 64)
        y2, u2, v2 = split_i420(frames)
        assert torch.equal(y2, y) and torch.equal(u2, u) and torch.equal(v2, v)

    def test_matches_pyav_layout(self):
        av = pytest.importorskip("av")
        y, u, v = planes(num=1)
        frame = av.VideoFrame.from_ndarray(packed(y, u, v)[0].numpy(), format="yuv420p")
        assert np.array_equal(np.frombuffer(frame.planes[0], np.uint8).reshape(48, -1)[:, :64], y[0].numpy())
        assert np.array_equal(np.frombuffer(frame.planes[1], np.uint8).reshape(24, -1)[:, :32], u[0].numpy())
        assert np.array_equal(np.frombuffer(frame.planes[2], np.uint8).reshape(24, -1)[:, :32], v[0].numpy())

    def test_errors(self):
        with pytest.raises(ValueError, match="I420"):
            split_i420(torch.zeros(2, 10, 8, dtype=torch.uint8))  # 10 rows is not 3 H / 2
        with pytest.raises(ValueError, match="I420"):
            split_i420(torch.zeros(2, 9, 7, dtype=torch.uint8))


class TestChromaHomography:
    def test_translation_halves(self):
        homo = translations([(6.0, -4.0), (3.0, 1.0)]).double()
        chroma = chroma_homography(homo)
        assert torch.allclose(chroma[:, :2, :2], torch.eye(2, dtype=torch.float64).expand(2, 2, 2))
        assert torch.allclose(chroma[:, :2, 2], homo[:, :2, 2] / 2)

    def test_maps_sample_positions(self):
        # a chroma sample at luma (2i + sx, 2j + 0.5) must land where the luma homography sends that point
        gen = torch.Generator().manual_seed(3)
        homo = torch.eye(3, dtype=torch.float64) + 0.01 * torch.randn(3, 3, generator=gen, dtype=torch.float64)
        homo[2, 2] = 1.0
        for siting in (0.0, 0.5):
            chroma = chroma_homography(homo[None], siting)[0]
            i, j = 5.0, 7.0
            luma_in = torch.tensor([2 * i + siting, 2 * j + 0.5, 1.0], dtype=torch.float64)
            luma_out = homo @ luma_in
            luma_out = luma_out / luma_out[2]
            c = chroma @ torch.tensor([i, j, 1.0], dtype=torch.float64)
            c = c / c[2]
            assert torch.allclose(torch.stack([2 * c[0] + siting, 2 * c[1] + 0.5]), luma_out[:2], atol=1e-9)


class TestRenderI420:
    def test_translate_luma_equals_integer_translate(self):
        y, u, v = planes()
        homo = translations([(3.4, -2.6), (-7.0, 5.0), (0.5, 1.5)])  # ties round to even, as torch.round
        out = render_i420(packed(y, u, v), homo, "translate", 0.1, black_level=0)
        top, left, out_h, out_w = crop_offset(48, 64, 0.1)
        expected = integer_translate(y[:, None], homo[:, :2, 2])[:, 0, top:top + out_h, left:left + out_w]
        out_y, out_u, _ = split_i420(out)
        assert out.shape == (3, out_h * 3 // 2, out_w)
        assert torch.equal(out_y, expected)

    def test_translate_even_shift_moves_chroma_exactly(self):
        y, u, v = planes()
        out = render_i420(packed(y, u, v), translations([(4.0, -2.0)] * 3), "translate", 0.0)
        _, out_u, out_v = split_i420(out)
        # content moves 2 chroma samples right and 1 up; new columns / rows are neutral
        assert torch.equal(out_u[:, :-1, 2:], u[:, 1:, :-2]) and torch.equal(out_v[:, :-1, 2:], v[:, 1:, :-2])
        assert out_u[:, :, :2].eq(128).all() and out_u[:, -1].eq(128).all()

    def test_translate_odd_shift_averages_chroma(self):
        y, u, v = planes(num=1)
        out = render_i420(packed(y, u, v), translations([(1.0, 0.0)]), "translate", 0.0)
        _, out_u, _ = split_i420(out)
        # half a chroma sample: the mean of the two neighbours (OpenCV's 1/32 fixed-point weights round)
        mean = (u[0, :, :-1].int() + u[0, :, 1:].int()) / 2.0
        assert (out_u[0, :, 1:].double() - mean).abs().max() <= 1.0

    def test_warp_luma_equals_opencv_rgb_path(self):
        y, u, v = planes()
        gen = torch.Generator().manual_seed(1)
        homo = torch.eye(3, dtype=torch.float64).repeat(3, 1, 1)
        homo[:, :2, :2] += 0.02 * torch.randn(3, 2, 2, generator=gen, dtype=torch.float64)
        homo[:, :2, 2] = 8.0 * torch.randn(3, 2, generator=gen, dtype=torch.float64)
        out = render_i420(packed(y, u, v), homo, "warp", 0.1, black_level=16)
        top, left, out_h, out_w = crop_offset(48, 64, 0.1)
        crop = torch.eye(3, dtype=torch.float64)
        crop[0, 2], crop[1, 2] = -float(left), -float(top)
        # the CLI's uint8 RGB path warps every channel like this; black there is 0, here the luma black level
        expected = warp_perspective_uint8(y[:, None], crop @ homo, (out_h, out_w))[:, 0]
        out_y, _, _ = split_i420(out)
        coverage = warp_perspective_uint8(torch.full_like(y[:, None], 255), crop @ homo, (out_h, out_w))[:, 0]
        inside, outside = coverage == 255, coverage == 0
        assert inside.float().mean() > 0.6 and outside.sum() > 0
        assert torch.equal(out_y[inside], expected[inside])
        assert out_y[outside].eq(16).all()

    def test_identity_is_exact(self):
        y, u, v = planes()
        frames = packed(y, u, v)
        eye = torch.eye(3).repeat(3, 1, 1)
        for synthesis in ("translate", "warp"):
            assert torch.equal(render_i420(frames, eye, synthesis, 0.0), frames)

    def test_errors(self):
        frames = packed(*planes())
        with pytest.raises(TypeError, match="uint8"):
            render_i420(frames.float(), torch.eye(3).repeat(3, 1, 1), "warp", 0.1)
        with pytest.raises(ValueError, match="shape"):
            render_i420(frames, torch.eye(3).repeat(2, 1, 1), "warp", 0.1)
        with pytest.raises(ValueError, match="synthesis"):
            render_i420(frames, torch.eye(3).repeat(3, 1, 1), "rotate", 0.1)


class TestHalfShiftPlane:
    """The translate systems' chroma: a shift by half samples (whole luma pixels on the 4:2:0 grid)."""

    SIZES = [(18, 32, 18, 32), (18, 32, 14, 26), (19, 33, 16, 30)]  # plane (h, w), output (h, w)
    SHIFTS = [(dx2, dy2) for dx2 in (-67, -8, -3, -1, 0, 1, 2, 5, 66) for dy2 in (-37, -2, -1, 0, 3, 36)]

    @staticmethod
    def rounded_mean_of_whole_shifts(plane, dx2, dy2, out_shape, fill):
        # the definition: the mean of the whole-sample shifts around the half one, rounded half up
        from stn_stab.synthesis.yuv420_render import _shift_plane

        taps_x = [dx2 // 2] if dx2 % 2 == 0 else [dx2 // 2, dx2 // 2 + 1]
        taps_y = [dy2 // 2] if dy2 % 2 == 0 else [dy2 // 2, dy2 // 2 + 1]
        total = np.zeros(out_shape, np.int64)
        for dy in taps_y:
            for dx in taps_x:
                tap = np.empty(out_shape, np.uint8)
                _shift_plane(plane, dx, dy, 0, 0, tap, fill)
                total += tap
        count = len(taps_x) * len(taps_y)
        return ((total + count // 2) // count).astype(np.uint8)

    def test_equals_the_rounded_mean(self):
        from stn_stab.synthesis.yuv420_render import _half_shift_plane

        rng = np.random.default_rng(0)
        for h, w, out_h, out_w in self.SIZES:
            plane = rng.integers(0, 256, (h, w), dtype=np.uint8)
            for dx2, dy2 in self.SHIFTS:
                out = np.empty((out_h, out_w), np.uint8)
                _half_shift_plane(plane, dx2, dy2, out, 128)
                expected = self.rounded_mean_of_whole_shifts(plane, dx2, dy2, (out_h, out_w), 128)
                assert np.array_equal(out, expected), (h, w, dx2, dy2)

    def test_within_one_of_opencv_bilinear(self):
        # the reference: cv2.warpPerspective of the chroma homography of the luma translation
        from stn_stab.synthesis.yuv420_render import NEUTRAL_CHROMA, _half_shift_plane, _warp_plane

        rng = np.random.default_rng(1)
        for h, w, out_h, out_w in self.SIZES:
            plane = rng.integers(0, 256, (h, w), dtype=np.uint8)
            for dx2, dy2 in self.SHIFTS:
                luma = torch.eye(3, dtype=torch.float64)[None].clone()
                luma[0, 0, 2], luma[0, 1, 2] = dx2, dy2
                reference = np.empty((out_h, out_w), np.uint8)
                _warp_plane(plane, chroma_homography(luma).numpy()[0], reference, NEUTRAL_CHROMA)
                out = np.empty((out_h, out_w), np.uint8)
                _half_shift_plane(plane, dx2, dy2, out, NEUTRAL_CHROMA)
                assert np.abs(out.astype(int) - reference).max() <= 1, (h, w, dx2, dy2)

    def test_even_shifts_copy_and_far_shifts_fill(self):
        from stn_stab.synthesis.yuv420_render import _half_shift_plane

        plane = np.arange(18 * 32, dtype=np.uint8).reshape(18, 32)
        out = np.empty((18, 32), np.uint8)
        _half_shift_plane(plane, 4, -2, out, 7)  # 2 right, 1 up: whole samples
        assert np.array_equal(out[:-1, 2:], plane[1:, :-2]) and (out[-1] == 7).all() and (out[:, :2] == 7).all()
        _half_shift_plane(plane, 65, 0, out, 7)  # beyond the frame: fill only
        assert (out == 7).all()
