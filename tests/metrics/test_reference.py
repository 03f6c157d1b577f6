import cv2
import numpy as np
import pytest
import torch
from skimage.metrics import structural_similarity
from torchmetrics.image import StructuralSimilarityIndexMeasure
from torchmetrics.regression import MeanSquaredError

from stn_stab.metrics import FeatureDisplacement, FinalResolution, ResolutionPreservation, VideoMSE, VideoSSIM
from stn_stab.metrics.functional import (
    center_crop_to_match,
    feature_displacement,
    final_resolution,
    resolution_preservation,
    video_mse,
    video_mse_per_frame,
    video_ssim,
    video_ssim_per_frame,
)


def _noisy(video: torch.Tensor, std: float = 0.05, seed: int = 0) -> torch.Tensor:
    generator = torch.Generator().manual_seed(seed)
    return (video + std * torch.randn(video.shape, generator=generator)).clamp(0.0, 1.0)


class TestCenterCropToMatch:
    def test_shapes_and_values(self):
        a = torch.arange(2 * 3 * 9 * 12, dtype=torch.float32).reshape(2, 3, 9, 12)
        b = torch.zeros(2, 3, 6, 15)
        a_crop, b_crop = center_crop_to_match(a, b)
        assert a_crop.shape == (2, 3, 6, 12)
        assert b_crop.shape == (2, 3, 6, 12)
        # Height margin 3 of a: 1 row on top, 2 at the bottom. Width margin 3 of b: 1 column left.
        torch.testing.assert_close(a_crop, a[..., 1:7, :])
        torch.testing.assert_close(b_crop, b[..., :, 1:13])

    def test_same_size_is_identity(self, video):
        a_crop, b_crop = center_crop_to_match(video, video)
        assert a_crop.shape == video.shape and torch.equal(a_crop, video) and torch.equal(b_crop, video)

    def test_errors(self):
        with pytest.raises(TypeError):
            center_crop_to_match(np.zeros((4, 4)), torch.zeros(4, 4))
        with pytest.raises(ValueError):
            center_crop_to_match(torch.zeros(4), torch.zeros(4, 4))

    def test_jit(self):
        scripted = torch.jit.script(center_crop_to_match)
        a, b = torch.rand(1, 3, 10, 7), torch.rand(1, 3, 8, 9)
        for out_s, out_e in zip(scripted(a, b), center_crop_to_match(a, b), strict=True):
            torch.testing.assert_close(out_s, out_e)


class TestVideoMSE:
    def test_identical_is_zero(self, video):
        assert video_mse(video, video).item() == 0.0

    def test_shape(self, video):
        assert video_mse(video, _noisy(video)).shape == ()
        assert video_mse_per_frame(video, _noisy(video)).shape == (video.shape[0],)
        assert video_mse_per_frame(video[:1], _noisy(video[:1])).shape == (1,)

    def test_against_numpy_and_torchmetrics(self, video):
        noisy = _noisy(video)
        # Make frames differ in error so that the per-frame mean is actually tested.
        noisy[0] = (noisy[0] + 0.2).clamp(0, 1)
        diff = noisy.double().numpy() - video.double().numpy()
        expected = torch.tensor(np.mean([np.mean(d ** 2) for d in diff]), dtype=torch.float64)
        torch.testing.assert_close(video_mse(noisy, video).double(), expected, rtol=1e-5, atol=1e-8)
        per_frame_tm = []
        for s, g in zip(noisy, video, strict=True):
            metric = MeanSquaredError()
            metric.update(s, g)
            per_frame_tm.append(metric.compute())
        torch.testing.assert_close(video_mse_per_frame(noisy, video), torch.stack(per_frame_tm))

    def test_errors(self, video):
        with pytest.raises(ValueError, match="center_crop_to_match"):
            video_mse(video, video[:, :, :-1])
        with pytest.raises(ValueError):
            video_mse(video, video[:-1])
        with pytest.raises(ValueError):
            video_mse(video[0], video[0])
        with pytest.raises(TypeError):
            video_mse((video * 255).to(torch.uint8), video)
        with pytest.raises(TypeError):
            video_mse(video.numpy(), video)

    def test_gradcheck(self):
        a = torch.rand(2, 1, 4, 5, dtype=torch.float64, requires_grad=True)
        b = torch.rand(2, 1, 4, 5, dtype=torch.float64)
        assert torch.autograd.gradcheck(lambda x: video_mse(x, b), (a,))

    def test_metric_chunks_equal_functional(self, video):
        noisy = _noisy(video)
        metric = VideoMSE()
        for s, g in zip(noisy.split(3), video.split(3), strict=True):
            metric.update(s, g)
        torch.testing.assert_close(metric.compute(), video_mse(noisy, video))
        metric.reset()
        batch_value = metric(noisy[:4], video[:4])
        torch.testing.assert_close(batch_value, video_mse(noisy[:4], video[:4]))


class TestVideoSSIM:
    def test_identical_is_one(self, video):
        torch.testing.assert_close(video_ssim(video, video), torch.tensor(1.0))

    def test_noise_lowers_ssim(self, video):
        value = video_ssim(_noisy(video, std=0.1), video)
        assert value.shape == () and 0.2 < value.item() < 0.95

    def test_against_torchmetrics_class(self, video):
        noisy = _noisy(video)
        metric = StructuralSimilarityIndexMeasure(data_range=1.0)
        metric.update(noisy, video)
        torch.testing.assert_close(video_ssim(noisy, video), metric.compute())

    def test_against_skimage(self, video):
        noisy = _noisy(video)
        # torchmetrics averages the SSIM map over the whole frame with reflect padding (numpy "reflect"),
        # skimage over the interior: run skimage on frames padded by the 5-px kernel radius, keep the frame.
        pad = ((0, 0), (5, 5), (5, 5))
        expected = []
        for s, g in zip(noisy.double().numpy(), video.double().numpy(), strict=True):
            _, ssim_map = structural_similarity(np.pad(s, pad, mode="reflect"),
                                                np.pad(g, pad, mode="reflect"), channel_axis=0,
                                                gaussian_weights=True, sigma=1.5, use_sample_covariance=False,
                                                data_range=1.0, full=True)
            expected.append(ssim_map[:, 5:-5, 5:-5].mean())
        assert video_ssim(noisy, video).item() == pytest.approx(np.mean(expected), abs=1e-5)
        plain = np.mean([structural_similarity(s, g, channel_axis=0, gaussian_weights=True, sigma=1.5,
                                               use_sample_covariance=False, data_range=1.0)
                         for s, g in zip(noisy.double().numpy(), video.double().numpy(), strict=True)])
        assert video_ssim(noisy, video).item() == pytest.approx(plain, abs=5e-3)

    def test_per_frame(self, video):
        noisy = video.clone()
        noisy[3:] = _noisy(video[3:])
        per_frame = video_ssim_per_frame(noisy, video)
        assert per_frame.shape == (10,)
        torch.testing.assert_close(per_frame[:3], torch.ones(3))
        assert (per_frame[3:] < 0.99).all()

    def test_errors(self, video):
        with pytest.raises(ValueError):
            video_ssim(video, video[:, :1])
        with pytest.raises(TypeError):
            video_ssim(video.long(), video)

    def test_gradcheck(self):
        a = torch.rand(1, 1, 12, 12, dtype=torch.float64, requires_grad=True)
        b = torch.rand(1, 1, 12, 12, dtype=torch.float64)
        assert torch.autograd.gradcheck(lambda x: video_ssim(x, b), (a,))

    def test_metric_chunks_equal_functional(self, video):
        noisy = _noisy(video)
        metric = VideoSSIM()
        for s, g in zip(noisy.split(4), video.split(4), strict=True):
            metric.update(s, g)
        torch.testing.assert_close(metric.compute(), video_ssim(noisy, video))


class TestFeatureDisplacement:
    def test_identical_is_zero(self, video):
        out = feature_displacement(video, video)
        for key in ("dx", "dy", "dx_px", "dy_px"):
            assert abs(out[key].item()) < 1e-6
        assert out["num_valid_frames"].item() == 10 and out["num_skipped_frames"].item() == 0

    @pytest.mark.parametrize("shift_x, shift_y", [(3, 0), (-2, 4), (7, -5)])
    def test_known_shift(self, texture, windows, shift_x, shift_y):
        tex = texture(160, 200, seed=1)
        offsets = [(30 + i, 40) for i in range(6)]
        gt = windows(tex, offsets)
        # Content at column c of the ground truth is at column c + shift_x of the stabilised frame.
        st = windows(tex, [(r - shift_y, c - shift_x) for r, c in offsets])
        out = feature_displacement(st, gt)
        assert out["dx_px"].item() == pytest.approx(abs(shift_x), abs=0.05)
        assert out["dy_px"].item() == pytest.approx(abs(shift_y), abs=0.05)
        # x is normalised by the width (128), y by the height (96).
        assert out["dx"].item() == pytest.approx(abs(shift_x) / 128, abs=0.05 / 128)
        assert out["dy"].item() == pytest.approx(abs(shift_y) / 96, abs=0.05 / 96)
        assert out["dx"].item() == pytest.approx(out["dx_px"].item() / 128, rel=1e-5, abs=1e-9)
        assert out["dy"].item() == pytest.approx(out["dy_px"].item() / 96, rel=1e-5, abs=1e-9)
        assert out["num_skipped_frames"].item() == 0

    def test_border_margin_removes_the_border_bias(self, texture, windows):
        tex = texture(160, 200, seed=1)
        offsets = [(30 + i, 40) for i in range(6)]
        gt = windows(tex, offsets)
        st = windows(tex, [(r, c - 3) for r, c in offsets])
        # With the margin the shift is exact; tracks near the border (margin 0) are biased.
        with_margin = feature_displacement(st, gt)["dx_px"].item()
        without = feature_displacement(st, gt, border_margin=0.0)["dx_px"].item()
        assert with_margin == pytest.approx(3.0, abs=0.005)
        assert abs(without - 3.0) > 0.01

    def test_flat_frames_are_skipped(self, video):
        flat = torch.full_like(video, 0.5)
        st = video.clone()
        gt = video.clone()
        gt[:4] = flat[:4]
        out = feature_displacement(st, gt)
        assert out["num_skipped_frames"].item() == 4 and out["num_valid_frames"].item() == 6
        assert abs(out["dx_px"].item()) < 1e-6
        all_flat = feature_displacement(flat, flat)
        assert torch.isnan(all_flat["dx"]) and all_flat["num_skipped_frames"].item() == 10

    def test_against_opencv_written_here(self, texture, windows):
        tex = texture(160, 200, seed=2)
        gt = windows(tex, [(30, 40)])
        st = windows(tex, [(28, 41)])
        to_gray = [cv2.cvtColor((f.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8),
                                cv2.COLOR_RGB2GRAY) for f in (gt[0], st[0])]
        p0 = cv2.goodFeaturesToTrack(to_gray[0], 200, 0.01, 8)
        p1, s1, _ = cv2.calcOpticalFlowPyrLK(to_gray[0], to_gray[1], p0, None, winSize=(21, 21), maxLevel=3)
        p0b, s0, _ = cv2.calcOpticalFlowPyrLK(to_gray[1], to_gray[0], p1, None, winSize=(21, 21), maxLevel=3)
        keep = (s1.ravel() == 1) & (s0.ravel() == 1) & (np.linalg.norm((p0b - p0).reshape(-1, 2), axis=1) < 1)
        for p in (p0.reshape(-1, 2), p1.reshape(-1, 2)):  # 10 px (half the window) inside the 128 x 96 frame
            keep &= (p[:, 0] >= 10) & (p[:, 0] <= 117) & (p[:, 1] >= 10) & (p[:, 1] <= 85)
        expected = np.abs(p1.reshape(-1, 2)[keep] - p0.reshape(-1, 2)[keep]).mean(axis=0)
        out = feature_displacement(st, gt)
        assert out["dx_px"].item() == pytest.approx(expected[0], abs=1e-3)
        assert out["dy_px"].item() == pytest.approx(expected[1], abs=1e-3)

    def test_errors(self, video):
        with pytest.raises(ValueError):
            feature_displacement(video, video[:, :, 1:])
        with pytest.raises(TypeError):
            feature_displacement(video.to(torch.uint8), video)

    def test_metric_chunks_equal_functional(self, texture, windows):
        tex = texture(160, 200, seed=3)
        offsets = [(30 + i, 40 + i) for i in range(7)]
        gt = windows(tex, offsets)
        st = windows(tex, [(r + (i % 3) - 1, c + 2) for i, (r, c) in enumerate(offsets)])
        expected = feature_displacement(st, gt)
        metric = FeatureDisplacement()
        for s, g in zip(st.split(3), gt.split(3), strict=True):
            metric.update(s, g)
        out = metric.compute()
        assert set(out) == set(expected)
        for key in expected:
            torch.testing.assert_close(out[key], expected[key])


class TestResolutionPreservation:
    def test_identical_is_one(self, video):
        assert resolution_preservation(video, video).item() == 1.0
        assert resolution_preservation(video, video, jpeg_quality=50).item() == 1.0

    def test_against_opencv_written_here(self, video):
        blurred = torch.from_numpy(np.stack([cv2.GaussianBlur(f.permute(1, 2, 0).numpy(), (7, 7), 2.0)
                                             for f in video])).permute(0, 3, 1, 2)
        crop = video[:, :, 8:88, 16:112]

        def bytes_per_pixel(frame, quality):
            image = (frame.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
            image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
            ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
            return buf.size / (frame.shape[1] * frame.shape[2])

        for quality in (90, 60):
            for st in (blurred, crop):
                expected = np.mean([bytes_per_pixel(s, quality) / bytes_per_pixel(g, quality)
                                    for s, g in zip(st, video, strict=True)])
                value = resolution_preservation(st, video, jpeg_quality=quality).item()
                assert value == pytest.approx(expected, rel=1e-6)
        # Blur removes detail, so fewer bytes per pixel.
        assert resolution_preservation(blurred, video).item() < 0.9

    def test_upscaled_crop_loses_detail(self, video):
        # A 2x upscale of the centre half has half the detail per pixel: ResPrev well below 1.
        upscaled = torch.nn.functional.interpolate(video[:, :, 24:72, 32:96], size=(96, 128), mode="bilinear",
                                                   align_corners=False)
        assert resolution_preservation(upscaled, video).item() < 0.8

    def test_errors(self, video):
        with pytest.raises(ValueError):
            resolution_preservation(video, video[:-1])
        with pytest.raises(ValueError, match="jpeg_quality"):
            resolution_preservation(video, video, jpeg_quality=101)
        with pytest.raises(TypeError, match="jpeg_quality"):
            resolution_preservation(video, video, jpeg_quality=90.5)
        with pytest.raises(TypeError):
            resolution_preservation(video, video.to(torch.uint8))
        with pytest.raises(ValueError, match="jpeg_quality"):
            ResolutionPreservation(jpeg_quality=0)

    def test_metric_chunks_equal_functional(self, video):
        st = video[:, :, 4:90, 2:120]
        for quality in (90, 75):
            metric = ResolutionPreservation(jpeg_quality=quality)
            for s, g in zip(st.split(4), video.split(4), strict=True):
                metric.update(s, g)
            torch.testing.assert_close(metric.compute(), resolution_preservation(st, video, jpeg_quality=quality))


class TestFinalResolution:
    def test_value(self, video):
        value = final_resolution(video[:, :, :90, :100])
        assert value.dtype == torch.int64 and value.item() == 9000

    def test_errors(self):
        with pytest.raises(ValueError):
            final_resolution(torch.rand(3, 8, 8))

    def test_metric(self, video):
        metric = FinalResolution()
        for chunk in video[:, :, :90, :100].split(3):
            metric.update(chunk)
        assert metric.compute().item() == 9000.0
