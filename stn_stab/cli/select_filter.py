"""``python -m stn_stab select-filter --dataset DIR``: the thesis's filter selection (Sec. 7.2) on a dataset.

For every video of a dataset (``make-dataset``'s layout) the motion of ``unstable.mp4`` is estimated once; then
each of Table 7.1's 20 filter-levels runs in the translation and the homography filter systems, its output is
scored against ``GT.mp4`` with Stab (Eq. 7.1), and the filter-levels are ranked. The report counts how often each
filter and level wins, and measures a ground-truth-free automatic choice against the fixed default (Tables
7.2 / 7.3) and the per-video best. ``--out`` receives ``results.json``, ``report.md`` and ``wins.png``.

Exit codes: 0 success, 2 bad input or arguments (one ``stn-stab: error: ...`` line on stderr), 1 an unexpected
internal error (one line; ``--debug`` shows the traceback), 130 interrupted (Ctrl-C), 143 / 129
stopped by SIGTERM / SIGHUP (its temporary files deleted, as for Ctrl-C).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from typing import TYPE_CHECKING, List, Optional

from stn_stab.cli._command import (
    one_line,
    run_reporting_errors,
)
from stn_stab.io import VideoError

if TYPE_CHECKING:
    from tqdm import tqdm

    from stn_stab.motion.estimator import MotionEstimator
    from stn_stab.selection.sweep import VideoSweep

# the selection code (torch) is imported where it runs: `select-filter --help` loads none of it. Its constants
# for the parser, kept equal to stn_stab.selection's by a test:
#: stn_stab.selection.candidates.SELECTION_SYSTEMS
SELECTION_SYSTEMS = ("translation-filter", "homography-filter")
#: stn_stab.selection.auto_select.DEFAULT_ALPHA
DEFAULT_ALPHA = 0.01
#: stn_stab.selection.sweep.SSIM_MODES
SSIM_MODES = ("picks", "all", "none")

DEFAULT_OUT = "select_filter_report"
MOTIONS = ("estimated", "true")


class SelectFilterError(Exception):
    """A user-facing error: printed as one line, exit code 2."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataset", required=True, help="dataset folder (manifest.json, 00000/GT.mp4, ...)")
    parser.add_argument("--out", default=DEFAULT_OUT,
                        help=f"report folder for results.json, report.md, wins.png (./{DEFAULT_OUT})")
    parser.add_argument("--systems", default=",".join(SELECTION_SYSTEMS),
                        help=f"comma-separated filter systems ({','.join(SELECTION_SYSTEMS)})")
    parser.add_argument("--alpha", type=float, default=DEFAULT_ALPHA,
                        help=f"alpha of Stab = Df(x) + Df(y) + alpha / En_low ({DEFAULT_ALPHA:g})")
    parser.add_argument("--top-k", type=int, default=3, help="best filter-levels per video in the chart (3)")
    parser.add_argument("--crop", type=float, default=0.1, help="border crop ratio of the stabilisers (0.1)")
    parser.add_argument("--motion", default="estimated",
                        help="'estimated' (the STN, as the thesis) or 'true' (params.csv; procedural videos)")
    parser.add_argument("--ssim", default="picks",
                        help="SSIM vs GT for 'picks' (the oracle, default and auto choices; the default), 'all' "
                             "(much slower: every candidate rendered) or 'none'")
    parser.add_argument("--max-videos", type=int, default=None, help="use only the first N videos")
    parser.add_argument("--max-frames", type=int, default=None, help="use only the first N frames of each video")
    parser.add_argument("--batch-size", type=int, default=16, help="frames per batch (16)")
    parser.add_argument("--refine", type=int, default=0, help="network refinement steps per pair (0, as stabilize)")
    parser.add_argument("--weights", default=None, help="localisation weights (default: the shipped ones)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar, no summary")
    parser.add_argument("--debug", action="store_true", help="show the Python traceback of internal errors")




def _systems(text: str) -> List[str]:
    systems = [s.strip() for s in text.split(",") if s.strip()]
    for system in systems:
        if system not in SELECTION_SYSTEMS:
            raise SelectFilterError(f"--systems: unknown system {system!r}; choose from {', '.join(SELECTION_SYSTEMS)}")
    if not systems:
        raise SelectFilterError("--systems: give at least one system")
    return list(dict.fromkeys(systems))


def _check_args(args: argparse.Namespace) -> List[str]:
    systems = _systems(args.systems)
    if not (math.isfinite(args.alpha) and args.alpha >= 0.0):
        raise SelectFilterError(f"--alpha must be a number >= 0, got {args.alpha}")
    if args.top_k < 1:
        raise SelectFilterError(f"--top-k must be >= 1, got {args.top_k}")
    if not 0.0 <= args.crop < 0.9:
        raise SelectFilterError(f"--crop must be in [0, 0.9), got {args.crop}")
    if args.motion not in MOTIONS:
        raise SelectFilterError(f"--motion must be one of {', '.join(MOTIONS)}, got {args.motion!r}")
    if args.ssim not in SSIM_MODES:
        raise SelectFilterError(f"--ssim must be one of {', '.join(SSIM_MODES)}, got {args.ssim!r}")
    for flag, value, low in (("--max-videos", args.max_videos, 1), ("--max-frames", args.max_frames, 3),
                             ("--batch-size", args.batch_size, 1)):
        if value is not None and value < low:
            raise SelectFilterError(f"{flag} must be >= {low}, got {value}")
    if args.refine < 0:
        raise SelectFilterError(f"--refine must be >= 0, got {args.refine}")
    if not os.path.isdir(args.dataset):
        raise SelectFilterError(f"--dataset {args.dataset}: no such folder")
    if os.path.exists(args.out) and not os.path.isdir(args.out):
        raise SelectFilterError(f"--out {args.out}: exists and is not a folder")
    parent = os.path.dirname(os.path.abspath(args.out))
    if not os.path.isdir(parent):
        raise SelectFilterError(f"--out {args.out}: folder {parent} does not exist")
    return systems


def _load_estimator(args: argparse.Namespace) -> MotionEstimator:
    from stn_stab.motion.estimator import MotionEstimator

    try:
        return MotionEstimator.pretrained(refine_iterations=args.refine, weights=args.weights)
    except (FileNotFoundError, ValueError) as err:
        raise SelectFilterError(f"--weights: {one_line(err)}") from None
    except Exception as err:  # unpickling errors, another architecture
        raise SelectFilterError(f"cannot load the weights: not a stn_stab localisation checkpoint "
                                f"({type(err).__name__})") from None


def _video_sweep(video, args: argparse.Namespace, systems: List[str], estimator: MotionEstimator,
                 bar: tqdm) -> VideoSweep:
    from stn_stab.data.dataset import read_params
    from stn_stab.selection.candidates import table_7_1_candidates
    from stn_stab.selection.sweep import sweep_video

    prev_homo_cur = None
    if args.motion == "true":
        prev_homo_cur = read_params(video).prev_homo_cur
        if prev_homo_cur is None:
            raise SelectFilterError(f"video {video.id}: its true motion is unknown (params.csv); use --motion "
                                    "estimated")
    return sweep_video(video.unstable_path, video.ground_truth_path, estimator, systems, table_7_1_candidates(),
                       args.crop, video.fps, args.max_frames, args.batch_size, prev_homo_cur, args.ssim, args.alpha,
                       on_candidate=bar.update)


def select_filter(args: argparse.Namespace) -> dict:
    """Run the selection described by the namespace of :func:`add_arguments`; returns the summary dict.

    Raises:
        SelectFilterError, VideoError, OSError, ValueError: bad arguments or dataset; nothing is written then.
    """
    systems = _check_args(args)
    from tqdm import tqdm

    from stn_stab.data.dataset import load_dataset
    from stn_stab.selection.candidates import table_7_1_candidates
    from stn_stab.selection.report import summarize_dataset, summarize_video, write_report

    videos = load_dataset(args.dataset)
    if not videos:
        raise SelectFilterError(f"--dataset {args.dataset}: the dataset has no videos")
    if args.max_videos is not None:
        videos = videos[:args.max_videos]
    estimator = _load_estimator(args).eval()
    summaries = []
    total = len(videos) * len(systems) * len(table_7_1_candidates())
    with tqdm(total=total, desc="select-filter", unit="run", disable=args.quiet, leave=False, file=sys.stderr,
              dynamic_ncols=True) as bar:
        for video in videos:
            sweep = _video_sweep(video, args, systems, estimator, bar)
            summaries.append(summarize_video(video.id, video.category, sweep, args.alpha, args.top_k, args.crop))
    settings = {"dataset": os.path.abspath(args.dataset), "motion": args.motion, "crop_ratio": args.crop,
                "max_frames": args.max_frames, "refine": args.refine, "weights": args.weights}
    summary = summarize_dataset(summaries, systems, args.alpha, args.top_k, settings)
    summary["paths"] = write_report(args.out, summary)
    return summary


def run(args: argparse.Namespace) -> int:
    """Run with parsed arguments; every error is one ``stn-stab: ...`` line on stderr. Returns the exit code."""
    summary, code = run_reporting_errors(lambda: select_filter(args),
                                         (VideoError, SelectFilterError, OSError, ValueError), args.debug,
                                         "interrupted; no report written")
    if summary is None:
        return code
    if not args.quiet:
        for system in summary["systems"]:
            comp = summary["comparison"][system]["auto_vs_default"]
            best = summary["wins"][system]["best"]["by_level"]
            top = next(iter(best), "none")
            print(f"{system}: most wins {top} ({best.get(top, 0)} of {summary['num_videos']}); auto vs default: "
                  f"{comp['beats']} better, {comp['ties']} tied, {comp['loses']} worse")
        print(f"report: {summary['paths']['markdown']}")
    return code


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="stn-stab select-filter", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
