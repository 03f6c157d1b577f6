"""``python -m stn_stab export -o stabilizer.pt``: a stabiliser for other applications, loadable with torch alone.

The file holds the whole graph (localisation net, planner, smoother, synthesis) and its weights.

- ``.pt`` (TorchScript, the default): ``torch.jit.load("stabilizer.pt")(video)`` with ``video`` a float
  ``(T, 3, H, W)`` tensor in [0, 1] of any length and size returns the stabilised ``(T, 3, H', W')``.
- ``.pt2`` (``torch.export``): ``torch.export.load("stabilizer.pt2").module()(video)``. The program is
  specialised to the clip shape given at export (``--frames``, ``--size``): the planners loop over frames in
  Python, so ``T``, ``H`` and ``W`` become constants of the graph. Feed it windows of that shape.
- ``.onnx``: the same graph for onnxruntime (needs ``pip install "stn_stab[onnx]"``), the same shape rule.

The export functions live in :mod:`stn_stab.export`; this module parses the command line.
"""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING, List, Optional, Tuple

from stn_stab.catalogue import (
    DEFAULT_KEYFRAME_INTERVAL,
    DEFAULT_LAG_MOTION,
    DEFAULT_METHOD,
    FILTERS,
    LAG_MOTIONS,
    METHODS,
)
from stn_stab.cli._command import add_smoothing_strength

if TYPE_CHECKING:
    import torch

    from stn_stab.stabilizer import StabilizerModule

# torch and the stabiliser are imported where they are used: `export --help` loads neither


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-o", "--output", required=True,
                        help="output file: .pt for TorchScript, .pt2 for a torch.export program, .onnx for ONNX")
    parser.add_argument("--method", default=DEFAULT_METHOD, choices=list(METHODS))
    parser.add_argument("--filter", dest="filter_name", default=None, choices=FILTERS)
    add_smoothing_strength(parser)
    parser.add_argument("--fps", type=float, default=None,
                        help="frame rate of the videos it will stabilise: the *-filter systems are built for one "
                             "(default: 30, with a warning)")
    parser.add_argument("--crop", type=float, default=0.1)
    parser.add_argument("--lag-motion", default=DEFAULT_LAG_MOTION, choices=LAG_MOTIONS,
                        help=f"Ch. 5/6 systems: as for `stabilize` ({DEFAULT_LAG_MOTION})")
    parser.add_argument("--refine", type=int, default=0, help="network refinement steps (0, as `stabilize`)")
    parser.add_argument("--weights", default=None)
    parser.add_argument("--keyframe-interval", type=int, default=DEFAULT_KEYFRAME_INTERVAL,
                        help=f"as for `stabilize` ({DEFAULT_KEYFRAME_INTERVAL})")
    parser.add_argument("--still-camera", default="auto", choices=["auto", "on", "off"],
                        help="*-filter methods: the view lock, as `stabilize --still-camera` (auto)")
    parser.add_argument("--frames", type=int, default=60, help=".pt2/.onnx only: clip length T it accepts (60)")
    parser.add_argument("--size", default="640x360", help=".pt2/.onnx only: frame size WxH it accepts (640x360)")


def export_scripted(path: str, method: str = DEFAULT_METHOD, filter_name: Optional[str] = None,
                    level: Optional[float] = None, fps: Optional[float] = None, crop_ratio: float = 0.1,
                    refine_iterations: int = 0, weights: Optional[str] = None,
                    lag_motion: str = DEFAULT_LAG_MOTION,
                    keyframe_interval: int = DEFAULT_KEYFRAME_INTERVAL,
                    still_camera: str = "auto", cutoff_hz: Optional[float] = None,
                    window_s: Optional[float] = None) -> torch.jit.ScriptModule:
    """Script the named stabiliser and save it to ``path`` (atomically). Returns the scripted module."""
    module = _build(path, method, filter_name, level, fps, crop_ratio, refine_iterations, weights, lag_motion,
                    keyframe_interval, still_camera, cutoff_hz, window_s)
    from stn_stab import export as library_export

    return library_export.export_torchscript(module, path)


def export_program(path: str, num_frames: int, height: int, width: int, method: str = DEFAULT_METHOD,
                   filter_name: Optional[str] = None, level: Optional[float] = None, fps: Optional[float] = None,
                   crop_ratio: float = 0.1, refine_iterations: int = 0,
                   weights: Optional[str] = None, lag_motion: str = DEFAULT_LAG_MOTION,
                   keyframe_interval: int = DEFAULT_KEYFRAME_INTERVAL,
                   still_camera: str = "auto", cutoff_hz: Optional[float] = None,
                   window_s: Optional[float] = None) -> torch.export.ExportedProgram:
    """``torch.export`` the named stabiliser for clips ``(num_frames, 3, height, width)``; save it to ``path``.

    Returns:
        The exported program; ``program.module()(video)`` runs it.
    """
    _check_shape(num_frames, height, width)
    module = _build(path, method, filter_name, level, fps, crop_ratio, refine_iterations, weights, lag_motion,
                    keyframe_interval, still_camera, cutoff_hz, window_s)
    from stn_stab import export as library_export

    return library_export.export_program(module, path, (num_frames, height, width))


def export_onnx(path: str, num_frames: int, height: int, width: int, method: str = DEFAULT_METHOD,
                filter_name: Optional[str] = None, level: Optional[float] = None, fps: Optional[float] = None,
                crop_ratio: float = 0.1, refine_iterations: int = 0,
                weights: Optional[str] = None, lag_motion: str = DEFAULT_LAG_MOTION,
                keyframe_interval: int = DEFAULT_KEYFRAME_INTERVAL, still_camera: str = "auto",
                cutoff_hz: Optional[float] = None, window_s: Optional[float] = None) -> None:
    """The named stabiliser as an ONNX graph for clips ``(num_frames, 3, height, width)``, saved to ``path``."""
    _check_shape(num_frames, height, width)
    module = _build(path, method, filter_name, level, fps, crop_ratio, refine_iterations, weights, lag_motion,
                    keyframe_interval, still_camera, cutoff_hz, window_s)
    from stn_stab import export as library_export

    library_export.export_onnx(module, path, (num_frames, height, width))


def _check_shape(num_frames: int, height: int, width: int) -> None:
    if num_frames < 2:
        raise ValueError(f"--frames must be >= 2, got {num_frames}")
    if height < 16 or width < 16:
        raise ValueError(f"--size must be at least 16x16, got {width}x{height}")


def _build(path: str, method: str, filter_name: Optional[str], level: Optional[float], fps: Optional[float],
           crop_ratio: float, refine_iterations: int, weights: Optional[str], lag_motion: str,
           keyframe_interval: int, still_camera: str, cutoff_hz: Optional[float] = None,
           window_s: Optional[float] = None) -> StabilizerModule:
    from stn_stab import export as library_export

    library_export._check_folder(path)  # before the weights are loaded and the graph compiled
    # fps None: the library assumes 30 fps, with a warning, for the systems that depend on it
    return library_export.build_for_export(fps, method, filter_name, level, crop_ratio, refine_iterations, weights,
                                           lag_motion, keyframe_interval, still_camera, cutoff_hz=cutoff_hz,
                                           window_s=window_s)


def parse_size(text: str) -> Tuple[int, int]:
    """``"WxH"`` -> ``(height, width)``."""
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.isdigit() for p in parts):
        raise ValueError(f"--size must look like 640x360, got {text!r}")
    return int(parts[1]), int(parts[0])


def run(args: argparse.Namespace) -> int:
    options = (args.method, args.filter_name, args.level, args.fps, args.crop, args.refine, args.weights,
               args.lag_motion, args.keyframe_interval, args.still_camera, args.cutoff_hz, args.window_s)
    try:
        if args.output.lower().endswith(".pt2"):
            height, width = parse_size(args.size)
            export_program(args.output, args.frames, height, width, *options)
            print(f"{args.output}: torch.export program ({args.method}) for ({args.frames}, 3, {height}, {width}) "
                  "clips; load with torch.export.load(...).module()")
        elif args.output.lower().endswith(".onnx"):
            height, width = parse_size(args.size)
            export_onnx(args.output, args.frames, height, width, *options)
            print(f"{args.output}: ONNX graph ({args.method}) for ({args.frames}, 3, {height}, {width}) clips; "
                  "run with onnxruntime.InferenceSession")
        else:
            export_scripted(args.output, *options)
            print(f"{args.output}: TorchScript stabiliser ({args.method}); load with torch.jit.load")
    except (ValueError, FileNotFoundError, OSError, ImportError) as err:
        print(f"stn-stab: error: {err}", file=sys.stderr)
        return 2
    return 0


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="stn-stab export", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
