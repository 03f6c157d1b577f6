import os

import numpy as np
import pytest
import torch

from stn_stab.evaluation.runner import read_video
from stn_stab.evaluation.scoring import METRICS, score_video


@pytest.fixture(scope="module")
def clip(tiny_dataset):
    folder = os.path.join(tiny_dataset, "00000")
    return read_video(os.path.join(folder, "GT.mp4")), read_video(os.path.join(folder, "unstable.mp4"))


class TestScoreVideo:
    def test_keys(self, clip):
        gt, unstable = clip
        scores = score_video(gt, gt, unstable)
        assert set(METRICS) - {"res_prev", "vmaf"} <= set(scores)
        assert scores["frames"] == gt.shape[0]

    def test_identical_output_is_perfect(self, clip):
        gt, _ = clip
        scores = score_video(gt, gt, gt)
        assert scores["mse"] == 0.0
        assert scores["ssim"] == pytest.approx(1.0, abs=1e-6)
        assert scores["dx"] == pytest.approx(0.0, abs=1e-6) and scores["dy"] == pytest.approx(0.0, abs=1e-6)
        assert scores["cropping_ratio"] == pytest.approx(1.0, abs=1e-3)
        assert scores["distortion"] == pytest.approx(1.0, abs=1e-3)
        assert scores["final_resolution"] == gt.shape[-2] * gt.shape[-1]

    def test_cropped_output_is_compared_with_the_centre_of_the_ground_truth(self, clip):
        gt, unstable = clip
        height, width = gt.shape[-2:]
        top, left = (height - 40) // 2, (width - 60) // 2
        output = gt[..., top:top + 40, left:left + 60]
        scores = score_video(output, gt, unstable)
        assert scores["mse"] == 0.0 and scores["ssim"] == pytest.approx(1.0, abs=1e-6)
        assert scores["final_resolution"] == 40 * 60

    def test_mse_against_numpy(self, clip):
        gt, unstable = clip
        output = torch.roll(gt, shifts=(2, -3), dims=(-2, -1))[..., 4:-4, 6:-6]
        scores = score_video(output, gt, unstable)
        a = output.numpy().astype(np.float64)
        b = gt.numpy().astype(np.float64)[..., 4:-4, 6:-6]
        assert scores["mse"] == pytest.approx(float(np.mean((a - b) ** 2)), rel=1e-5)
        assert scores["ssim"] < 0.99
        # Stab = dx + dy + 0.01 / En_low, En_low in (0, 1]
        assert scores["stab"] >= scores["dx"] + scores["dy"] + 0.01 - 1e-9

    def test_errors(self, clip):
        gt, unstable = clip
        with pytest.raises(ValueError, match="as many frames"):
            score_video(gt[:-1], gt, unstable)
        with pytest.raises(ValueError, match="at least 3 frames"):
            score_video(gt[:2], gt[:2], unstable[:2])


class TestChunkedMean:
    def test_equals_the_whole_video_metric(self):
        from stn_stab.evaluation.scoring import CHUNK, _chunked_mean
        from stn_stab.metrics.functional import video_mse, video_mse_per_frame, video_ssim, video_ssim_per_frame

        generator = torch.Generator().manual_seed(0)
        a = torch.rand(2 * CHUNK + 5, 3, 24, 32, generator=generator)
        b = (a + 0.1 * torch.rand(a.shape, generator=generator)).clamp(0, 1)
        torch.testing.assert_close(_chunked_mean(video_ssim_per_frame, a, b), video_ssim(a, b))
        torch.testing.assert_close(_chunked_mean(video_mse_per_frame, a, b), video_mse(a, b))
