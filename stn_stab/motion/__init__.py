"""Motion estimation with a Spatial Transformer Network (thesis Ch. 4)."""

from stn_stab.motion.checkpoint import DEFAULT_WEIGHTS, load_localization, save_localization
from stn_stab.motion.classical import FeatureTrackMotionEstimator
from stn_stab.motion.estimator import MotionEstimator, sanitize_homographies
from stn_stab.motion.localization import LocalizationNet, prepare_frames
from stn_stab.motion.refine import (
    DominantMotionRefiner,
    LucasKanadeRefiner,
    dominant_motion_refine,
    dominant_motion_refine_with_confidence,
    lucas_kanade_refine,
    lucas_kanade_refine_with_confidence,
    robust_weights,
)
from stn_stab.motion.transformer import SpatialTransformer, estimate_prepared

__all__ = [
    "DEFAULT_WEIGHTS",
    "DominantMotionRefiner",
    "FeatureTrackMotionEstimator",
    "LocalizationNet",
    "LucasKanadeRefiner",
    "MotionEstimator",
    "SpatialTransformer",
    "dominant_motion_refine",
    "dominant_motion_refine_with_confidence",
    "estimate_prepared",
    "load_localization",
    "lucas_kanade_refine",
    "lucas_kanade_refine_with_confidence",
    "prepare_frames",
    "robust_weights",
    "sanitize_homographies",
    "save_localization",
]
