import cv2
import numpy as np
import pytest
import torch

from stn_stab.metrics.functional._features import (
    LOWE_RATIO,
    RANSAC_REPROJ_THRESHOLD,
    HomographyEstimator,
    check_jpeg_quality,
    check_same_length,
    check_video,
    jpeg_num_bytes,
    resolve_detector,
    to_gray_uint8,
    to_uint8_image,
    track_features,
)


class TestCheckVideo:
    def test_accepts_rgb_and_grey(self):
        check_video(torch.rand(2, 3, 8, 8), "v")
        check_video(torch.rand(2, 1, 8, 8, dtype=torch.float64), "v")

    def test_errors(self):
        with pytest.raises(TypeError, match="v must be a torch.Tensor"):
            check_video(np.zeros((2, 3, 8, 8)), "v")
        with pytest.raises(TypeError, match="floating point"):
            check_video(torch.zeros(2, 3, 8, 8, dtype=torch.uint8), "v")
        with pytest.raises(ValueError):
            check_video(torch.rand(3, 8, 8), "v")
        with pytest.raises(ValueError):
            check_video(torch.rand(2, 4, 8, 8), "v")
        with pytest.raises(ValueError):
            check_video(torch.rand(0, 3, 8, 8), "v")
        with pytest.raises(ValueError, match="same number of frames"):
            check_same_length(torch.rand(2, 3, 8, 8), torch.rand(3, 3, 8, 8), "a", "b")


class TestImageConversion:
    def test_uint8_bgr_and_grey(self):
        frame = torch.rand(3, 6, 7, dtype=torch.float64)
        image = to_uint8_image(frame)
        expected_rgb = np.round(frame.permute(1, 2, 0).numpy() * 255).astype(np.uint8)
        assert image.dtype == np.uint8 and image.shape == (6, 7, 3)
        np.testing.assert_array_equal(image, expected_rgb[:, :, ::-1])
        np.testing.assert_array_equal(to_gray_uint8(frame), cv2.cvtColor(expected_rgb, cv2.COLOR_RGB2GRAY))
        grey = torch.rand(1, 6, 7)
        np.testing.assert_array_equal(to_gray_uint8(grey), np.round(grey[0].numpy() * 255).astype(np.uint8))

    def test_clamps_out_of_range(self):
        image = to_uint8_image(torch.tensor([[[-0.5, 1.5]]]))
        np.testing.assert_array_equal(image[:, :, 0], [[0, 255]])

    def test_jpeg_num_bytes(self, video):
        image = to_uint8_image(video[0])
        for quality in (10, 90, 100):
            _, buffer = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
            assert jpeg_num_bytes(video[0], quality) == buffer.size
        _, default = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 90])
        assert jpeg_num_bytes(video[0]) == default.size
        # Detail costs bytes, and a higher quality keeps more of it.
        assert jpeg_num_bytes(torch.zeros(3, 96, 128)) < jpeg_num_bytes(video[0])
        assert jpeg_num_bytes(video[0], 50) < jpeg_num_bytes(video[0], 95)

    def test_jpeg_quality_errors(self, video):
        with pytest.raises(ValueError, match="jpeg_quality"):
            jpeg_num_bytes(video[0], 0)
        with pytest.raises(ValueError, match="jpeg_quality"):
            check_jpeg_quality(101)
        with pytest.raises(TypeError, match="jpeg_quality"):
            check_jpeg_quality(90.0)


class TestTrackFeatures:
    def test_shift(self, texture, windows):
        tex = texture(160, 200, seed=9)
        ref = to_gray_uint8(windows(tex, [(30, 40)])[0])
        cur = to_gray_uint8(windows(tex, [(32, 35)])[0])  # content moves by (+5, -2)
        ref_points, cur_points = track_features(ref, cur)
        assert ref_points.shape == cur_points.shape and ref_points.shape[1] == 2 and len(ref_points) > 20
        np.testing.assert_allclose(np.median(cur_points - ref_points, axis=0), [5.0, -2.0], atol=0.1)

    def test_border_margin(self, texture, windows):
        tex = texture(160, 200, seed=9)
        ref = to_gray_uint8(windows(tex, [(30, 40)])[0])
        cur = to_gray_uint8(windows(tex, [(32, 35)])[0])
        height, width = ref.shape
        for margin, expected in ((None, 10.0), (0.0, 0.0), (20.0, 20.0)):
            ref_points, cur_points = track_features(ref, cur, border_margin=margin)
            for points in (ref_points, cur_points):
                assert points[:, 0].min() >= expected and points[:, 0].max() <= width - 1 - expected
                assert points[:, 1].min() >= expected and points[:, 1].max() <= height - 1 - expected
        assert len(track_features(ref, cur, border_margin=0.0)[0]) > len(track_features(ref, cur)[0])
        # Away from the border the Lucas-Kanade window sees only image content: a clean shift is exact.
        ref_points, cur_points = track_features(ref, cur)
        np.testing.assert_allclose(cur_points - ref_points, np.broadcast_to([5.0, -2.0], ref_points.shape),
                                   atol=0.02)

    def test_flat_frame_has_no_tracks(self):
        flat = np.full((40, 50), 128, dtype=np.uint8)
        ref_points, cur_points = track_features(flat, flat)
        assert ref_points.shape == (0, 2) and cur_points.shape == (0, 2)


class TestHomographyEstimator:
    def test_resolve_detector(self):
        assert resolve_detector("auto") == ("sift" if hasattr(cv2, "SIFT_create") else "orb")
        assert resolve_detector("orb") == "orb"
        with pytest.raises(ValueError):
            resolve_detector("akaze")

    def test_defaults_follow_the_reference_code(self):
        assert LOWE_RATIO == 0.7 and RANSAC_REPROJ_THRESHOLD == 5.0
        estimator = HomographyEstimator()
        assert estimator.ransac_reproj_threshold == 5.0 and estimator.ransac_seed == 0
        with pytest.raises(ValueError, match="ransac_reproj_threshold"):
            HomographyEstimator("auto", 0.0)

    def test_fit_is_reproducible(self, texture, windows):
        # Matches with outliers, so that RANSAC's sampling matters; the fixed seed makes fits repeat exactly,
        # whatever drew from OpenCV's global generator in between.
        tex = texture(160, 200, seed=11)
        src_frame = windows(tex, [(30, 40)])[0]
        dst_frame = windows(tex, [(33, 44)])[0].clone()
        dst_frame[:, 10:40, 10:60] = windows(tex, [(0, 0)])[0][:, 10:40, 10:60]  # a patch that moved elsewhere
        estimator = HomographyEstimator("auto")
        src = estimator.describe(to_gray_uint8(src_frame))
        dst = estimator.describe(to_gray_uint8(dst_frame))
        first = estimator.fit(src, dst)
        cv2.setRNGSeed(12345)
        cv2.randu(np.zeros((100, 100)), 0, 1)
        second = HomographyEstimator("auto").fit(src, dst)
        assert first is not None
        np.testing.assert_array_equal(first, second)

    def test_fit_and_failure(self, texture, windows):
        tex = texture(160, 200, seed=10)
        estimator = HomographyEstimator("auto", 3.0)
        src = estimator.describe(to_gray_uint8(windows(tex, [(30, 40)])[0]))
        dst = estimator.describe(to_gray_uint8(windows(tex, [(30, 43)])[0]))
        dst_homo_src = estimator.fit(src, dst)
        assert dst_homo_src.shape == (3, 3) and dst_homo_src[2, 2] == pytest.approx(1.0)
        centre = dst_homo_src @ np.array([63.5, 47.5, 1.0])
        np.testing.assert_allclose(centre[:2] / centre[2] - [63.5, 47.5], [-3.0, 0.0], atol=0.1)
        flat = estimator.describe(np.full((96, 128), 100, dtype=np.uint8))
        assert estimator.fit(src, flat) is None
