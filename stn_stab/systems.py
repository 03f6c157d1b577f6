"""The thesis's stabilisers (Ch. 5, 6, 7), selectable by name."""

import warnings
from typing import Optional

from stn_stab.catalogue import DEFAULT_LAG_MOTION, DEFAULT_METHOD, FILTERS, METHODS, SYSTEMS, system_spec
from stn_stab.motion.estimator import MotionEstimator
from stn_stab.planning import LagAveragePlanner, MotionIntegrationPlanner, PathSmoothingPlanner
from stn_stab.planning.l1_optimal import L1OptimalPlanner
from stn_stab.planning.path_smoothing import end_pad_frames
from stn_stab.smoothing import build_smoother
from stn_stab.smoothing.units import DEFAULT_FPS, TABLE_7_2_HOMOGRAPHY, TABLE_7_3_TRANSLATION, level_from_units
from stn_stab.stabilizer import StabilizerModule

__all__ = ["DEFAULT_LAG_MOTION", "DEFAULT_METHOD", "FILTERS", "METHODS", "SYSTEMS", "build_stabilizer",
           "default_level", "uses_full_frame"]

DEFAULT_FILTER = "butterworth"
DEFAULT_LEVEL = 60.0  # Table 7.2


def default_level(method: str, filter_name: str) -> float:
    """Tables 7.2 / 7.3 where the thesis selects a level, else a documented middle of Table 7.1."""
    if method == DEFAULT_METHOD and filter_name == DEFAULT_FILTER:
        return DEFAULT_LEVEL
    table = TABLE_7_3_TRANSLATION if system_spec(method).model == "translation" else TABLE_7_2_HOMOGRAPHY
    if filter_name in table:
        return float(table[filter_name])
    fallback = {"gaussian": 10.0, "fft": 50.0, "moving_average": 20.0, "ewma": 20.0}
    return fallback[filter_name]


def uses_full_frame(method: str) -> bool:
    """Whether ``method``'s default estimator refines motion on the whole frame (``MotionEstimator.full_frame``):
    :attr:`stn_stab.catalogue.SystemSpec.full_frame`."""
    return system_spec(method).full_frame


def build_stabilizer(method: str = DEFAULT_METHOD, filter_name: Optional[str] = None,
                     level: Optional[float] = None, fps: Optional[float] = None,
                     estimator: Optional[MotionEstimator] = None, crop_ratio: float = 0.1,
                     window: int = 20, damping: float = 0.9,
                     lag_motion: str = DEFAULT_LAG_MOTION, still_camera: str = "auto",
                     cutoff_hz: Optional[float] = None, window_s: Optional[float] = None,
                     train_estimator: bool = False) -> StabilizerModule:
    """Build a named stabiliser.

    Args:
        method: one of :data:`METHODS`.
        filter_name: path filter of the ``*-filter`` methods (default Butterworth, as Tables 7.2 / 7.3,
            except for the default method).
        level: the filter's thesis level (cut-off in centi-hertz, sigma in frames, Kalman R/Q ratio...).
        fps: the video's frame rate: the ``*-filter`` systems' cut-offs are in Hz and their end extension in
            seconds, so the module is built for one frame rate. ``None`` assumes 30 fps with a warning
            (``UserWarning``) for those systems; the others do not depend on it.
        estimator: motion estimator; default the shipped pretrained one, full-frame as :func:`uses_full_frame`.
        crop_ratio: border crop (thesis 0.1).
        window: n of the Ch. 5 / 6 systems (thesis 20).
        damping: k of the MVI system.
        lag_motion: how the Ch. 5/6 systems get the motion to the previous ``window`` frames (``"direct"``: the
            network on every pair, ``"chained"``: composed from frame-to-frame motion; see
            :class:`~stn_stab.stabilizer.StabilizerModule`). The other systems use lag 1 only.
        still_camera: the ``*-filter`` systems' view lock (:class:`~stn_stab.planning.PathSmoothingPlanner`):
            ``"auto"`` (default) locks the view when the smoothed path says the camera stood still, ``"on"``
            always, ``"off"`` never. The Ch. 5/6, MVI and ``*-l1`` systems take only ``"auto"`` or ``"off"``
            (no lock; the L1 path is constant wherever the crop budget allows one).
        cutoff_hz: instead of ``level``, the filter's cut-off in Hz (Butterworth, FFT, Gaussian); see
            :func:`~stn_stab.smoothing.units.level_from_units`.
        window_s: instead of ``level``, the smoothing window in seconds (moving average, EWMA, Kalman time
            constant, Gaussian sigma).
        train_estimator: let the estimator train inside a training model
            (:class:`~stn_stab.stabilizer.StabilizerModule`); default frozen and in eval mode.

    The ``*-l1`` systems (:class:`~stn_stab.planning.l1_optimal.L1OptimalPlanner`, with this ``crop_ratio``) plan
    outside the autograd graph and cannot be scripted or exported.

    Raises:
        ValueError: unknown method or filter, a filter given to a method without one, more than one of
            ``level`` / ``cutoff_hz`` / ``window_s``, or a unit the filter does not take.
    """
    spec = system_spec(method)
    strengths = [v for v in (level, cutoff_hz, window_s) if v is not None]
    if len(strengths) > 1:
        raise ValueError("give at most one of level, cutoff_hz and window_s")
    if estimator is None:
        estimator = MotionEstimator.pretrained(full_frame=spec.full_frame)
    if spec.planner == "l1":
        if filter_name is not None or strengths:
            raise ValueError(f"method {method!r} takes no --filter/--level (use a *-filter method)")
        if still_camera == "on":
            raise ValueError(f"method {method!r} cannot lock the view (--still-camera on): use a *-filter method")
        planner_l1 = L1OptimalPlanner(spec.model, crop_ratio=crop_ratio)
        return StabilizerModule(estimator, planner_l1, spec.synthesis, crop_ratio, train_estimator=train_estimator)
    if spec.has_filter:
        name = filter_name or DEFAULT_FILTER
        if name not in FILTERS:
            raise ValueError(f"unknown filter {name!r}; choose one of {', '.join(FILTERS)}")
        if fps is None:
            warnings.warn(f"build_stabilizer: fps not given, assuming {DEFAULT_FPS:g} fps (the filter's cut-off is "
                          "in Hz and its end extension in seconds); pass the video's frame rate", UserWarning,
                          stacklevel=2)
            fps = DEFAULT_FPS
        if cutoff_hz is not None or window_s is not None:
            lvl = level_from_units(name, fps, cutoff_hz, window_s)
        else:
            lvl = float(level) if level is not None else default_level(method, name)
        smoother = build_smoother(name, lvl, fps)
        # crop_ratio: frames whose filtered correction would show a black border are pulled back inside the crop
        planner = PathSmoothingPlanner(smoother, spec.model, end_pad=end_pad_frames(fps), still_camera=still_camera,
                                       crop_ratio=crop_ratio)
        return StabilizerModule(estimator, planner, spec.synthesis, crop_ratio, train_estimator=train_estimator)
    if filter_name is not None or strengths:
        raise ValueError(f"method {method!r} takes no --filter/--level (use a *-filter method)")
    if still_camera == "on":
        raise ValueError(f"method {method!r} cannot lock the view (--still-camera on): use a *-filter method")
    if spec.planner == "lag_average":
        planner = LagAveragePlanner(window, spec.weighting, spec.dual, spec.model)
        return StabilizerModule(estimator, planner, spec.synthesis, crop_ratio, clamp_scale=spec.clamp_scale,
                                lag_motion=lag_motion, train_estimator=train_estimator)
    return StabilizerModule(estimator, MotionIntegrationPlanner(damping, spec.model), spec.synthesis, crop_ratio,
                            train_estimator=train_estimator)
