"""Typed options of the file pipeline (torch-free), with the command line's defaults.

:class:`StabilizeOptions` is what :func:`stn_stab.pipeline.stabilize_file` takes, and what ``stn-stab stabilize``
maps its arguments to. The choices come from the catalogue of systems (:mod:`stn_stab.catalogue`).
"""

import dataclasses
import math
import os
from dataclasses import dataclass
from typing import Any, Literal, Optional, get_args

from stn_stab.catalogue import (
    DEFAULT_KEYFRAME_INTERVAL,
    DEFAULT_LAG_MOTION,
    DEFAULT_METHOD,
    FILTERS,
    LAG_MOTIONS,
    METHODS,
    SYSTEMS,
    SystemSpec,
    system_spec,
)
from stn_stab.pipeline.errors import StabilizeError

__all__ = ["AUTO_FILTER_METHODS", "DEFAULT_FRAME_CACHE_MB", "FILTERS", "LAG_MOTIONS", "METHODS", "MIN_SIZE",
           "PLOT_EXTENSIONS", "SYSTEMS", "TRANSFORMS_EXTENSIONS", "FilterChoice", "LagMotion", "MethodName",
           "StabilizeOptions", "SystemSpec", "Switch", "frame_cache_bytes", "system_spec"]

MethodName = Literal["homography-ma", "homography-ma-dual", "translation-ewma", "translation-ewma-dual",
                     "homography-filter", "translation-filter", "similarity-filter", "translation-mvi",
                     "translation-l1", "similarity-l1"]
#: a path filter of the ``*-filter`` systems, or ``"auto"``: chosen per video (:mod:`stn_stab.selection`)
FilterChoice = Literal["butterworth", "gaussian", "kalman", "fft", "moving_average", "ewma", "auto"]
LagMotion = Literal["direct", "chained"]
Switch = Literal["auto", "on", "off"]

MIN_SIZE = 32  # smaller frames carry too little detail for the 160x120 network
TRANSFORMS_EXTENSIONS = (".json", ".csv")
PLOT_EXTENSIONS = (".png",)
AUTO_FILTER_METHODS = ("translation-filter", "homography-filter")
#: the motion pass's last decoded frames kept for the render pass (stn_stab.io.frame_cache), in MB: the render
#: pass need not decode those again. A fixed budget, so the peak memory is the same for every length (its
#: measured effect on peak memory: docs/benchmarks.md)
DEFAULT_FRAME_CACHE_MB = 320

_SWITCHES = get_args(Switch)


@dataclass(frozen=True)
class StabilizeOptions:
    """How to stabilise a file; the defaults are those of ``stn-stab stabilize``.

    Attributes:
        method: the system (:data:`stn_stab.catalogue.SYSTEMS`).
        filter_name: path filter of the ``*-filter`` methods; ``"auto"`` (translation-filter,
            homography-filter) picks a Table 7.1 filter and level per video from its camera path.
        level: the filter's level as in Table 7.1 (cut-off in 1/100 Hz, sigma in frames, Kalman R/Q ratio);
            ``None``: the thesis's choice.
        lag_motion: Ch. 5/6 systems: ``"direct"`` runs the network on every lag, ``"chained"`` composes the
            lag-1 motion.
        crop: border crop ratio, both sides together, in ``[0, 0.9)``.
        device: torch device (``"cpu"``, ``"cuda"``, ``"cuda:1"``...).
        batch_size: frames per batch of the render pass.
        refine: network refinement steps per pair.
        weights: localisation weights file; ``None``: the shipped ones.
        full_frame: refine the motion on the whole frame (``"auto"``: as the system's spec says).
        still_camera: ``*-filter`` systems: lock the view when the camera stood still (``"auto"``), always, never.
        keyframe_interval: estimate motion against a keyframe every K frames (1: frame to frame).
        frame_cache_mb: memory for the motion pass's last frames, reused by the render pass (0: decode twice).
        crf: H.264 quality, 0-51, lower is better.
        transforms: also write the per-frame transforms to this ``.json`` / ``.csv``.
        plot: also write a camera-path plot to this ``.png`` (needs matplotlib).
        progress: show a progress bar per pass on stderr (the command line's default; off for the library).
        overwrite: replace an existing output (and ``transforms`` / ``plot`` file); ``False`` refuses it before
            any work (ffmpeg's ``-y`` / ``-n``; the command line's default is ``False``).
        strict: damage in the input (skipped packets, an early end) is an error instead of a warning.
        cutoff_hz: instead of ``level``, the filter's cut-off in Hz (butterworth, fft, gaussian).
        window_s: instead of ``level``, the smoothing window in seconds (moving_average, ewma, the Kalman time
            constant, the Gaussian's sigma).
    """

    method: MethodName = DEFAULT_METHOD  # type: ignore[assignment]
    filter_name: Optional[FilterChoice] = None
    level: Optional[float] = None
    lag_motion: LagMotion = DEFAULT_LAG_MOTION  # type: ignore[assignment]
    crop: float = 0.1
    device: str = "cpu"
    batch_size: int = 8
    refine: int = 0
    weights: Optional[str] = None
    full_frame: Switch = "auto"
    still_camera: Switch = "auto"
    keyframe_interval: int = DEFAULT_KEYFRAME_INTERVAL
    frame_cache_mb: int = DEFAULT_FRAME_CACHE_MB
    crf: int = 18
    transforms: Optional[str] = None
    plot: Optional[str] = None
    progress: bool = False
    overwrite: bool = False
    strict: bool = False
    cutoff_hz: Optional[float] = None
    window_s: Optional[float] = None

    @classmethod
    def make(cls, options: Optional["StabilizeOptions"] = None, **overrides: Any) -> "StabilizeOptions":
        """``options`` (default: the defaults) with ``overrides`` replaced.

        Raises:
            TypeError: an override that is not an option.
        """
        base = options if options is not None else cls()
        if not isinstance(base, cls):
            raise TypeError(f"options must be a StabilizeOptions, got {type(base).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise TypeError(f"unknown option(s) {', '.join(unknown)}; choose from {', '.join(sorted(names))}")
        return dataclasses.replace(base, **overrides) if overrides else base

    @property
    def spec(self) -> SystemSpec:
        """The catalogue row of :attr:`method`."""
        return system_spec(self.method)

    @property
    def auto_filter(self) -> bool:
        return self.filter_name == "auto"

    def resolved_full_frame(self) -> bool:
        """:attr:`full_frame` with ``"auto"`` resolved by the system's spec."""
        return self.spec.full_frame if self.full_frame == "auto" else self.full_frame == "on"

    def validate(self) -> None:
        """Raise :class:`StabilizeError` for options that no input could make valid (before any decoding)."""
        self._validate_choices()
        if self.batch_size < 1:
            raise StabilizeError(f"--batch-size must be >= 1, got {self.batch_size}")
        if self.refine < 0:
            raise StabilizeError(f"--refine must be >= 0, got {self.refine}")
        if self.frame_cache_mb < 0:
            raise StabilizeError(f"--frame-cache-mb must be >= 0, got {self.frame_cache_mb}")
        if self.keyframe_interval < 1:
            raise StabilizeError(f"--keyframe-interval must be >= 1, got {self.keyframe_interval}")
        if not 0.0 <= self.crop < 0.9:  # also rejects NaN
            raise StabilizeError(f"--crop must be in [0, 0.9), got {self.crop}")
        if self.level is not None and not (math.isfinite(self.level) and self.level > 0):
            raise StabilizeError(f"--level must be a positive number, got {self.level}")
        for flag, value in (("--cutoff-hz", self.cutoff_hz), ("--window-s", self.window_s)):
            if value is not None and not (math.isfinite(value) and value > 0):
                raise StabilizeError(f"{flag} must be a positive number, got {value}")
        given = [flag for flag, value in (("--level", self.level), ("--cutoff-hz", self.cutoff_hz),
                                          ("--window-s", self.window_s)) if value is not None]
        if len(given) > 1:
            raise StabilizeError(f"{' and '.join(given)} set the same thing; give one")
        if self.auto_filter:
            if self.method not in AUTO_FILTER_METHODS:
                raise StabilizeError(f"--filter auto works with --method {' or '.join(AUTO_FILTER_METHODS)}, "
                                     f"not {self.method}")
            if given:
                raise StabilizeError(f"--filter auto chooses the level itself; drop {given[0]}")
        if not 0 <= self.crf <= 51:
            raise StabilizeError(f"--crf must be in [0, 51], got {self.crf}")
        for flag, path, exts in (("--transforms", self.transforms, TRANSFORMS_EXTENSIONS),
                                 ("--plot", self.plot, PLOT_EXTENSIONS)):
            if path is not None and os.path.splitext(path)[1].lower() not in exts:
                raise StabilizeError(f"{flag} {path}: expected one of {', '.join(exts)}")

    def _validate_choices(self) -> None:
        # the command line's argparse choices already hold these; a library caller may pass anything
        if self.method not in SYSTEMS:
            raise StabilizeError(f"--method {self.method}: choose one of {', '.join(SYSTEMS)}")
        if self.filter_name is not None and self.filter_name not in (*FILTERS, "auto"):
            raise StabilizeError(f"--filter {self.filter_name}: choose one of {', '.join(FILTERS)}, auto")
        if self.lag_motion not in LAG_MOTIONS:
            raise StabilizeError(f"--lag-motion {self.lag_motion}: choose one of {', '.join(LAG_MOTIONS)}")
        for flag, value in (("--full-frame", self.full_frame), ("--still-camera", self.still_camera)):
            if value not in _SWITCHES:
                raise StabilizeError(f"{flag} {value}: choose one of {', '.join(_SWITCHES)}")


def frame_cache_bytes(options: StabilizeOptions) -> int:
    """:attr:`StabilizeOptions.frame_cache_mb` in bytes."""
    return options.frame_cache_mb * 2 ** 20
