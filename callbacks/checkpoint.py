"""Callback: Lightning's ModelCheckpoint, plus ``last.ckpt`` whenever training ends."""

from __future__ import annotations

import lightning as L
from lightning.pytorch.callbacks import ModelCheckpoint


class StepCheckpoint(ModelCheckpoint):
    """:class:`~lightning.pytorch.callbacks.ModelCheckpoint` (e.g. ``every_n_train_steps=500``) that also
    writes ``last.ckpt`` at the end of training when the last step has no checkpoint yet.

    ``ModelCheckpoint(save_last=True)`` alone writes ``last.ckpt`` only alongside its periodic checkpoints,
    or at the end when no periodic one was saved at all: a run stopped by ``max_steps`` or ``max_time``
    between two intervals would leave ``last.ckpt`` behind the final weights. Arguments as
    ``ModelCheckpoint``; ``save_last`` defaults to True.
    """

    def __init__(self, *args, save_last: bool = True, **kwargs) -> None:
        super().__init__(*args, save_last=save_last, **kwargs)

    def on_train_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        super().on_train_end(trainer, pl_module)
        if not self.save_last or trainer.fast_dev_run or trainer.sanity_checking:
            return
        if self._last_global_step_saved == trainer.global_step:  # already saved at this step
            return
        self._save_last_checkpoint(trainer, self._monitor_candidates(trainer))
