import math

import cv2
import numpy as np
import pytest
import torch

from stn_stab.synthesis import HomographyWarp, homography_warp


def smooth_image(height: int, width: int, channels: int = 1) -> np.ndarray:
    """``(H, W, C)`` float32 image in [0, 1] varying slowly (OpenCV interpolates with 1/32-pixel weights)."""
    y, x = np.mgrid[0:height, 0:width].astype(np.float64)
    layers = [
        0.5 + 0.25 * np.sin(x / 9.0 + c) * np.cos(y / 11.0 - 0.5 * c) + 0.2 * np.sin((x + y) / 17.0)
        for c in range(channels)
    ]
    return np.stack(layers, axis=-1).astype(np.float32)


def similarity_about_centre(height: int, width: int, degrees: float, scale: float, dx: float, dy: float):
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    a, b = scale * math.cos(math.radians(degrees)), scale * math.sin(math.radians(degrees))
    return np.array(
        [[a, -b, cx - a * cx + b * cy + dx], [b, a, cy - b * cx - a * cy + dy], [0.0, 0.0, 1.0]],
        dtype=np.float64,
    )


def to_tensor(image: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(image).permute(2, 0, 1)[None]


def inside_mask(dst_homo_src: np.ndarray, height: int, width: int, margin: float) -> np.ndarray:
    """Output pixels whose source position lies at least ``margin`` pixels inside the input frame."""
    y, x = np.mgrid[0:height, 0:width].astype(np.float64)
    pts = np.stack([x, y, np.ones_like(x)], axis=-1) @ np.linalg.inv(dst_homo_src).T
    sx, sy = pts[..., 0] / pts[..., 2], pts[..., 1] / pts[..., 2]
    return (sx >= margin) & (sx <= width - 1 - margin) & (sy >= margin) & (sy <= height - 1 - margin)


class TestHomographyWarp:
    def test_shapes(self):
        frames = torch.rand(2, 3, 8, 10)
        eye = torch.eye(3).repeat(2, 1, 1)
        assert homography_warp(frames, eye).shape == (2, 3, 8, 10)
        assert homography_warp(frames, eye, dsize=(5, 7)).shape == (2, 3, 5, 7)
        assert homography_warp(frames.double(), eye).dtype == torch.float64

    def test_identity_is_exact(self):
        frames = torch.rand(2, 3, 8, 10, dtype=torch.float64)
        out = homography_warp(frames, torch.eye(3, dtype=torch.float64).repeat(2, 1, 1))
        torch.testing.assert_close(out, frames, atol=1e-12, rtol=0)

    def test_whole_pixel_shift_moves_content_by_dst_homo_src(self):
        frames = torch.rand(1, 2, 6, 9, dtype=torch.float64)
        shift = torch.eye(3, dtype=torch.float64)[None].clone()
        shift[0, 0, 2], shift[0, 1, 2] = 2.0, 1.0  # x_dst = x_src + (2, 1)
        out = homography_warp(frames, shift)
        torch.testing.assert_close(out[..., 1:, 2:], frames[..., :-1, :-2], atol=1e-12, rtol=0)
        assert out[..., :1, :].abs().max() == 0 and out[..., :, :2].abs().max() == 0

    def test_matches_opencv_warp_perspective(self):
        height, width = 48, 64
        image = smooth_image(height, width, channels=3)
        matrix = similarity_about_centre(height, width, degrees=3.0, scale=1.05, dx=2.3, dy=-1.7)
        matrix[2, :2] = [2e-4, -1.5e-4]  # a little perspective
        expected = cv2.warpPerspective(
            image, matrix, (width, height), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT
        )
        out = homography_warp(to_tensor(image), torch.from_numpy(matrix).float()[None])
        out = out[0].permute(1, 2, 0).numpy()
        mask = inside_mask(matrix, height, width, margin=1.0)
        assert mask.mean() > 0.8
        err = np.abs(out - expected)[mask]
        assert err.max() < 1e-3, err.max()
        # the zero padding agrees too, away from the edge where OpenCV blends into the border
        outside = ~inside_mask(matrix, height, width, margin=-1.0)
        assert outside.sum() > 0
        assert np.abs(out[outside]).max() == 0 and np.abs(expected[outside]).max() == 0

    @pytest.mark.parametrize(
        ("padding_mode", "border_mode"),
        [("border", cv2.BORDER_REPLICATE), ("reflection", cv2.BORDER_REFLECT_101)],
    )
    def test_padding_modes_match_opencv(self, padding_mode, border_mode):
        height, width = 40, 52
        image = smooth_image(height, width)[..., 0]
        matrix = similarity_about_centre(height, width, degrees=-4.0, scale=0.9, dx=3.2, dy=2.6)
        expected = cv2.warpPerspective(
            image, matrix, (width, height), flags=cv2.INTER_LINEAR, borderMode=border_mode
        )
        out = homography_warp(
            to_tensor(image[..., None]), torch.from_numpy(matrix).float()[None], padding_mode=padding_mode
        )
        out = out[0, 0].numpy()
        assert not inside_mask(matrix, height, width, margin=0.0).all()  # the padding is exercised
        assert np.abs(out - expected).max() < 1e-3

    def test_nearest_mode_copies_pixels(self):
        frames = torch.rand(1, 1, 7, 9, dtype=torch.float64)
        shift = torch.eye(3, dtype=torch.float64)[None].clone()
        shift[0, 0, 2], shift[0, 1, 2] = 1.3, -1.8  # nearest source pixel: (x - 1, y + 2)
        out = homography_warp(frames, shift, mode="nearest")
        assert torch.equal(out[..., :-2, 1:], frames[..., 2:, :-1])

    def test_float64_homography_with_float32_frames(self):
        frames = torch.rand(1, 1, 6, 8)
        shift = torch.eye(3, dtype=torch.float64)[None].clone()
        shift[0, 0, 2] = 1.0
        out = homography_warp(frames, shift)
        assert out.dtype == torch.float32
        torch.testing.assert_close(out[..., 1:], frames[..., :-1])

    def test_batch_items_use_their_own_homography(self):
        frames = torch.rand(2, 1, 6, 8, dtype=torch.float64)
        homos = torch.eye(3, dtype=torch.float64).repeat(2, 1, 1)
        homos[1, 0, 2] = 1.0
        out = homography_warp(frames, homos)
        torch.testing.assert_close(out[0], frames[0], atol=1e-12, rtol=0)
        torch.testing.assert_close(out[1, ..., 1:], frames[1, ..., :-1], atol=1e-12, rtol=0)

    @pytest.mark.parametrize(
        ("frames", "homos", "kwargs", "error"),
        [
            (np.zeros((1, 1, 4, 4)), torch.eye(3)[None], {}, TypeError),
            (torch.rand(1, 1, 4, 4), np.eye(3)[None], {}, TypeError),
            (torch.zeros(1, 1, 4, 4, dtype=torch.uint8), torch.eye(3)[None], {}, TypeError),
            (torch.rand(1, 1, 4, 4), torch.eye(3, dtype=torch.int64)[None], {}, TypeError),
            (torch.rand(1, 4, 4), torch.eye(3)[None], {}, ValueError),
            (torch.rand(1, 1, 4, 4), torch.eye(3), {}, ValueError),
            (torch.rand(1, 1, 4, 4), torch.eye(4)[None], {}, ValueError),
            (torch.rand(2, 1, 4, 4), torch.eye(3)[None], {}, ValueError),
            (torch.rand(1, 1, 4, 4), torch.eye(3)[None], {"dsize": (0, 4)}, ValueError),
            (torch.rand(1, 1, 4, 4), torch.eye(3)[None], {"mode": "bicubic_typo"}, ValueError),
            (torch.rand(1, 1, 4, 4), torch.eye(3)[None], {"padding_mode": "fill"}, ValueError),
        ],
    )
    def test_errors(self, frames, homos, kwargs, error):
        with pytest.raises(error):
            homography_warp(frames, homos, **kwargs)

    def test_module_rejects_bad_config(self):
        with pytest.raises(ValueError):
            HomographyWarp(mode="area")
        with pytest.raises(ValueError):
            HomographyWarp(padding_mode="constant")

    def test_gradcheck(self):
        frames = torch.rand(1, 1, 5, 6, dtype=torch.float64, requires_grad=True)
        homos = torch.tensor(
            [[[1.02, 0.03, 0.31], [-0.02, 0.97, -0.23], [1e-3, -2e-3, 1.0]]],
            dtype=torch.float64,
            requires_grad=True,
        )
        assert torch.autograd.gradcheck(homography_warp, (frames, homos), eps=1e-6, atol=1e-5)
        border = lambda f, h: homography_warp(f, h, padding_mode="border")  # noqa: E731
        assert torch.autograd.gradcheck(border, (frames, homos), eps=1e-6, atol=1e-5)

    def test_module_equals_function(self):
        frames = torch.rand(2, 3, 8, 10)
        homos = torch.eye(3).repeat(2, 1, 1) + 0.02 * torch.randn(2, 3, 3)
        module = HomographyWarp(mode="bilinear", padding_mode="reflection")
        expected = homography_warp(frames, homos, (6, 9), padding_mode="reflection")
        assert torch.equal(module(frames, homos, (6, 9)), expected)

    @pytest.mark.filterwarnings("ignore::FutureWarning")
    def test_jit_script(self):
        frames = torch.rand(2, 3, 8, 10)
        homos = torch.eye(3).repeat(2, 1, 1) + 0.02 * torch.randn(2, 3, 3)
        module = HomographyWarp(padding_mode="border")
        scripted = torch.jit.script(module)
        torch.testing.assert_close(scripted(frames, homos), module(frames, homos))
        torch.testing.assert_close(scripted(frames, homos, (4, 5)), module(frames, homos, (4, 5)))
