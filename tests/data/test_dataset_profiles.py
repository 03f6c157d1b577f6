import json
import os

import numpy as np
import pytest
import torch

from stn_stab.data.dataset import DatasetError, derive_generator, make_dataset, read_params
from stn_stab.data.jitter import shake_to_homography
from stn_stab.data.shake_profiles import PROFILE_PARAMETERS, SHAKE_PROFILES, profile_shake

from .test_dataset import bright_texture, decode, encode, interior_mse, warp

W, H, T = 96, 72, 12


def manifest_of(out: str) -> dict:
    with open(os.path.join(out, "manifest.json")) as fh:
        return json.load(fh)


@pytest.fixture(scope="module")
def still_source(tmp_path_factory):
    frame = bright_texture(H, W, 5)
    return encode(str(tmp_path_factory.mktemp("src") / "still.mp4"), np.repeat(frame[None], T, 0))


class TestShakeProfileDatasets:
    @pytest.mark.parametrize("profile", SHAKE_PROFILES)
    def test_profile_is_drawn_and_recorded(self, tmp_path, profile):
        out = str(tmp_path / "ds")
        (video,) = make_dataset(out, procedural=1, procedural_frames=T, procedural_size=(W, H), procedural_objects=0,
                                seed=2, shake_profile=profile)
        manifest = manifest_of(out)
        assert manifest["settings"]["shake"]["profile"] == profile
        entry = manifest["videos"][0]
        assert entry["shake_profile"]["name"] == profile
        expected = profile_shake(profile, T, derive_generator(2, 0, 0), 30.0)
        if profile == "thesis":
            assert manifest["settings"]["shake"]["max_angle_deg"] == 1.0
        else:
            assert manifest["settings"]["shake"]["parameters"] == json.loads(json.dumps(PROFILE_PARAMETERS[profile]))
            for key, value in expected.details.items():
                assert entry["shake_profile"][key] == pytest.approx(value) if isinstance(value, float) else \
                    entry["shake_profile"][key] == value
        torch.testing.assert_close(read_params(video).shake, expected.shake, atol=1e-9, rtol=0.0)

    def test_same_seed_same_dataset(self, tmp_path):
        shakes = []
        for name in ("a", "b"):
            (video,) = make_dataset(str(tmp_path / name), procedural=1, procedural_frames=T, procedural_size=(W, H),
                                    seed=9, shake_profile="walking")
            shakes.append(read_params(video).shake)
        torch.testing.assert_close(shakes[0], shakes[1], rtol=0.0, atol=0.0)

    def test_pan_keeps_the_intended_motion_in_the_ground_truth(self, tmp_path, still_source):
        out = str(tmp_path / "pan")
        (video,) = make_dataset(out, [still_source], static=True, seed=1, shake_profile="pan")
        params = read_params(video)
        gt, unstable = decode(video.ground_truth_path), decode(video.unstable_path)
        # the source is still, the GT is not: it carries the intended pan / zoom
        assert interior_mse(gt[0], gt[-1]) > 1e-3
        # unstable = warp(GT, shaky_homo_stable) still holds (the shake comes on top of the intended motion)
        for t in (0, T - 1):
            rendered = warp(gt[t], params.shaky_homo_stable[t].numpy())
            assert interior_mse(rendered, unstable[t]) < 2e-4
        assert float((params.shaky_homo_stable[:, :2, 2]).abs().max()) > 0.1  # there is a shake on top
        # the true motion of the unstable frames includes the intended motion
        for t in (0, T // 2):
            predicted = warp(unstable[t + 1], params.prev_homo_cur[t].numpy())
            assert interior_mse(predicted, unstable[t]) < 2e-4

    def test_pan_crop_is_border_free_for_gt_too(self, tmp_path, still_source):
        out = str(tmp_path / "pan")
        make_dataset(out, [still_source], static=True, seed=1, shake_profile="pan")
        entry = manifest_of(out)["videos"][0]
        drawn = profile_shake("pan", T, derive_generator(1, 0, 0), 25.0)
        shake_only = make_dataset(str(tmp_path / "thesis-like"), [still_source], static=True, seed=1,
                                  max_angle_deg=0.5, max_shift_frac=0.015, max_log_scale=0.01)
        assert shake_only and drawn.intended is not None
        # the intended motion needs more crop than the jitter alone
        assert entry["min_crop_ratio"] > manifest_of(str(tmp_path / "thesis-like"))["videos"][0]["min_crop_ratio"]
        gt = decode(os.path.join(out, "00000", "GT.mp4"))
        assert gt.min() > 0.2  # the bright texture everywhere: no black border in the GT

    def test_errors(self, tmp_path):
        with pytest.raises(DatasetError, match="unknown shake profile"):
            make_dataset(str(tmp_path / "x"), procedural=1, procedural_frames=4, shake_profile="earthquake")
        pool = str(tmp_path / "pool.json")
        with open(pool, "w") as fh:
            json.dump({"width": 10, "height": 10, "matrices": [shake_to_homography(torch.zeros(4), 10, 10).tolist()]},
                      fh)
        with pytest.raises(DatasetError, match="thesis profile only"):
            make_dataset(str(tmp_path / "y"), procedural=1, procedural_frames=4, pool=pool, shake_profile="drift")


class TestMakeDatasetShakeOption:
    def test_cli_passes_the_profile(self, tmp_path, capsys):
        from stn_stab.cli import make_dataset as cli

        out = str(tmp_path / "ds")
        assert cli.main(["--out", out, "--quiet", "--shake", "vehicle", "--procedural", "1", "--frames", "6",
                         "--size", "64x48"]) == 0
        assert manifest_of(out)["settings"]["shake"]["profile"] == "vehicle"
        with pytest.raises(SystemExit):
            cli.main(["--out", str(tmp_path / "x"), "--shake", "earthquake"])
        assert "invalid choice" in capsys.readouterr().err
