"""Correction planning: from estimated motion to the warp that moves each frame onto the stable path."""

from stn_stab.planning.camera_path import (
    PATH_MODELS,
    accumulate_path,
    chain_lags,
    homographies_from_path,
    path_from_homographies,
)
from stn_stab.planning.l1_optimal import L1OptimalPlanner
from stn_stab.planning.lag_average import LagAveragePlanner
from stn_stab.planning.motion_integration import MotionIntegrationPlanner
from stn_stab.planning.path_smoothing import PathSmoothingPlanner

__all__ = [
    "PATH_MODELS",
    "L1OptimalPlanner",
    "LagAveragePlanner",
    "MotionIntegrationPlanner",
    "PathSmoothingPlanner",
    "accumulate_path",
    "chain_lags",
    "homographies_from_path",
    "path_from_homographies",
]
