"""Callback: export the trained localisation network to the package's weights format."""

from __future__ import annotations

import os
from typing import Dict, Optional

import lightning as L

from stn_stab.motion.checkpoint import localization_config, save_localization

DEFAULT_NAME = "stn_default.pt"


class ExportWeights(L.Callback):
    """At the end of training (and after each validation), save ``pl_module.net`` with its config and the
    last validation metrics, in the format :func:`stn_stab.motion.checkpoint.load_localization` reads.

    Args:
        path: output file; default ``<trainer.log_dir>/stn_default.pt``, i.e. next to the logger's
            ``version_N`` metrics and checkpoints, so that each run keeps its own weights.
        every_validation: also export after each validation (so an interrupted run leaves weights).
        half: store the weights in float16 (the shipped format; half the size) or float32.
    """

    def __init__(self, path: Optional[str] = None, every_validation: bool = True, half: bool = True) -> None:
        super().__init__()
        self.path = path
        self.every_validation = every_validation
        self.half = half

    def output_path(self, trainer: L.Trainer) -> str:
        """Where the weights go for ``trainer``'s run."""
        if self.path is not None:
            return self.path
        return os.path.join(trainer.log_dir or trainer.default_root_dir, DEFAULT_NAME)

    def _export(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.global_rank != 0 or trainer.sanity_checking:
            return
        metrics: Dict[str, float] = {k: float(v) for k, v in trainer.callback_metrics.items() if v.numel() == 1}
        metrics["global_step"] = float(trainer.global_step)
        save_localization(pl_module.net, self.output_path(trainer), localization_config(pl_module.net), metrics,
                          half=self.half)

    def on_validation_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self.every_validation:
            self._export(trainer, pl_module)

    def on_train_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._export(trainer, pl_module)
