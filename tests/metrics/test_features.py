import cv2
import numpy as np
import pytest
import torch

from stn_stab.metrics.functional._features import (
    HomographyEstimator,
    check_same_length,
    check_video,
    png_num_bytes,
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

    def test_png_num_bytes(self, video):
        image = to_uint8_image(video[0])
        for level in (0, 3, 9):
            _, buffer = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, level])
            assert png_num_bytes(video[0], level) == buffer.size
        assert png_num_bytes(torch.zeros(3, 96, 128)) < png_num_bytes(video[0])


class TestTrackFeatures:
    def test_shift(self, texture, windows):
        tex = texture(160, 200, seed=9)
        ref = to_gray_uint8(windows(tex, [(30, 40)])[0])
        cur = to_gray_uint8(windows(tex, [(32, 35)])[0])  # content moves by (+5, -2)
        ref_points, cur_points = track_features(ref, cur)
        assert ref_points.shape == cur_points.shape and ref_points.shape[1] == 2 and len(ref_points) > 20
        np.testing.assert_allclose(np.median(cur_points - ref_points, axis=0), [5.0, -2.0], atol=0.1)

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
