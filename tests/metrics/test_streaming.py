"""The streaming entry points of the metric classes and the working-resolution helpers."""

import cv2
import numpy as np
import pytest
import torch

from stn_stab.metrics import (
    CroppingRatio,
    FeatureDisplacement,
    InterframeTransformationFidelity,
    ResolutionPreservation,
    StabilityScore,
    VideoMSE,
    VideoSSIM,
)
from stn_stab.metrics.functional import camera_path_from_homographies, estimate_homographies, feature_displacement
from stn_stab.metrics.functional._features import (
    gray_from_rgb_uint8,
    jpeg_num_bytes,
    jpeg_num_bytes_rgb_uint8,
    resize_matrix,
    to_full_resolution,
    to_gray_uint8,
    working_shape,
)
from stn_stab.metrics.functional.no_reference import WorkingFeatures, accumulate_camera_path
from stn_stab.metrics.functional.reference import (
    mse_of_uint8_pair,
    ssim_of_uint8_pair,
    video_mse_per_frame,
    video_ssim_per_frame,
)


def _textured(height, width, seed=0):
    """An ``(H, W, 3)`` uint8 frame with detail at several scales."""
    rng = np.random.default_rng(seed)
    image = np.zeros((height, width, 3), np.float32)
    for scale in (32, 8, 2):
        small = rng.random((height // scale + 2, width // scale + 2, 3)).astype(np.float32)
        image += cv2.resize(small, (width, height), interpolation=cv2.INTER_CUBIC)
    image -= image.min()
    return (255 * image / image.max()).astype(np.uint8)


def _as_float(frames):
    return torch.from_numpy(np.stack(frames)).permute(0, 3, 1, 2).float() / 255.0


@pytest.fixture(scope="module")
def frames():
    rng = np.random.default_rng(1)
    base = [_textured(60, 84, seed) for seed in range(5)]
    noisy = [np.clip(f.astype(np.int16) + rng.integers(-30, 30, f.shape), 0, 255).astype(np.uint8) for f in base]
    return base, noisy


class TestUint8Twins:
    def test_ssim_equals_torchmetrics(self, frames):
        base, noisy = frames
        expected = video_ssim_per_frame(_as_float(base), _as_float(noisy))
        got = torch.tensor([ssim_of_uint8_pair(a, b) for a, b in zip(base, noisy, strict=True)], dtype=torch.float64)
        torch.testing.assert_close(got, expected.double(), atol=1e-5, rtol=0)
        assert ssim_of_uint8_pair(base[0], base[0]) == pytest.approx(1.0, abs=1e-6)

    def test_mse_equals_torchmetrics(self, frames):
        base, noisy = frames
        expected = video_mse_per_frame(_as_float(base), _as_float(noisy))
        got = torch.tensor([mse_of_uint8_pair(a, b) for a, b in zip(base, noisy, strict=True)], dtype=torch.float64)
        torch.testing.assert_close(got, expected.double(), atol=0, rtol=1e-5)
        assert mse_of_uint8_pair(base[0], base[0]) == 0.0

    def test_shape_errors(self, frames):
        base, _ = frames
        with pytest.raises(ValueError, match="uint8"):
            ssim_of_uint8_pair(base[0], base[0][:-1])
        with pytest.raises(ValueError, match="uint8"):
            mse_of_uint8_pair(base[0], base[0].astype(np.float32))

    def test_gray_and_jpeg_as_the_float_path(self, frames):
        base, _ = frames
        as_float = _as_float(base[:1])[0]
        assert np.array_equal(gray_from_rgb_uint8(base[0]), to_gray_uint8(as_float))
        assert jpeg_num_bytes_rgb_uint8(base[0]) == jpeg_num_bytes(as_float)


class TestDecodedUpdates:
    def test_equal_the_float_updates(self, frames):
        base, noisy = frames
        for metric_type in (VideoMSE, VideoSSIM):
            by_floats, by_bytes = metric_type(), metric_type()
            by_floats.update(_as_float(base), _as_float(noisy))
            by_bytes.update_decoded(base[:2], noisy[:2])
            by_bytes.update_decoded(base[2:], noisy[2:])
            assert float(by_bytes.compute()) == pytest.approx(float(by_floats.compute()), abs=1e-5)
        by_floats, by_bytes = InterframeTransformationFidelity(), InterframeTransformationFidelity()
        by_floats.update(_as_float(noisy))
        by_bytes.update_decoded(noisy[:3])
        by_bytes.update_decoded(noisy[3:])
        assert float(by_bytes.compute()) == pytest.approx(float(by_floats.compute()), abs=1e-4)

    def test_an_update_entry_point_clears_the_cached_result(self, frames):
        base, noisy = frames
        metric = VideoMSE()
        metric.update_decoded(base[:1], base[:1])
        assert float(metric.compute()) == 0.0
        metric.update_decoded(base[1:2], noisy[1:2])  # must not return the cached 0
        assert float(metric.compute()) > 0.0

    def test_resolution_preservation_from_sizes(self, frames):
        base, noisy = frames
        metric = ResolutionPreservation()
        metric.update(_as_float(noisy), _as_float(base))
        from_sizes = ResolutionPreservation()
        pixels = base[0].shape[0] * base[0].shape[1]
        from_sizes.update_from_sizes(torch.tensor([jpeg_num_bytes_rgb_uint8(f) / pixels for f in noisy]),
                                     torch.tensor([jpeg_num_bytes_rgb_uint8(f) / pixels for f in base]))
        assert float(from_sizes.compute()) == pytest.approx(float(metric.compute()), rel=1e-6)


class TestWorkingResolution:
    def test_working_shape(self):
        assert working_shape(720, 1280, 640) == (360, 640)
        assert working_shape(1080, 1920, 640) == (360, 640)
        assert working_shape(668, 1190, 640) == (359, 640)
        assert working_shape(240, 320, 640) == (240, 320)  # never enlarged
        assert working_shape(720, 1280, None) == (720, 1280)
        with pytest.raises(ValueError, match="working_size"):
            working_shape(720, 1280, 8)
        with pytest.raises(TypeError, match="working_size"):
            working_shape(720, 1280, 640.0)

    def test_resize_matrix_follows_opencv(self):
        # a single bright 2x2 block at (x, y) = (40..41, 20..21) of a 64x80 frame: its centre maps by the matrix
        image = np.zeros((64, 80), np.float32)
        image[20:22, 40:42] = 1.0
        small = cv2.resize(image, (40, 32), interpolation=cv2.INTER_AREA)
        ys, xs = np.nonzero(small > 0.1)
        centre = np.array([xs.mean(), ys.mean(), 1.0])
        mapped = resize_matrix(64, 80, 32, 40) @ np.array([40.5, 20.5, 1.0])
        np.testing.assert_allclose(mapped[:2], centre[:2], atol=1e-6)

    def test_homography_back_in_full_pixels(self):
        small_homo_full = resize_matrix(720, 1280, 360, 640)
        shift_small = np.array([[1.0, 0.0, 3.0], [0.0, 1.0, -1.5], [0.0, 0.0, 1.0]])
        full = to_full_resolution(shift_small, small_homo_full, small_homo_full)
        np.testing.assert_allclose(full, [[1, 0, 6.0], [0, 1, -3.0], [0, 0, 1]], atol=1e-12)

    def test_fit_at_working_resolution_recovers_a_known_shift(self):
        frame = _textured(240, 320, 3)
        moved = np.roll(frame, 6, axis=1)  # 6 px right
        features = WorkingFeatures("auto", working_size=160)
        fitted = features.fit(features.describe(gray_from_rgb_uint8(frame)),
                              features.describe(gray_from_rgb_uint8(moved)))
        assert fitted is not None
        assert fitted[0, 2] == pytest.approx(6.0, abs=0.3) and fitted[1, 2] == pytest.approx(0.0, abs=0.3)

    def test_displacement_in_full_frame_pixels(self):
        frame = _textured(240, 320, 4)
        video = _as_float([frame, frame])
        moved = _as_float([np.roll(frame, 4, axis=1)] * 2)
        full = feature_displacement(moved, video)
        half = feature_displacement(moved, video, working_size=160)
        assert float(full["dx_px"]) == pytest.approx(4.0, abs=0.1)
        assert float(half["dx_px"]) == pytest.approx(4.0, abs=0.2)
        assert float(half["dx"]) == pytest.approx(float(half["dx_px"]) / 320, rel=1e-6)
        metric = FeatureDisplacement(working_size=160)
        metric.update(moved, video)
        assert float(metric.compute()["dx_px"]) == pytest.approx(float(half["dx_px"]), rel=1e-6)

    def test_cropping_ratio_class_at_working_resolution(self):
        frame = _textured(240, 320, 5)
        video = _as_float([frame] * 3)
        crop = video[..., 12:-12, 16:-16]  # a 10 % crop, upscaled back by the metric: scale 1 / 0.9
        out_homo_in, valid = estimate_homographies(video, crop, working_size=160)
        assert bool(valid.all())
        metric = CroppingRatio(working_size=160)
        metric.update(crop, video)
        assert float(metric.compute()["cropping_ratio"]) == pytest.approx(0.9, abs=0.01)


class TestStreamedPath:
    def test_chunks_give_the_whole_path(self):
        generator = torch.Generator().manual_seed(0)
        steps = torch.eye(3, dtype=torch.float64).repeat(11, 1, 1)
        steps[:, :2, :] += 0.01 * torch.randn(11, 2, 3, generator=generator, dtype=torch.float64)
        whole = camera_path_from_homographies(steps)
        rows, state = accumulate_camera_path(steps[:4], torch.eye(3, dtype=torch.float64), first=True)
        more, state = accumulate_camera_path(steps[4:], state, first=False)
        assert torch.equal(torch.cat([rows, more]), whole)

    def test_stability_update_from_homographies_equals_frames(self):
        frames = _as_float([np.roll(_textured(120, 160, 6), 2 * t, axis=1) for t in range(6)])
        by_frames, by_fits = StabilityScore(), StabilityScore()
        by_frames.update(frames[:4])
        by_frames.update(frames[4:])
        features = WorkingFeatures()
        described = [features.describe(to_gray_uint8(f)) for f in frames]
        fits = [features.fit(a, b) for a, b in zip(described[:-1], described[1:], strict=True)]
        by_fits.update_from_homographies(torch.from_numpy(np.stack(fits)), torch.ones(len(fits), dtype=torch.bool))
        for key, value in by_frames.compute().items():
            assert float(by_fits.compute()[key]) == pytest.approx(float(value), abs=1e-9), key
