"""``python -m stn_stab export -o stabilizer.pt``: a TorchScript stabiliser for other applications.

The file holds the whole graph (localisation net, planner, smoother, synthesis) and its weights; loading
it needs only ``torch``: ``torch.jit.load("stabilizer.pt")(video)`` with ``video`` a float ``(T, 3, H, W)``
tensor in [0, 1] returns the stabilised ``(T, 3, H', W')``.
"""

import argparse
import os
import sys
from typing import List, Optional

import torch

from stn_stab.motion.estimator import MotionEstimator
from stn_stab.systems import DEFAULT_METHOD, FILTERS, METHODS, build_stabilizer


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-o", "--output", required=True, help="output file, e.g. stabilizer.pt")
    parser.add_argument("--method", default=DEFAULT_METHOD, choices=list(METHODS))
    parser.add_argument("--filter", dest="filter_name", default=None, choices=FILTERS)
    parser.add_argument("--level", type=float, default=None)
    parser.add_argument("--fps", type=float, default=30.0, help="frame rate the filter cut-offs assume (30)")
    parser.add_argument("--crop", type=float, default=0.1)
    parser.add_argument("--refine", type=int, default=1)
    parser.add_argument("--weights", default=None)


def export_scripted(path: str, method: str = DEFAULT_METHOD, filter_name: Optional[str] = None,
                    level: Optional[float] = None, fps: float = 30.0, crop_ratio: float = 0.1,
                    refine_iterations: int = 1, weights: Optional[str] = None) -> torch.jit.ScriptModule:
    """Script the named stabiliser and save it to ``path`` (atomically). Returns the scripted module."""
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):  # before the weights are loaded and the graph compiled
        raise FileNotFoundError(f"output folder does not exist: {folder}")
    estimator = MotionEstimator.pretrained(refine_iterations=refine_iterations, weights=weights)
    module = build_stabilizer(method, filter_name, level, fps=fps, estimator=estimator, crop_ratio=crop_ratio)
    scripted = torch.jit.script(module.eval())
    tmp = path + ".tmp"
    scripted.save(tmp)
    os.replace(tmp, path)
    return scripted


def run(args: argparse.Namespace) -> int:
    try:
        export_scripted(args.output, args.method, args.filter_name, args.level, args.fps, args.crop, args.refine,
                        args.weights)
    except (ValueError, FileNotFoundError, OSError) as err:
        print(f"stn-stab: error: {err}", file=sys.stderr)
        return 2
    print(f"{args.output}: TorchScript stabiliser ({args.method}); load with torch.jit.load")
    return 0


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="stn-stab export", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
