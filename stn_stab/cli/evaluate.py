"""``python -m stn_stab evaluate --dataset DIR --out REPORT_DIR``: every system on every clip of a dataset, scored.

Runs the reference rows (the unstabilised input and the oracle that undoes the true shake), our systems
(``--methods``) and, when the available ffmpeg has them, vid.stab (two passes) and deshake with their
defaults, on each clip of a dataset made by ``make-dataset``; writes ``results.json``, ``report.md`` (mean ±
std per metric per method) and ``charts/*.png`` into REPORT_DIR. See docs/evaluate.md.

Exit codes: 0 success, 2 bad input or arguments (one ``stn-stab: error: ...`` line on stderr), 1 an
unexpected internal error (one line too; ``--debug`` shows the traceback), 130 interrupted (Ctrl-C), 143 / 129
stopped by SIGTERM / SIGHUP (its temporary files deleted, as for Ctrl-C).
"""

import argparse
import shlex
import sys
import warnings
from typing import List, Optional

from stn_stab.catalogue import DEFAULT_METHOD
from stn_stab.cli._command import (
    EXIT_OK,
    run_reporting_errors,
)
from stn_stab.io import VideoError

#: stn_stab.evaluation.runner.DEFAULT_METHODS, for the parser without importing the evaluation (torch); a test
#: keeps the two equal
DEFAULT_METHODS = tuple(dict.fromkeys([DEFAULT_METHOD, "homography-filter", "translation-filter",
                                       "similarity-filter", "translation-ewma", "homography-ma"]))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataset", required=True, help="dataset folder (with manifest.json), from make-dataset")
    parser.add_argument("--out", required=True,
                        help="report folder, created if needed; its results.json, report.md, charts/ are replaced")
    parser.add_argument("--methods", nargs="+", default=list(DEFAULT_METHODS), metavar="METHOD",
                        help=f"our systems to run, or 'all' (default: {' '.join(DEFAULT_METHODS)})")
    parser.add_argument("--peers", dest="peers", action="store_true", default=True,
                        help="also run ffmpeg's vid.stab and deshake when available (default)")
    parser.add_argument("--no-peers", dest="peers", action="store_false", help="do not run the ffmpeg peers")
    parser.add_argument("--max-videos", type=int, default=None, help="evaluate only the first N clips")
    parser.add_argument("--threads", type=int, default=1,
                        help="threads of every system and of the metrics (1: comparable timings)")
    parser.add_argument("--jobs", type=int, default=1,
                        help="worker processes scoring clips and methods in parallel (1; >1: timings not comparable)")
    parser.add_argument("--in-process", action="store_true",
                        help="run our systems inside this process: faster, but timings exclude start-up, no RSS")
    parser.add_argument("--keep-videos", action="store_true", help="keep every output under REPORT_DIR/videos/")
    parser.add_argument("--detector", default="auto", choices=["auto", "sift", "orb"],
                        help="feature detector of the homography-based metrics (auto: SIFT when available)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar, no summary line")
    parser.add_argument("--debug", action="store_true", help="show the Python traceback of internal errors")


def command_line(args: argparse.Namespace) -> str:
    """The canonical command reproducing ``args`` (every option spelled out, the paths as given)."""
    parts = ["python", "-m", "stn_stab", "evaluate", "--dataset", args.dataset, "--out", args.out,
             "--methods", *args.methods, "--peers" if args.peers else "--no-peers", "--threads", str(args.threads),
             "--jobs", str(args.jobs), "--detector", args.detector]
    if args.max_videos is not None:
        parts += ["--max-videos", str(args.max_videos)]
    parts += [flag for flag, on in (("--in-process", args.in_process), ("--keep-videos", args.keep_videos)) if on]
    return shlex.join(parts)




def run(args: argparse.Namespace) -> int:
    """Run with parsed arguments; every error is one ``stn-stab: ...`` line on stderr.

    Returns:
        The exit code: 0, 2 (bad input or arguments), 1 (internal error), 130 (interrupted) or 128 + the number
        of the stop signal (SIGTERM: 143).
    """
    def evaluate() -> dict:
        from stn_stab.evaluation.runner import EvaluationSettings, evaluate_dataset, resolve_methods

        settings = EvaluationSettings(
            dataset=args.dataset, out=args.out, methods=resolve_methods(list(args.methods)), peers=args.peers,
            max_videos=args.max_videos, threads=args.threads, in_process=args.in_process,
            keep_videos=args.keep_videos, quiet=args.quiet, detector=args.detector, command=command_line(args),
            jobs=args.jobs)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # library chatter (torch, kornia) is not the user's concern
            return evaluate_dataset(settings)

    results, code = run_reporting_errors(evaluate, (VideoError, OSError, ValueError), args.debug,
                                         "interrupted; the report was not written")
    if results is None:
        return code
    if not args.quiet:
        num_runs = sum(len(v["methods"]) for v in results["videos"])
        failed = sum(r["status"] == "failed" for v in results["videos"] for r in v["methods"].values())
        print(f"{args.out}: {len(results['videos'])} clip(s) x {len(results['methods'])} method(s) in "
              f"{results['elapsed_s']:.0f} s{f', {failed} of {num_runs} runs failed' if failed else ''}; "
              "see report.md")
    return EXIT_OK


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="stn-stab evaluate", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
