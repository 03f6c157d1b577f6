"""``python -m stn_stab <command>`` / ``stn-stab <command>``."""

import argparse
import atexit
import importlib
import os
import sys
from typing import List, Optional

from stn_stab import __version__
from stn_stab.cli.process import tune_command_line_process

# command -> (module in stn_stab.cli with add_arguments(parser) and run(args) -> int, help)
COMMANDS = {
    "stabilize": ("stabilize", "stabilise a video file"),
    "export": ("export", "write a TorchScript (.pt) or torch.export (.pt2) stabiliser"),
    "demo": ("demo", "make a shaky demo clip with known motion and stabilise it"),
    "make-dataset": ("make_dataset", "make shaky videos with known motion from stable ones (Algorithm 1)"),
    "evaluate": ("evaluate", "run stabilisers on a dataset and report the metrics (Ch. 3.4)"),
    "select-filter": ("select_filter", "sweep Table 7.1's filters and levels, rank them with Stab (Ch. 7.2)"),
    "batch": ("batch", "stabilise many video files on Lightning's distributed predict loop (DDP, torchrun, SLURM)"),
}


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="stn-stab", description="Video stabilisation with a Spatial "
                                     "Transformer Network (PyTorch + Kornia).")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    argv = sys.argv[1:] if argv is None else list(argv)
    # only the chosen command's module is imported and its arguments added: `stn-stab --help`, `--version` or a
    # usage error list the commands from this table alone, and a command's module builds its parser without
    # torch (each imports its work where it runs it)
    chosen = argv[0] if argv and argv[0] in COMMANDS else None
    module = None
    for command, (module_name, help_text) in COMMANDS.items():
        command_parser = sub.add_parser(command, help=help_text)
        if command == chosen:
            module = importlib.import_module(f"stn_stab.cli.{module_name}")
            module.add_arguments(command_parser)
    args = parser.parse_args(argv)
    if module is None:  # parse_args exits first: without a known command, argparse reports the usage error
        parser.error(f"unknown command {args.command!r}")
    return module.run(args)


def console_main() -> None:
    """The process entry of ``stn-stab`` and ``python -m stn_stab``: the process's settings
    (:func:`stn_stab.cli.process.tune_command_line_process`), :func:`main`, then a quick exit.

    By the time :func:`main` returns, every output is closed and renamed. Tearing the interpreter down after
    that (torch's modules and libraries) is a noticeable part of a short run's wall time, so the process
    runs the ``atexit`` callbacks, flushes stdout and stderr, and ends with ``os._exit``. Usage errors
    (``SystemExit`` from argparse) exit the ordinary way.
    """
    tune_command_line_process()
    code = main()
    atexit._run_exitfuncs()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    console_main()
