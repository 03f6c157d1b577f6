"""Motion estimation with a Spatial Transformer Network (thesis Ch. 4)."""

from stn_stab.motion.checkpoint import DEFAULT_WEIGHTS, load_localization, save_localization
from stn_stab.motion.estimator import MotionEstimator, sanitize_homographies
from stn_stab.motion.localization import LocalizationNet, prepare_frames
from stn_stab.motion.refine import (
    DominantMotionRefiner,
    LucasKanadeRefiner,
    dominant_motion_refine,
    lucas_kanade_refine,
)
from stn_stab.motion.transformer import SpatialTransformer, estimate_prepared

__all__ = [
    "DEFAULT_WEIGHTS",
    "DominantMotionRefiner",
    "LocalizationNet",
    "LucasKanadeRefiner",
    "MotionEstimator",
    "SpatialTransformer",
    "dominant_motion_refine",
    "estimate_prepared",
    "load_localization",
    "lucas_kanade_refine",
    "prepare_frames",
    "sanitize_homographies",
    "save_localization",
]
