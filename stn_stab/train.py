"""``python -m stn_stab.train fit|validate|test --config configs/fit.yaml``: train the localisation network.

LightningCLI with its subcommands: ``fit`` (resume with ``--ckpt_path runs/fit/alignment/version_0/checkpoints/
last.ckpt``), ``validate`` and ``test`` (``--ckpt_path`` a checkpoint to evaluate). ``--help`` after a
subcommand lists every option; ``python -m stn_stab.fit --config ...`` is the same as ``fit`` without the
subcommand.
"""

from __future__ import annotations

from typing import List, Optional

from lightning.pytorch.cli import LightningCLI

from lightning_modules.alignment import AlignmentModule
from lightning_modules.datamodules import AlignmentDataModule


def main(args: Optional[List[str]] = None) -> LightningCLI:
    """Parse ``args`` (default: ``sys.argv``) and run the subcommand. Returns the CLI (its ``trainer``, ``model``)."""
    return LightningCLI(AlignmentModule, AlignmentDataModule, args=args, save_config_kwargs={"overwrite": True},
                        subclass_mode_model=False)


if __name__ == "__main__":
    main()
