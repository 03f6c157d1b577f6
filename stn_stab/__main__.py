"""``python -m stn_stab <command>`` / ``stn-stab <command>``."""

import argparse
import sys
from typing import List, Optional

from stn_stab import __version__


def main(argv: Optional[List[str]] = None) -> int:
    from stn_stab.cli import demo, export, stabilize

    parser = argparse.ArgumentParser(prog="stn-stab", description="Video stabilisation with a Spatial "
                                     "Transformer Network (PyTorch + Kornia).")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    stabilize.add_arguments(sub.add_parser("stabilize", help="stabilise a video file"))
    export.add_arguments(sub.add_parser("export", help="write a TorchScript stabiliser"))
    demo.add_arguments(sub.add_parser("demo", help="make a shaky demo clip with known motion and stabilise it"))
    args = parser.parse_args(argv)
    if args.command == "stabilize":
        return stabilize.run(args)
    if args.command == "export":
        return export.run(args)
    return demo.run(args)


if __name__ == "__main__":
    sys.exit(main())
