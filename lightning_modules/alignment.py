"""AlignmentModule: trains the STN's localisation network on random-warp pairs (thesis Ch. 4)."""

from __future__ import annotations

from typing import Any, Dict, Tuple

import lightning as L
import torch
import torch.nn.functional as F
from kornia.geometry.transform import warp_perspective
from torch import Tensor
from torchmetrics import MeanMetric, MeanSquaredError

from stn_stab.geometry import homography_to_params, image_corners, normalized_to_pixel, transform_points
from stn_stab.motion.checkpoint import CKPT_CONFIG_KEY, FORMAT, localization_config
from stn_stab.motion.localization import NET_HEIGHT, NET_WIDTH, LocalizationNet


def corner_error_px(pred_homo_norm: Tensor, true_homo_norm: Tensor) -> Tensor:
    """Mean distance ``(B,)`` in 160x120 pixels between where the two motions send the 4 image corners."""
    corners = image_corners(NET_HEIGHT, NET_WIDTH, pred_homo_norm.dtype, pred_homo_norm.device)
    corners = corners.expand(pred_homo_norm.shape[0], 4, 2)
    pred = transform_points(normalized_to_pixel(pred_homo_norm, NET_HEIGHT, NET_WIDTH), corners)
    true = transform_points(normalized_to_pixel(true_homo_norm, NET_HEIGHT, NET_WIDTH), corners)
    return (pred - true).norm(dim=-1).mean(dim=-1)


class AlignmentModule(L.LightningModule):
    """Train a :class:`LocalizationNet` with an L2 loss on its motion parameters (thesis Ch. 4.2).

    Logs the thesis's metrics (Ch. 4.3.2): MSE1 (ref vs warped input), MSE2 (aligned output vs ref),
    MSE3 (true vs estimated 8-parameter vectors, normalised coordinates), mean PR1^2 (the baseline
    for MSE3), plus the mean corner error in pixels at 160x120.

    Args:
        net: the localisation network to train (injected, so any architecture can be trained).
        lr: peak learning rate of the one-cycle schedule.
        weight_decay: AdamW weight decay.
    """

    def __init__(self, net: LocalizationNet, lr: float = 2e-3, weight_decay: float = 1e-4) -> None:
        super().__init__()
        self.save_hyperparameters(ignore=["net"])
        self.net = net
        self.val_mse1 = MeanSquaredError()
        self.val_mse2 = MeanSquaredError()
        self.val_mse3 = MeanSquaredError()
        self.val_pr1_sq = MeanMetric()
        self.val_corner = MeanMetric()
        self.train_corner = MeanMetric()
        self.test_corner = MeanMetric()
        self.test_mse3 = MeanSquaredError()

    def forward(self, ref: Tensor, cur: Tensor) -> Tensor:
        """``ref_homo_cur_norm`` ``(B, 3, 3)`` for image pairs ``(B, 3, H, W)``."""
        return self.net.to_homography(self.net(ref, cur))

    def _loss(self, batch: Tuple[Tensor, Tensor, Tensor]) -> Tuple[Tensor, Tensor, Tensor]:
        ref, cur, true_homo = batch
        raw = self.net(ref, cur)
        loss = F.mse_loss(raw, self.net.from_homography(true_homo))
        return loss, raw, true_homo

    def training_step(self, batch: Tuple[Tensor, Tensor, Tensor], batch_idx: int) -> Tensor:
        loss, raw, true_homo = self._loss(batch)
        with torch.no_grad():
            self.train_corner(corner_error_px(self.net.to_homography(raw.detach()), true_homo))
        self.log("train/loss", loss, prog_bar=True)
        self.log("train/corner_px", self.train_corner, prog_bar=True)
        return loss

    def validation_step(self, batch: Tuple[Tensor, Tensor, Tensor], batch_idx: int) -> None:
        ref, cur, true_homo = batch
        loss, raw, _ = self._loss(batch)
        pred_homo = self.net.to_homography(raw)
        aligned = warp_perspective(cur, normalized_to_pixel(pred_homo, NET_HEIGHT, NET_WIDTH),
                                   (NET_HEIGHT, NET_WIDTH), align_corners=True)
        pr1 = homography_to_params(true_homo)
        pr2 = homography_to_params(pred_homo)
        self.val_mse1(cur.flatten(1), ref.flatten(1))
        self.val_mse2(aligned.flatten(1), ref.flatten(1))
        self.val_mse3(pr2, pr1)
        self.val_pr1_sq((pr1 ** 2).mean(dim=1))
        self.val_corner(corner_error_px(pred_homo, true_homo))
        self.log("val/loss", loss)
        metrics: Dict[str, object] = {
            "val/mse1": self.val_mse1, "val/mse2": self.val_mse2, "val/mse3": self.val_mse3,
            "val/mean_pr1_sq": self.val_pr1_sq,
        }
        self.log_dict(metrics)
        self.log("val/corner_px", self.val_corner, prog_bar=True)

    def test_step(self, batch: Tuple[Tensor, Tensor, Tensor], batch_idx: int) -> None:
        loss, raw, true_homo = self._loss(batch)
        pred_homo = self.net.to_homography(raw)
        self.test_mse3(homography_to_params(pred_homo), homography_to_params(true_homo))
        self.test_corner(corner_error_px(pred_homo, true_homo))
        self.log("test/loss", loss)
        self.log_dict({"test/mse3": self.test_mse3, "test/corner_px": self.test_corner})

    def on_save_checkpoint(self, checkpoint: Dict[str, Any]) -> None:
        # the network is injected (not a hyper-parameter): record its layout so that
        # MotionEstimator.pretrained(weights="....ckpt") can rebuild it without the training config
        checkpoint[CKPT_CONFIG_KEY] = {"format": FORMAT, "config": localization_config(self.net)}

    def configure_optimizers(self):
        optimizer = torch.optim.AdamW(self.net.parameters(), lr=self.hparams.lr,
                                      weight_decay=self.hparams.weight_decay)
        total = int(self.trainer.estimated_stepping_batches)
        scheduler = torch.optim.lr_scheduler.OneCycleLR(optimizer, max_lr=self.hparams.lr,
                                                        total_steps=max(total, 1), pct_start=0.15)
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "step"}}
