"""``python -m stn_stab stabilize INPUT -o OUTPUT``: a shaky video file in, a stable one out.

Many files (``stabilize A B C -o OUT_DIR``, or a folder as input) run in one process, or ``--jobs`` processes.

The work is :mod:`stn_stab.pipeline`'s: this module maps the arguments to
:class:`~stn_stab.pipeline.options.StabilizeOptions` and errors to exit codes, and loads no torch before it has
started decoding the motion pass's frames (:mod:`stn_stab.motion_input`): only then does it import the pipeline's
file run, :mod:`stn_stab.pipeline.file`, whose torch import overlaps the decoding.

Exit codes: 0 success, 2 bad input or arguments (one ``stn-stab: error: ...`` line on stderr), 1 an
unexpected internal error (one line too; ``--debug`` shows the traceback), 130 interrupted (Ctrl-C), 143 / 129
stopped by SIGTERM / SIGHUP (its temporary files deleted, as for Ctrl-C). With several inputs a failed file is
reported and the others go on; the exit code is then 2 (or 1 if an internal error was among the failures).
"""

import argparse
import os
import sys
from typing import List, Optional

from stn_stab.catalogue import (
    DEFAULT_KEYFRAME_INTERVAL,
    DEFAULT_LAG_MOTION,
    DEFAULT_METHOD,
    FILTERS,
    LAG_MOTIONS,
    METHODS,
)
from stn_stab.cli._command import (
    EXIT_BAD_INPUT,
    EXIT_INTERNAL,
    EXIT_OK,
    add_smoothing_strength,
    run_reporting_errors,
)
from stn_stab.io.errors import VideoError
from stn_stab.pipeline.errors import StabilizeError
from stn_stab.pipeline.options import DEFAULT_FRAME_CACHE_MB, MIN_SIZE, StabilizeOptions, frame_cache_bytes

__all__ = ["MIN_SIZE", "StabilizeError", "add_arguments", "main", "options_from_args", "run", "run_options"]

#: stn_stab.motion_input.MOTION_BATCH_FRAMES, for the help: the parser is built without importing the decoders
#: (PyAV, OpenCV), which only a run needs; a test keeps the two equal
MOTION_BATCH_FRAMES = 32
IMPORT_SWITCH_INTERVAL_S = 0.0002  # GIL switch interval while torch loads beside the decoding thread
USER_ERRORS = (VideoError, StabilizeError, OSError, ValueError)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", nargs="+",
                        help="input video file (never modified); several files, or a folder of videos, are "
                             "stabilised into the folder -o names, in one process")
    parser.add_argument("-o", "--output", required=True,
                        help="output video (.mp4, .mov, .mkv, .m4v); an existing file is kept unless -y is given. With "
                             "several inputs or a folder: the output folder (made if missing), one file per input "
                             "with the input's name")
    parser.add_argument("--method", default=DEFAULT_METHOD, choices=list(METHODS),
                        help=f"stabilisation system (default {DEFAULT_METHOD})")
    parser.add_argument("--filter", dest="filter_name", default=None, choices=FILTERS + ["auto"],
                        help="path filter of the *-filter methods; 'auto' (translation-filter, homography-filter) "
                             "picks a Table 7.1 filter and level per video from its camera path, without ground "
                             "truth (docs/filter_selection.md)")
    add_smoothing_strength(parser, "filter level as in the thesis's Table 7.1 (cut-off in 1/100 Hz, sigma in "
                                   "frames, Kalman R/Q ratio)")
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
    replace = parser.add_mutually_exclusive_group()
    replace.add_argument("-y", "--overwrite", dest="overwrite", action="store_true", default=False,
                         help="replace existing output files (the video, --transforms, --plot), as ffmpeg's -y")
    replace.add_argument("-n", "--no-overwrite", dest="overwrite", action="store_false",
                         help="never replace an existing output (the default: it is an error, as ffmpeg's -n)")
    parser.add_argument("--strict", action="store_true",
                        help="damage in the input (damaged packets skipped, frames missing at the end) is an error "
                             "(exit 2), not a warning")
    parser.add_argument("--jobs", type=int, default=1,
                        help="several inputs: files stabilised at once, each in a process of its own (1)")
    parser.add_argument("--skip-existing", action="store_true",
                        help="several inputs: keep an output that exists already (a re-run resumes)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars, no summary line")
    parser.add_argument("--debug", action="store_true", help="show the Python traceback of internal errors")


def options_from_args(args: argparse.Namespace) -> StabilizeOptions:
    """The pipeline's options from the parsed arguments (:func:`add_arguments`)."""
    return StabilizeOptions(
        method=args.method, filter_name=args.filter_name, level=args.level, lag_motion=args.lag_motion,
        crop=args.crop, device=args.device, batch_size=args.batch_size, refine=args.refine, weights=args.weights,
        full_frame=args.full_frame, still_camera=args.still_camera, keyframe_interval=args.keyframe_interval,
        frame_cache_mb=args.frame_cache_mb, crf=args.crf, transforms=args.transforms, plot=args.plot,
        progress=not args.quiet, overwrite=args.overwrite, strict=args.strict, cutoff_hz=args.cutoff_hz,
        window_s=args.window_s)


def _import_beside_decoding():
    """Import :func:`stn_stab.pipeline.file.run_stabilize` (torch, kornia, the network).

    The import runs Python code nearly all the time, and the decoding thread needs the GIL briefly for every
    frame: with a 0.2 ms switch interval instead of 5 ms it gets it sooner, and decodes more frames while the
    import lasts (the import takes no longer).
    """
    previous = sys.getswitchinterval()
    sys.setswitchinterval(IMPORT_SWITCH_INTERVAL_S)
    try:
        from stn_stab.pipeline.file import run_stabilize
    finally:
        sys.setswitchinterval(previous)
    return run_stabilize


def run_options(input: str, output: str, options: StabilizeOptions, debug: bool = False) -> int:
    """Stabilise one file as the command line does: every error and warning is one ``stn-stab: ...`` line on
    stderr, and (unless ``options.progress`` is off) one summary line on stdout.

    Returns:
        The exit code: 0, 2 (bad input or arguments), 1 (internal error), 130 (interrupted) or 128 + the number
        of the stop signal (SIGTERM: 143).
    """
    def stabilize():
        options.validate()  # bad options fail at once, before any decoding or torch
        from stn_stab.motion_input import MotionInput  # the decoders (PyAV, OpenCV), not torch

        # the motion pass's decoding starts first, in a thread, and runs while torch loads
        motion_input = MotionInput.start(input, cache_bytes=frame_cache_bytes(options), strict=options.strict)
        try:
            run_stabilize = _import_beside_decoding()
            return run_stabilize(input, output, options, motion_input)
        finally:
            if motion_input is not None:
                motion_input.close()

    report, code = run_reporting_errors(stabilize, USER_ERRORS, debug, "interrupted; no output written")
    if report is None:
        return code
    if options.progress:
        print(f"{output}: {report.frames} frames, {report.size_in[0]}x{report.size_in[1]} -> "
              f"{report.size_out[0]}x{report.size_out[1]}, {report.system}"
              f"{', still camera: view locked' if report.locked_view else ''}"
              f"{', audio kept' if report.audio else ''}"
              f"{f', {report.skipped_packets} damaged packet(s) skipped' if report.skipped_packets else ''}"
              f"{f', {report.missing_frames} frame(s) missing' if report.missing_frames else ''}")
    return code


def _is_batch(inputs: List[str]) -> bool:
    return len(inputs) > 1 or os.path.isdir(inputs[0])


def run_batch(inputs: List[str], out_dir: str, options: StabilizeOptions, jobs: int = 1,
              skip_existing: bool = False, debug: bool = False) -> int:
    """Stabilise many files (folders expanded) into ``out_dir``: a progress bar over the files, each failure on a
    ``stn-stab: error: FILE: ...`` line, and a summary table on stdout (unless ``options.progress`` is off).

    Returns:
        0 when every file was stabilised (or skipped), 2 when some failed on their input, 1 when an internal error
        was among the failures; 2 also for bad arguments, before any file; 130 / 128 + signal when stopped.
    """
    def stabilize():
        from stn_stab.pipeline.batch import batch_outputs, stabilize_files

        options.validate()
        if options.transforms or options.plot:
            raise StabilizeError("--transforms and --plot write one file: give one input")
        if jobs < 1:
            raise StabilizeError(f"--jobs must be >= 1, got {jobs}")
        batch_outputs(inputs, out_dir)  # bad inputs or clashing names fail before any work
        return stabilize_files(inputs, out_dir, options, jobs=jobs, skip_existing=skip_existing,
                               progress=options.progress)

    reports, code = run_reporting_errors(stabilize, USER_ERRORS, debug, "interrupted")
    if reports is None:
        return code
    from stn_stab.pipeline.batch import summary_table

    for report in reports:
        for text in report.warnings:
            print(f"stn-stab: warning: {report.input}: {text}", file=sys.stderr)
        if report.error is not None:  # most errors name the file already
            named = report.error if report.error.startswith(report.input) else f"{report.input}: {report.error}"
            print(f"stn-stab: error: {named}", file=sys.stderr)
    if options.progress:
        print(summary_table(reports))
    failed = [r for r in reports if not r.ok]
    if not failed:
        return EXIT_OK
    return EXIT_INTERNAL if any(r.error_kind == "internal" for r in failed) else EXIT_BAD_INPUT


def run(args: argparse.Namespace) -> int:
    """Run with parsed arguments (:func:`add_arguments`); returns the exit code."""
    options = options_from_args(args)
    if _is_batch(args.input):
        return run_batch(args.input, args.output, options, args.jobs, args.skip_existing, args.debug)
    return run_options(args.input[0], args.output, options, args.debug)


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="stn-stab stabilize", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
