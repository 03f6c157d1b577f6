"""Synthetic training and evaluation data: procedural images and clips, camera shake, Algorithm 1."""

from stn_stab.data.dataset import DatasetVideo, VideoParams, load_dataset, make_dataset, read_params
from stn_stab.data.jitter import RandomShakePath, homography_to_shake, random_shake_path, shake_to_homography
from stn_stab.data.procedural import (
    DeadLeaves,
    PhotometricAugment,
    RandomImage,
    SceneStream,
    SceneVideo,
    clouds,
    dead_leaves,
    fractal_noise,
    photometric_augment,
    random_image,
    render_scene_video,
    render_scene_video_stream,
    textured_gradient,
)
from stn_stab.data.shake_pool import ShakePool, load_shake_pool
from stn_stab.data.synthetic_video import (
    SyntheticPair,
    UndoShake,
    UnsteadyVideo,
    crop_window,
    make_unsteady_video,
    shake_frames,
    undo_shake,
)

__all__ = [
    "DatasetVideo",
    "VideoParams",
    "load_dataset",
    "load_shake_pool",
    "make_dataset",
    "read_params",
    "render_scene_video_stream",
    "SceneStream",
    "ShakePool",
    "DeadLeaves",
    "PhotometricAugment",
    "RandomImage",
    "RandomShakePath",
    "SceneVideo",
    "SyntheticPair",
    "UndoShake",
    "UnsteadyVideo",
    "clouds",
    "crop_window",
    "dead_leaves",
    "fractal_noise",
    "homography_to_shake",
    "make_unsteady_video",
    "photometric_augment",
    "random_image",
    "random_shake_path",
    "render_scene_video",
    "shake_frames",
    "shake_to_homography",
    "textured_gradient",
    "undo_shake",
]
