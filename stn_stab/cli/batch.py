"""``stn-stab batch INPUTS... -o OUT_DIR``: stabilise many video files on Lightning's distributed predict loop.

The options map onto the configuration of ``python -m stn_stab.batch`` (:mod:`stn_stab.batch`, LightningCLI):
``--devices 2`` runs two processes on this machine (DDP: gloo on the CPU, nccl on GPUs); across machines launch it
with torchrun or SLURM (docs/batch.md). A manifest (``OUT_DIR/manifest.jsonl``) records every file; a re-run
skips the files it says are done, and a failed file never stops the others.

Exit codes: 0 every file done, 2 a file failed or bad arguments (one ``stn-stab: error: ...`` line), 1 an internal
error, 130 interrupted.
"""

import argparse
import json
import os
import sys
from typing import Any, Dict, List, Optional

from stn_stab.catalogue import FILTERS, METHODS
from stn_stab.cli._command import run_reporting_errors

#: ``stn-stab batch`` option -> the module's init argument (``model.*``); None values keep the config's
MODEL_OPTIONS = {"method": "method", "filter_name": "filter_name", "level": "level", "crop": "crop", "crf": "crf",
                 "batch_size": "frame_batch_size", "device": "device", "torch_threads": "torch_threads"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("inputs", nargs="+", help="input video files, or folders (read recursively)")
    parser.add_argument("-o", "--output-dir", required=True,
                        help="output folder; a folder's files keep their relative paths, names are kept")
    parser.add_argument("--config", default=None,
                        help="a batch.yaml (python -m stn_stab.batch's) to start from; the options below override it")
    parser.add_argument("--method", default=None, choices=list(METHODS), help="stabilisation system (the "
                        "stabilize command's default)")
    parser.add_argument("--filter", dest="filter_name", default=None, choices=FILTERS + ["auto"],
                        help="path filter of the *-filter methods, or auto")
    parser.add_argument("--level", type=float, default=None, help="filter level (Table 7.1)")
    parser.add_argument("--crop", type=float, default=None, help="border crop ratio (0.1)")
    parser.add_argument("--crf", type=int, default=None, help="H.264 quality, 0-51 (18)")
    parser.add_argument("--batch-size", type=int, default=None, help="frames per render batch (8)")
    parser.add_argument("--device", default=None,
                        help="the stabiliser's torch device (default: each rank's own: cuda:LOCAL_RANK on GPUs)")
    parser.add_argument("--accelerator", default=None, choices=["auto", "cpu", "gpu", "cuda"],
                        help="Lightning's accelerator (cpu)")
    parser.add_argument("--devices", default=None,
                        help="processes per machine: a number, or auto (1); more than 1 runs DDP")
    parser.add_argument("--num-nodes", type=int, default=None, help="machines (under torchrun or SLURM) (1)")
    parser.add_argument("--strategy", default=None,
                        help="Lightning's strategy (default: ddp with several processes or nodes, else auto)")
    parser.add_argument("--torch-threads", type=int, default=None,
                        help="torch threads per process (default: cores / processes); outputs are byte-identical "
                             "across process counts only with one value for all")
    parser.add_argument("--manifest", default=None, help="the manifest file (OUT_DIR/manifest.jsonl)")
    parser.add_argument("--redo", action="store_true", help="stabilise every file again, even those done")
    parser.add_argument("--quiet", action="store_true", help="no progress bar, no summary table")
    parser.add_argument("--debug", action="store_true", help="show the Python traceback of internal errors")


def cli_args(args: argparse.Namespace) -> List[str]:
    """The LightningCLI arguments (``python -m stn_stab.batch``'s) of the parsed options."""
    argv: List[str] = ["--config", args.config] if args.config else []
    argv += ["--data.inputs", json.dumps([os.path.abspath(p) for p in args.inputs]),
             "--data.output_dir", os.path.abspath(args.output_dir)]
    if args.manifest is not None:
        argv += ["--data.manifest", os.path.abspath(args.manifest)]
    if args.redo:
        argv += ["--data.skip_done", "false"]
    for option, name in MODEL_OPTIONS.items():
        value = getattr(args, option)
        if value is not None:
            argv += [f"--model.{name}", str(value)]
    trainer: Dict[str, Any] = {"accelerator": args.accelerator or ("cpu" if not args.config else None),
                               "devices": args.devices, "num_nodes": args.num_nodes}
    several = (args.devices not in (None, "1", "auto")) or (args.num_nodes or 1) > 1
    trainer["strategy"] = args.strategy or ("ddp" if several else None)
    if args.quiet:
        trainer["enable_progress_bar"] = "false"
    for name, value in trainer.items():
        if value is not None:
            argv += [f"--trainer.{name}", str(value)]
    return argv


def summary_table(rows: List[Dict[str, Any]]) -> str:
    """One line per file: name, status, frames, seconds, output size, then its warnings or error."""
    lines = [f"{'file':<32} {'status':<7} {'frames':>6} {'time_s':>7} {'output':>10}  notes"]
    for row in rows:
        size = row.get("crop") or {}
        out = "x".join(str(v) for v in size.get("size_out", [])) or "-"
        notes = row.get("error") or "; ".join(row.get("warnings") or [])
        frames = row.get("frames") if row.get("frames") is not None else "-"
        seconds = f"{row['seconds']:.2f}" if isinstance(row.get("seconds"), (int, float)) else "-"
        lines.append(f"{os.path.basename(row['input']):<32} {row['status']:<7} {frames!s:>6} {seconds:>7} "
                     f"{out:>10}  {notes}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Run with parsed arguments. Returns the exit code (rank 0's says whether every file is done)."""
    def batch() -> Optional[int]:
        from stn_stab.batch import exit_code, main, writer_of  # torch and Lightning: not for --help

        if args.torch_threads is not None and args.torch_threads < 1:
            raise ValueError(f"--torch-threads must be >= 1, got {args.torch_threads}")
        cli = main(cli_args(args))
        merged = writer_of(cli).merged
        if merged is not None and not args.quiet:
            inputs = set(cli.datamodule.all_inputs)
            print(summary_table([row for row in merged if row["input"] in inputs]))
            print(f"{len(cli.datamodule.pending)} file(s) run, {cli.datamodule.num_skipped} done before "
                  f"(skipped); manifest: {cli.datamodule.manifest}")
        return exit_code(cli)

    code, error_code = run_reporting_errors(batch, (FileNotFoundError, ValueError), args.debug,
                                            "interrupted; the files done so far are in the manifest")
    return error_code if code is None else code


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="stn-stab batch", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
