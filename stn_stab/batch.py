"""``python -m stn_stab.batch --config configs/batch.yaml``: stabilise many video files on Lightning's distributed
predict loop (LightningCLI), one process per device, across nodes with torchrun or SLURM (docs/batch.md).

``stn-stab batch INPUTS... -o OUT_DIR`` (:mod:`stn_stab.cli.batch`) builds the same configuration from its options.
"""

from __future__ import annotations

import warnings
from typing import Any, Dict, List, Optional, Union

from lightning.pytorch.cli import LightningCLI

from callbacks.batch_writer import ManifestWriter
from lightning_modules.batch_stabilize import FAILED, BatchStabilizeModule, VideoFilesDataModule

#: trainer settings of a batch run that differ from Lightning's defaults: no logger, checkpoints or model summary
#: (nothing is trained or logged; the manifest is the record)
TRAINER_DEFAULTS: Dict[str, Any] = {"logger": False, "enable_checkpointing": False, "enable_model_summary": False}


class BatchCLI(LightningCLI):
    """LightningCLI with the manifest writer always present (section ``writer``)."""

    def add_arguments_to_parser(self, parser) -> None:
        parser.add_lightning_class_args(ManifestWriter, "writer")


def make_cli(args: Optional[Union[List[str], Dict[str, Any]]] = None) -> BatchCLI:
    """Parse ``args`` (default: ``sys.argv``) into a trainer, module and data module; runs nothing."""
    with warnings.catch_warnings():
        # stn-stab batch passes its own arguments while sys.argv holds the command line's: meant, not a mistake
        warnings.filterwarnings("ignore", message="LightningCLI's args parameter is intended")
        return BatchCLI(BatchStabilizeModule, VideoFilesDataModule, run=False, args=args,
                        trainer_defaults=TRAINER_DEFAULTS, save_config_callback=None, seed_everything_default=0,
                        subclass_mode_model=False, subclass_mode_data=False)


def writer_of(cli: LightningCLI) -> ManifestWriter:
    """The run's :class:`ManifestWriter`."""
    return next(c for c in cli.trainer.callbacks if isinstance(c, ManifestWriter))


def main(args: Optional[Union[List[str], Dict[str, Any]]] = None) -> LightningCLI:
    """Parse ``args`` (default: ``sys.argv``), then stabilise every pending file. Returns the CLI; on rank 0 its
    writer's ``merged`` holds the whole manifest afterwards (:func:`writer_of`)."""
    cli = make_cli(args)
    cli.trainer.predict(cli.model, datamodule=cli.datamodule, return_predictions=False)
    return cli


def exit_code(cli: LightningCLI) -> int:
    """0 when every input of the run is done, 2 when any failed (rank 0; other ranks: 0)."""
    inputs = set(cli.datamodule.all_inputs)
    merged = writer_of(cli).merged or []
    return 2 if any(row.get("status") == FAILED and row["input"] in inputs for row in merged) else 0


if __name__ == "__main__":
    raise SystemExit(exit_code(main()))
