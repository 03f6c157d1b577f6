"""A tiny shaken clip with known motion (static procedural scene, 96x72 after the crop, 16 frames)."""

import math

import pytest
import torch

from stn_stab.data.procedural import render_scene_video
from stn_stab.data.synthetic_video import make_unsteady_video


@pytest.fixture(scope="session")
def shaken_clip():
    num = 16
    stable = render_scene_video(num, 80, 107, torch.Generator().manual_seed(3), pan_px_per_frame=(0.0, 0.0),
                                zoom_amplitude=0.0, num_objects=0)
    sign = torch.tensor([(-1.0) ** t for t in range(num)])
    shake = torch.stack([torch.zeros(num), sign * math.radians(0.4), sign * 2.0 / 107, -sign * 1.5 / 80], dim=1)
    pair = make_unsteady_video(stable, shake, crop_ratio=0.1)
    shaky = pair.shaky_homo_stable_cropped.double()
    # a still camera: frame t+1 -> stable -> frame t
    prev_homo_cur = shaky[:-1] @ torch.linalg.inv(shaky[1:])
    return pair.unstable.clamp(0, 1), pair.ground_truth.clamp(0, 1), prev_homo_cur
