"""Callback: write an original / warped / aligned preview grid after each validation."""

from __future__ import annotations

import os
from typing import Optional

import lightning as L
import torch
from kornia.geometry.transform import warp_perspective
from torchvision.utils import make_grid, save_image

from stn_stab.geometry import normalized_to_pixel
from stn_stab.motion.localization import NET_HEIGHT, NET_WIDTH


class AlignmentPreview(L.Callback):
    """Save a grid of rows (ref, cur, cur aligned to ref, |aligned - ref|) from the first validation batch.

    Args:
        num_pairs: rows in the grid.
        dirpath: output folder; default ``<trainer.log_dir>/previews``.
    """

    def __init__(self, num_pairs: int = 6, dirpath: Optional[str] = None) -> None:
        super().__init__()
        self.num_pairs = num_pairs
        self.dirpath = dirpath

    def on_validation_batch_end(self, trainer: L.Trainer, pl_module: L.LightningModule, outputs, batch,
                                batch_idx: int, dataloader_idx: int = 0) -> None:
        if batch_idx != 0 or trainer.sanity_checking:
            return
        ref, cur, _ = (t[: self.num_pairs] for t in batch)
        with torch.no_grad():
            homo = normalized_to_pixel(pl_module(ref, cur), NET_HEIGHT, NET_WIDTH)
            aligned = warp_perspective(cur, homo, (NET_HEIGHT, NET_WIDTH), align_corners=True)
        rows = torch.stack([ref, cur, aligned, (aligned - ref).abs() * 3], dim=1).flatten(0, 1)
        grid = make_grid(rows.clamp(0, 1).cpu(), nrow=4, padding=2)
        folder = self.dirpath or os.path.join(trainer.log_dir or ".", "previews")
        os.makedirs(folder, exist_ok=True)
        save_image(grid, os.path.join(folder, f"step{trainer.global_step:07d}.png"))
