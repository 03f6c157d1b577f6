"""``python -m stn_stab stabilize INPUT -o OUTPUT``: a shaky video file in, a stable one out.

Two streaming passes over the file (motion, then rendering) with the small camera path planned in
between, so memory does not grow with the video's length. Audio, frame count, timestamps (variable frame
rate too) and rotation metadata are kept. Every output (the video, ``--transforms``, ``--plot``) is written
to a temporary file and renamed only when the whole run succeeded: a failure never leaves a partial file nor
touches an existing one, and the input is only ever opened for reading.

This module is the command line itself (arguments, errors, exit codes) and loads no torch: it starts decoding
the motion pass's frames (:mod:`stn_stab.motion_input`) and only then imports the work,
:mod:`stn_stab.cli.stabilize_file`, whose torch import (1.4-1.8 s) overlaps the decoding.

Exit codes: 0 success, 2 bad input or arguments (one ``stn-stab: error: ...`` line on stderr), 1 an
unexpected internal error (one line too; ``--debug`` shows the traceback), 130 interrupted (Ctrl-C), 143 / 129
stopped by SIGTERM / SIGHUP (its temporary files deleted, as for Ctrl-C).
"""

import argparse
import math
import os
import sys
from typing import List, Optional

from stn_stab.cli._command import run_reporting_errors
from stn_stab.io.errors import VideoError
from stn_stab.motion_input import MOTION_BATCH_FRAMES, MotionInput
from stn_stab.system_names import (
    DEFAULT_KEYFRAME_INTERVAL,
    DEFAULT_LAG_MOTION,
    DEFAULT_METHOD,
    FILTERS,
    LAG_MOTIONS,
    METHODS,
)

MIN_SIZE = 32  # smaller frames carry too little detail for the 160x120 network
TRANSFORMS_EXTENSIONS = (".json", ".csv")
PLOT_EXTENSIONS = (".png",)
AUTO_FILTER_METHODS = ("translation-filter", "homography-filter")
IMPORT_SWITCH_INTERVAL_S = 0.0002  # GIL switch interval while torch loads beside the decoding thread
#: the motion pass's last decoded frames kept for the render pass (stn_stab.io.frame_cache), in MB: the render
#: pass need not decode those again. A fixed budget, so the peak memory is the same for every length; this one
#: keeps the peak RSS under 1.5 GB up to 1080p (1.13 GB without a cache at 1080p, 0.87 GB at 720p) and holds the
#: last 242 frames (8 s) of a 720p video
DEFAULT_FRAME_CACHE_MB = 320


class StabilizeError(Exception):
    """A user-facing error: printed as one line, exit code 2."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", help="input video file (never modified)")
    parser.add_argument("-o", "--output", required=True,
                        help="output video (.mp4, .mov, .mkv, .m4v); an existing file is replaced on success")
    parser.add_argument("--method", default=DEFAULT_METHOD, choices=list(METHODS),
                        help=f"stabilisation system (default {DEFAULT_METHOD})")
    parser.add_argument("--filter", dest="filter_name", default=None, choices=FILTERS + ["auto"],
                        help="path filter of the *-filter methods; 'auto' (translation-filter, homography-filter) "
                             "picks a Table 7.1 filter and level per video from its camera path, without ground "
                             "truth (docs/filter_selection.md)")
    parser.add_argument("--level", type=float, default=None,
                        help="filter level as in the thesis's Table 7.1 (cut-off in 1/100 Hz, sigma in frames, "
                             "Kalman R/Q ratio)")
    parser.add_argument("--lag-motion", default=DEFAULT_LAG_MOTION, choices=LAG_MOTIONS,
                        help="Ch. 5/6 systems (homography-ma*, translation-ewma*): 'direct' runs the network on every "
                             "frame and each of the previous 20 (the thesis), 'chained' on one pair per frame (against "
                             "its keyframe) and composes the rest: 20x less motion work, the same SSIM on our dataset "
                             f"({DEFAULT_LAG_MOTION})")
    parser.add_argument("--crop", type=float, default=0.1, help="border crop ratio, both sides together (0.1)")
    parser.add_argument("--device", default="cpu", help="torch device: cpu, cuda, cuda:1, ... (cpu)")
    parser.add_argument("--batch-size", type=int, default=8,
                        help="frames per batch of the render pass (8); the motion pass reads its small frames in "
                             f"batches of at least {MOTION_BATCH_FRAMES}")
    parser.add_argument("--refine", type=int, default=0, help="network refinement steps per pair (0: measured no gain)")
    parser.add_argument("--weights", default=None, help="localisation weights (default: the shipped ones)")
    parser.add_argument("--full-frame", default="auto", choices=["auto", "on", "off"],
                        help="refine the motion on the whole frame, towards the dominant (background) motion; "
                             "auto: on for the warp systems, off for the translation ones (3.5x faster)")
    parser.add_argument("--still-camera", default="auto", choices=["auto", "on", "off"],
                        help="*-filter methods: lock the view to one position (a tripod) when the smoothed camera path "
                             "stays still (auto), always (on) or never (off) (auto)")
    parser.add_argument("--keyframe-interval", type=int, default=DEFAULT_KEYFRAME_INTERVAL,
                        help="estimate each frame's motion against a keyframe every K frames, not against the "
                             "previous frame, so that errors do not add up along the path; 1: frame to frame "
                             f"({DEFAULT_KEYFRAME_INTERVAL})")
    parser.add_argument("--frame-cache-mb", type=int, default=DEFAULT_FRAME_CACHE_MB,
                        help="memory for keeping the motion pass's last decoded frames for the render pass, which "
                             "then decodes only the frames before them (320: the last ~8 s of a 720p video, ~3.5 s "
                             "of a 1080p one); memory stays bounded. 0: decode everything twice "
                             f"({DEFAULT_FRAME_CACHE_MB})")
    parser.add_argument("--crf", type=int, default=18, help="H.264 quality, 0-51, lower is better (18)")
    parser.add_argument("--transforms", default=None, help="write per-frame transforms to this .json or .csv")
    parser.add_argument("--plot", default=None, help="write a camera-path plot (raw vs smoothed) to this .png")
    parser.add_argument("--quiet", action="store_true", help="no progress bars, no summary line")
    parser.add_argument("--debug", action="store_true", help="show the Python traceback of internal errors")




def check_args(args: argparse.Namespace) -> None:
    """Raise :class:`StabilizeError` for arguments that no input could make valid."""
    if args.batch_size < 1:
        raise StabilizeError(f"--batch-size must be >= 1, got {args.batch_size}")
    if args.refine < 0:
        raise StabilizeError(f"--refine must be >= 0, got {args.refine}")
    if args.frame_cache_mb < 0:
        raise StabilizeError(f"--frame-cache-mb must be >= 0, got {args.frame_cache_mb}")
    if args.keyframe_interval < 1:
        raise StabilizeError(f"--keyframe-interval must be >= 1, got {args.keyframe_interval}")
    if not 0.0 <= args.crop < 0.9:  # also rejects NaN
        raise StabilizeError(f"--crop must be in [0, 0.9), got {args.crop}")
    if args.level is not None and not (math.isfinite(args.level) and args.level > 0):
        raise StabilizeError(f"--level must be a positive number, got {args.level}")
    if args.filter_name == "auto":
        if args.method not in AUTO_FILTER_METHODS:
            raise StabilizeError(f"--filter auto works with --method {' or '.join(AUTO_FILTER_METHODS)}, "
                                 f"not {args.method}")
        if args.level is not None:
            raise StabilizeError("--filter auto chooses the level itself; drop --level")
    if not 0 <= args.crf <= 51:
        raise StabilizeError(f"--crf must be in [0, 51], got {args.crf}")
    for flag, path, exts in (("--transforms", args.transforms, TRANSFORMS_EXTENSIONS),
                             ("--plot", args.plot, PLOT_EXTENSIONS)):
        if path is not None and os.path.splitext(path)[1].lower() not in exts:
            raise StabilizeError(f"{flag} {path}: expected one of {', '.join(exts)}")


def frame_cache_bytes(args: argparse.Namespace) -> int:
    """``--frame-cache-mb`` in bytes."""
    return args.frame_cache_mb * 2 ** 20


def _import_beside_decoding():
    """Import :func:`stn_stab.cli.stabilize_file.stabilize_file` (torch, kornia, the network: 1.4-1.8 s).

    The import runs Python code nearly all the time, and the decoding thread needs the GIL briefly for every
    frame: with a 0.2 ms switch interval instead of 5 ms it gets it sooner, and decodes 245 instead of 180 of a
    10 s 720p clip's 300 frames while the import lasts (the import takes no longer).
    """
    previous = sys.getswitchinterval()
    sys.setswitchinterval(IMPORT_SWITCH_INTERVAL_S)
    try:
        from stn_stab.cli.stabilize_file import stabilize_file
    finally:
        sys.setswitchinterval(previous)
    return stabilize_file


def run(args: argparse.Namespace) -> int:
    """Run with parsed arguments; every error and warning is one ``stn-stab: ...`` line on stderr.

    Returns:
        The exit code: 0, 2 (bad input or arguments), 1 (internal error), 130 (interrupted) or 128 + the number
        of the stop signal (SIGTERM: 143).
    """
    def stabilize() -> dict:
        check_args(args)  # bad arguments fail at once, before any decoding or torch
        # the motion pass's decoding starts first, in a thread, and runs while torch loads
        motion_input = MotionInput.start(args.input, cache_bytes=frame_cache_bytes(args))
        try:
            stabilize_file = _import_beside_decoding()
            return stabilize_file(args, motion_input)
        finally:
            if motion_input is not None:
                motion_input.close()

    summary, code = run_reporting_errors(stabilize, (VideoError, StabilizeError, OSError, ValueError), args.debug,
                                         "interrupted; no output written")
    if summary is None:
        return code
    if not args.quiet:
        print(f"{args.output}: {summary['frames']} frames, {summary['size_in'][0]}x{summary['size_in'][1]} -> "
              f"{summary['size_out'][0]}x{summary['size_out'][1]}, {summary['system']}"
              f"{', still camera: view locked' if summary['locked_view'] else ''}"
              f"{', audio kept' if summary['audio'] else ''}")
    return code


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="stn-stab stabilize", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
