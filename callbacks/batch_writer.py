"""Callback: record each stabilised file of ``stn-stab batch`` in the manifest, and merge the ranks' rows."""

from __future__ import annotations

from typing import Any, Dict, List, Optional, Sequence

import lightning as L
from lightning.pytorch.callbacks import BasePredictionWriter

from lightning_modules.batch_stabilize import append_row, consolidate, manifest_path, part_path


class ManifestWriter(BasePredictionWriter):
    """Write each predict step's row (one file: status, frames, time, crop, warnings, error) to this rank's part
    file as soon as the file is done; at the end of the run, rank 0 merges every rank's part into the manifest.

    The videos themselves are written by the stabiliser inside the predict step, atomically (a temporary file
    renamed over the output once complete), so a killed run leaves either the whole output or none: holding a
    whole video to hand it over here would cost its memory. See :mod:`lightning_modules.batch_stabilize` for the
    manifest's format and the resume rules.

    Args:
        manifest: the manifest file; ``None``: the data module's (``trainer.datamodule.manifest``).
    """

    def __init__(self, manifest: Optional[str] = None) -> None:
        super().__init__(write_interval="batch")
        self.manifest = manifest
        self.rows: List[Dict[str, Any]] = []  # this rank's rows of this run
        self.merged: Optional[List[Dict[str, Any]]] = None  # rank 0, after the run: the whole manifest

    def _manifest(self, trainer: L.Trainer) -> str:
        if self.manifest is not None:
            return manifest_path("", self.manifest)
        datamodule = getattr(trainer, "datamodule", None)
        if datamodule is None or not hasattr(datamodule, "manifest"):
            raise ValueError("ManifestWriter needs a manifest path, or a data module with a `manifest`")
        return datamodule.manifest

    def write_on_batch_end(self, trainer: L.Trainer, pl_module: L.LightningModule, prediction: Any,
                           batch_indices: Optional[Sequence[int]], batch: Any, batch_idx: int,
                           dataloader_idx: int) -> None:
        if prediction is None:  # a placeholder, or an item this rank has done already
            return
        append_row(part_path(self._manifest(trainer), trainer.global_rank), prediction)
        self.rows.append(prediction)

    def on_predict_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        trainer.strategy.barrier("stn_stab-batch-manifest")  # every rank has appended its last row
        if trainer.global_rank == 0:
            self.merged = consolidate(self._manifest(trainer))
        trainer.strategy.barrier("stn_stab-batch-merged")
