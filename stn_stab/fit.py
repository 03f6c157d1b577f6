"""``python -m stn_stab.fit --config configs/fit.yaml``: train the localisation network (LightningCLI)."""

from __future__ import annotations

from typing import List, Optional

from lightning.pytorch.cli import LightningCLI

from lightning_modules.alignment import AlignmentModule
from lightning_modules.datamodules import AlignmentDataModule


def main(args: Optional[List[str]] = None) -> LightningCLI:
    """Parse ``args`` (default: ``sys.argv``), then fit. Returns the CLI (its ``trainer``, ``model``...)."""
    cli = LightningCLI(AlignmentModule, AlignmentDataModule, run=False, args=args,
                       save_config_kwargs={"overwrite": True}, subclass_mode_model=False)
    cli.trainer.fit(cli.model, datamodule=cli.datamodule)
    return cli


if __name__ == "__main__":
    main()
