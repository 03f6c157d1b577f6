"""Streaming scoring (score_files) against the whole-tensor reference (score_video), the working resolution
against full resolution, and the once-per-clip reference and its cache."""

import os
import shutil

import pytest
import torch

from stn_stab.data.dataset import make_dataset
from stn_stab.evaluation import clip_reference
from stn_stab.evaluation.clip_reference import CACHE_FOLDER, ScoringOptions, prepare_clip_reference
from stn_stab.evaluation.runner import read_video, write_video
from stn_stab.evaluation.scoring import METRICS, score_files, score_video
from stn_stab.metrics.functional import resolution_preservation

#: |streaming - whole-tensor| at full resolution: the same features and fits; only float32 sums of MSE / SSIM /
#: PSNR differ (SSIM by OpenCV's separable filter instead of torchmetrics' 2-D convolution)
EQUIVALENCE_ABS = 1e-5
COUNTS = ("frames", "feature_skipped_frames", "final_resolution", "path_failed", "homography_failed")


def _clip(folder, frames, size, seed):
    make_dataset(folder, procedural=1, procedural_frames=frames, procedural_size=size, seed=seed)
    clip = os.path.join(folder, "00000")
    return os.path.join(clip, "GT.mp4"), os.path.join(clip, "unstable.mp4")


@pytest.fixture(scope="module")
def small_clip(tmp_path_factory):
    """A 23-frame 160x120 procedural clip and three outputs: the input itself, a centre crop, a shifted GT."""
    folder = tmp_path_factory.mktemp("streaming")
    gt_path, unstable_path = _clip(str(folder / "dataset"), 23, (160, 120), 5)
    gt, unstable = read_video(gt_path), read_video(unstable_path)
    outputs = {"input": unstable_path}
    for name, frames in (("cropped", unstable[..., 6:-6, 8:-8]),
                         ("shifted", torch.roll(gt, shifts=(2, -3), dims=(-2, -1))[..., 4:-4, 6:-6])):
        path = str(folder / f"{name}.mp4")
        write_video(path, frames.contiguous(), 25.0)
        outputs[name] = path
    return gt_path, unstable_path, outputs


def _reference_scores(output_path, gt_path, unstable_path):
    """Today's whole-tensor scoring (score_video) plus ResPrev, as the runner computed them."""
    output, gt, unstable = read_video(output_path), read_video(gt_path), read_video(unstable_path)
    num = min(output.shape[0], gt.shape[0])
    scores = score_video(output[:num], gt[:num], unstable[:num])
    scores["res_prev"] = float(resolution_preservation(output[:num], gt[:num]))
    scores["frames_out"] = output.shape[0]
    return scores


class TestScoreFilesEquivalence:
    @pytest.mark.parametrize("name", ["input", "cropped", "shifted"])
    def test_full_resolution_equals_the_whole_tensor_scores(self, small_clip, name):
        gt_path, unstable_path, outputs = small_clip
        expected = _reference_scores(outputs[name], gt_path, unstable_path)
        # 7-frame chunks: the consecutive-frame metrics must pair frames across chunk borders
        got = score_files(outputs[name], gt_path, unstable_path, ScoringOptions(working_size=None, chunk_frames=7))
        assert set(METRICS) - {"vmaf"} <= set(got)
        assert set(expected) == set(got)
        for key, value in expected.items():
            if key in COUNTS or key == "frames_out":
                assert got[key] == value, key
            elif value is None:
                assert got[key] is None, key
            else:
                assert got[key] == pytest.approx(value, abs=EQUIVALENCE_ABS), key

    def test_the_clip_reference_changes_nothing(self, small_clip, tmp_path):
        gt_path, unstable_path, outputs = small_clip
        options = ScoringOptions(working_size=96, chunk_frames=5)
        reference = prepare_clip_reference(gt_path, unstable_path, options, str(tmp_path / "cache"))
        assert score_files(outputs["cropped"], gt_path, unstable_path, options, reference) == \
            score_files(outputs["cropped"], gt_path, unstable_path, options)

    def test_reference_of_other_settings_is_refused(self, small_clip, tmp_path):
        gt_path, unstable_path, outputs = small_clip
        reference = prepare_clip_reference(gt_path, unstable_path, ScoringOptions(working_size=96),
                                           str(tmp_path / "cache"))
        with pytest.raises(ValueError, match="other scoring options"):
            score_files(outputs["input"], gt_path, unstable_path, ScoringOptions(working_size=64), reference)

    def test_too_short(self, small_clip, tmp_path):
        gt_path, unstable_path, _ = small_clip
        short = str(tmp_path / "short.mp4")
        write_video(short, read_video(gt_path, max_frames=2), 25.0)
        with pytest.raises(ValueError, match="at least 3 frames"):
            score_files(short, gt_path, unstable_path)

    def test_longer_output_is_cut_and_counted(self, small_clip, tmp_path):
        gt_path, unstable_path, _ = small_clip
        gt = read_video(gt_path)
        longer = str(tmp_path / "longer.mp4")
        write_video(longer, torch.cat([gt, gt[:4]]), 25.0)
        scores = score_files(longer, gt_path, unstable_path, ScoringOptions(chunk_frames=8))
        assert scores["frames"] == gt.shape[0] and scores["frames_out"] == gt.shape[0] + 4


#: working resolution (long side halved, as 1280 -> 640) against full resolution, on a 480x270 clip: the
#: shaky input scored as an output (a path with real shake), and a 10 % crop of the shifted ground truth
RESOLUTION_TOLERANCE = {
    "input": {"dx_px": 0.1, "dy_px": 0.1, "stability": 0.03, "stability_mean": 0.03, "stab": 0.002,
              "cropping_ratio": 0.01, "distortion": 0.01},
    "cropped": {"dx_px": 0.1, "dy_px": 0.1,  # pixels of the full frame
                "cropping_ratio": 0.01, "cropping_ratio_min": 0.01, "distortion": 0.01, "distortion_mean": 0.01},
}


class TestWorkingResolution:
    @pytest.fixture(scope="class")
    def clip(self, tmp_path_factory):
        folder = tmp_path_factory.mktemp("working")
        gt_path, unstable_path = _clip(str(folder / "dataset"), 40, (480, 270), 7)
        gt = read_video(gt_path)
        cropped = str(folder / "cropped.mp4")
        # a 10 % border crop of the ground truth, shifted by 2 px: a known zoom and a known displacement
        height, width = gt.shape[-2:]
        write_video(cropped, torch.roll(gt, shifts=2, dims=-1)[..., 14:height - 14, 24:width - 24].contiguous(),
                    25.0)
        return gt_path, unstable_path, {"input": unstable_path, "cropped": cropped}

    @pytest.mark.parametrize("name", ["input", "cropped"])
    def test_agrees_with_full_resolution(self, clip, name):
        gt_path, unstable_path, outputs = clip
        full = score_files(outputs[name], gt_path, unstable_path, ScoringOptions(working_size=None))
        half = score_files(outputs[name], gt_path, unstable_path, ScoringOptions(working_size=240))
        for key, tolerance in RESOLUTION_TOLERANCE[name].items():
            assert half[key] == pytest.approx(full[key], abs=tolerance), (key, half[key], full[key])
        if name == "cropped":  # results are in full-frame units: the 2 px shift reads as 2 px at either resolution
            assert full["dx_px"] == pytest.approx(2.0, abs=0.2) and half["dx_px"] == pytest.approx(2.0, abs=0.2)
            assert half["cropping_ratio"] == pytest.approx(0.9, abs=0.015)
        # MSE / SSIM / ResPrev / ITF never use the working resolution
        for key in ("mse", "ssim", "res_prev", "itf", "final_resolution"):
            assert half[key] == full[key], key


class TestClipReferenceCache:
    def test_computed_once_and_invalidated_by_a_changed_clip(self, small_clip, tmp_path, monkeypatch):
        gt_path, unstable_path, _ = small_clip
        gt_copy, unstable_copy = str(tmp_path / "GT.mp4"), str(tmp_path / "unstable.mp4")
        shutil.copy(gt_path, gt_copy)
        shutil.copy(unstable_path, unstable_copy)
        calls = []
        compute = clip_reference.compute_clip_reference
        monkeypatch.setattr(clip_reference, "compute_clip_reference",
                            lambda *args, **kwargs: (calls.append(args[0]), compute(*args, **kwargs))[1])
        cache = str(tmp_path / CACHE_FOLDER)
        options = ScoringOptions(working_size=96)
        first = prepare_clip_reference(gt_copy, unstable_copy, options, cache)
        second = prepare_clip_reference(gt_copy, unstable_copy, options, cache)
        assert len(calls) == 1 and first.folder == second.folder
        assert (second.gt_bytes_per_pixel == first.gt_bytes_per_pixel).all()
        prepare_clip_reference(gt_copy, unstable_copy, ScoringOptions(working_size=64), cache)
        assert len(calls) == 2  # other settings: another entry
        # the same name, other content: a new entry, not the stale one
        write_video(gt_copy, read_video(gt_path).flip(-1).contiguous(), 25.0)
        changed = prepare_clip_reference(gt_copy, unstable_copy, options, cache)
        assert len(calls) == 3 and changed.folder != first.folder
        assert not (changed.gt_bytes_per_pixel == first.gt_bytes_per_pixel).all()
        # three entries (two settings, then the changed clip), no temporary folder left
        assert len(os.listdir(cache)) == 3 and all(not name.startswith(".") for name in os.listdir(cache))

    def test_features_round_trip(self, small_clip, tmp_path):
        gt_path, unstable_path, _ = small_clip
        options = ScoringOptions(working_size=None, chunk_frames=4)
        reference = prepare_clip_reference(gt_path, unstable_path, options, str(tmp_path))
        features = options.features()
        frame = read_video(unstable_path)[9]
        from stn_stab.metrics.functional._features import to_gray_uint8

        fresh = features.describe(to_gray_uint8(frame))
        stored = reference.unstable_features(9)
        assert (stored.points == fresh.points).all()
        assert stored.descriptors.dtype == fresh.descriptors.dtype
        assert (stored.descriptors == fresh.descriptors).all()
