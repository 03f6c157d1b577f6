"""``python -m stn_stab make-dataset [--stable PATHS...] --out DIR``: stable videos in, a stable/unstable dataset out.

Algorithm 1 of the thesis: every stable video gets a random, EWMA-smoothed similarity shake per frame (from a
bank of measured matrices, ``--pool``, or uniform within ``--max-angle`` / ``--max-shift`` / ``--max-scale``),
the smallest border-free crop is taken from GT and shaken frames alike, and ``DIR/NNNNN/{GT.mp4,
unstable.mp4, params.csv}`` plus ``DIR/manifest.json`` are written (see :mod:`stn_stab.data.dataset` and
docs/dataset.md). With no ``--stable`` a small procedural dataset is made. Same ``--seed``, same dataset.

Exit codes: 0 success, 2 bad input or arguments (one ``stn-stab: error: ...`` line on stderr), 1 an
unexpected internal error (one line too; ``--debug`` shows the traceback), 130 interrupted (Ctrl-C), 143 / 129
stopped by SIGTERM / SIGHUP (its temporary files deleted, as for Ctrl-C). Inputs are only
read; on any error nothing of the dataset is left behind.
"""

from __future__ import annotations

import argparse
import math
import sys
from typing import TYPE_CHECKING, List, Optional, Tuple

from stn_stab.cli._command import (
    run_reporting_errors,
)
from stn_stab.io.errors import VideoError

if TYPE_CHECKING:
    from stn_stab.data.dataset import DatasetVideo

#: stn_stab.data.dataset.PROCEDURAL_PATTERN, for the help without importing the dataset code (torch); a test
#: keeps the two equal
PROCEDURAL_PATTERN = ("pan", "pan", "static")

#: stn_stab.data.shake_profiles.SHAKE_PROFILES, for the same reason (a test keeps the two equal)
SHAKE_PROFILES = ("thesis", "drift", "walking", "vehicle", "pan")


def _size(text: str) -> Tuple[int, int]:
    parts = text.lower().split("x")
    try:
        width, height = (int(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 320x240, got {text!r}") from None
    if width < 1 or height < 1:
        raise argparse.ArgumentTypeError(f"sizes must be positive, got {text!r}")
    return width, height


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--stable", nargs="+", default=[], metavar="PATH",
                        help="stable video files (never modified); none: a procedural dataset")
    parser.add_argument("--out", required=True, help="dataset folder to create (must be new or empty)")
    parser.add_argument("--seed", type=int, default=0, help="seed of every random choice (0)")
    parser.add_argument("--category", nargs="+", default=None, metavar="NAME",
                        help="category of the --stable videos: one for all or one per video (real)")
    parser.add_argument("--static", action="store_true",
                        help="the --stable videos show a still camera: their true inter-frame motion is then "
                             "known (identity) and written to params.csv")
    parser.add_argument("--procedural", type=int, default=None, metavar="N",
                        help=f"add N built-in procedural clips cycling {', '.join(PROCEDURAL_PATTERN)} "
                             f"(default {len(PROCEDURAL_PATTERN)} without --stable, else 0)")
    parser.add_argument("--frames", type=int, default=90, help="frames per procedural clip (90)")
    parser.add_argument("--size", type=_size, default=(320, 240), metavar="WxH",
                        help="procedural frame size (320x240)")
    parser.add_argument("--shake", default="thesis", choices=SHAKE_PROFILES, metavar="PROFILE",
                        help=f"shake profile: {', '.join(SHAKE_PROFILES)} (thesis: Algorithm 1 with the --max-* "
                             "ranges, --ewma-alpha and --pool; the others have their own parameters, "
                             "docs/dataset.md)")
    parser.add_argument("--pool", default=None, metavar="FILE",
                        help="bank of measured shake matrices (.json, .npy, .csv, .txt) to pick from, as the "
                             "thesis did with DeepStab's pairs; overrides the --max-* ranges")
    parser.add_argument("--pool-size", type=_size, default=None, metavar="WxH",
                        help="frame size the --pool matrices were measured on (needed unless the .json says)")
    parser.add_argument("--max-angle", type=float, default=1.0, help="largest shake rotation, degrees (1.0)")
    parser.add_argument("--max-shift", type=float, default=0.03,
                        help="largest shake shift, fraction of the frame size (0.03)")
    parser.add_argument("--max-scale", type=float, default=0.02, help="largest |log scale| of the shake (0.02)")
    parser.add_argument("--ewma-alpha", type=float, default=0.5,
                        help="EWMA weight of the new frame's shake, (0, 1]; 1 = no smoothing (0.5)")
    parser.add_argument("--crop", type=float, default=None, metavar="RATIO",
                        help="force this crop ratio (both sides together) instead of each video's smallest "
                             "border-free one; it must be border-free too")
    parser.add_argument("--crf", type=int, default=0, help="H.264 quality, 0-51, 0 = lossless 4:2:0 (0)")
    parser.add_argument("--preset", default="veryfast", help="x264 preset (veryfast)")
    parser.add_argument("--max-frames", type=int, default=None, metavar="N",
                        help="use at most N frames of each stable video")
    parser.add_argument("--batch-size", type=int, default=8, help="frames in memory per step (8)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars, no summary")
    parser.add_argument("--debug", action="store_true", help="show the Python traceback of internal errors")




def _check_args(args: argparse.Namespace) -> None:
    from stn_stab.data.dataset import DatasetError

    for flag, value in (("--max-angle", args.max_angle), ("--max-shift", args.max_shift),
                        ("--max-scale", args.max_scale)):
        if not (math.isfinite(value) and value >= 0.0):
            raise DatasetError(f"{flag} must be a number >= 0, got {value}")
    if not (0.0 < args.ewma_alpha <= 1.0):
        raise DatasetError(f"--ewma-alpha must be in (0, 1], got {args.ewma_alpha}")
    if args.crop is not None and not (0.0 <= args.crop < 0.9):
        raise DatasetError(f"--crop must be in [0, 0.9), got {args.crop}")
    if not 0 <= args.crf <= 51:
        raise DatasetError(f"--crf must be in [0, 51], got {args.crf}")
    if args.max_frames is not None and args.max_frames < 2:
        raise DatasetError(f"--max-frames must be >= 2, got {args.max_frames}")
    if args.procedural is not None and args.procedural < 0:
        raise DatasetError(f"--procedural must be >= 0, got {args.procedural}")
    if args.frames < 2:
        raise DatasetError(f"--frames must be >= 2, got {args.frames}")
    if args.batch_size < 1:
        raise DatasetError(f"--batch-size must be >= 1, got {args.batch_size}")
    if args.seed < 0:
        raise DatasetError(f"--seed must be >= 0, got {args.seed}")
    if args.pool_size is not None and args.pool is None:
        raise DatasetError("--pool-size needs --pool")
    if args.category is not None and not args.stable:
        raise DatasetError("--category applies to --stable videos; procedural clips have their own")
    if args.static and not args.stable:
        raise DatasetError("--static applies to --stable videos")
    if args.category is not None and len(args.category) not in (1, len(args.stable)):
        raise DatasetError(f"--category: give one name for all --stable videos or one per video "
                           f"({len(args.stable)}), got {len(args.category)}")


def build(args: argparse.Namespace) -> List[DatasetVideo]:
    """Make the dataset described by the namespace of :func:`add_arguments`."""
    from stn_stab.data.dataset import make_dataset

    _check_args(args)
    return make_dataset(
        args.out, args.stable, categories=args.category, static=args.static, procedural=args.procedural,
        procedural_frames=args.frames, procedural_size=args.size, seed=args.seed, pool=args.pool,
        pool_size=args.pool_size, max_angle_deg=args.max_angle, max_shift_frac=args.max_shift,
        max_log_scale=args.max_scale, ewma_alpha=args.ewma_alpha, crop_ratio=args.crop, crf=args.crf,
        preset=args.preset, max_frames=args.max_frames, batch_size=args.batch_size, progress=not args.quiet,
        shake_profile=getattr(args, "shake", "thesis"),
    )


def run(args: argparse.Namespace) -> int:
    """Run with parsed arguments; every error and warning is one ``stn-stab: ...`` line on stderr.

    Returns:
        The exit code: 0, 2 (bad input or arguments), 1 (internal error), 130 (interrupted) or 128 + the number
        of the stop signal (SIGTERM: 143).
    """
    from stn_stab.data.dataset import DatasetError  # torch: imported once the command runs, not for --help

    videos, code = run_reporting_errors(lambda: build(args), (VideoError, DatasetError, OSError, ValueError),
                                        args.debug, "interrupted; no dataset written")
    if videos is None:
        return code
    if not args.quiet:
        frames = sum(v.num_frames for v in videos)
        counts: dict = {}
        for video in videos:
            counts[video.category] = counts.get(video.category, 0) + 1
        shown = ", ".join(f"{n} {name}" for name, n in counts.items())
        print(f"{args.out}: {len(videos)} video pair(s), {frames} frames ({shown})")
    return code


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="stn-stab make-dataset", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
