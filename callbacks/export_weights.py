"""Callback: export the trained localisation network to the package's weights format."""

from __future__ import annotations

from typing import Dict

import lightning as L

from stn_stab.motion.checkpoint import save_localization


class ExportWeights(L.Callback):
    """At the end of training (and after each validation), save ``pl_module.net`` with its config and the
    last validation metrics, in the format :func:`stn_stab.motion.checkpoint.load_localization` reads.

    Args:
        path: output file, e.g. ``stn_stab/motion/weights/stn_default.pt``.
        every_validation: also export after each validation (so an interrupted run leaves weights).
    """

    def __init__(self, path: str = "runs/stn.pt", every_validation: bool = True) -> None:
        super().__init__()
        self.path = path
        self.every_validation = every_validation

    def _export(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.global_rank != 0 or trainer.sanity_checking:
            return
        net = pl_module.net
        config = {"parameterization": net.parameterization, "output_scale": net.output_scale,
                  "widths": [m[0].out_channels for m in net.features[::2]],
                  "hidden": net.head[1].out_features}
        metrics: Dict[str, float] = {k: float(v) for k, v in trainer.callback_metrics.items() if v.numel() == 1}
        metrics["global_step"] = float(trainer.global_step)
        save_localization(net, self.path, config, metrics)

    def on_validation_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self.every_validation:
            self._export(trainer, pl_module)

    def on_train_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._export(trainer, pl_module)
