"""LightningDataModule for random-warp pairs from procedural images or any image folder."""

from __future__ import annotations

import functools
from typing import Optional

import lightning as L
from torch.utils.data import DataLoader

from stn_stab.data.random_warp_pairs import ImageFolderSource, JitterRange, ProceduralSource, RandomWarpPairs


class AlignmentDataModule(L.LightningDataModule):
    """Random-warp training pairs (thesis Ch. 4.2).

    Args:
        image_dir: a folder of training images (e.g. COCO ``train2017``); ``None`` uses the built-in
            procedural generator, so that training needs no download.
        val_image_dir: a folder of validation images; ``None`` uses a procedural pool with another seed.
        num_procedural_images: size of the procedural image pool (generated once per process).
        procedural_height: height of procedural images (width is 4/3 of it).
        train_length: training pairs per epoch.
        val_length: validation pairs (fixed across epochs).
        jitter: the motion distribution.
        photometric: apply photometric augmentation (dark, low contrast, blur, noise) to training pairs.
        batch_size: pairs per batch.
        num_workers: data-loader worker processes.
        seed: base seed of the pools and the pairs.
    """

    def __init__(self, image_dir: Optional[str] = None, val_image_dir: Optional[str] = None,
                 num_procedural_images: int = 2000, procedural_height: int = 192,
                 train_length: int = 20000, val_length: int = 512, jitter: Optional[JitterRange] = None,
                 photometric: bool = True, batch_size: int = 64, num_workers: int = 1, seed: int = 0) -> None:
        super().__init__()
        self.save_hyperparameters()
        self.jitter = jitter if jitter is not None else JitterRange()
        self.train_set: Optional[RandomWarpPairs] = None
        self.val_set: Optional[RandomWarpPairs] = None

    def _procedural(self, num_images: int, seed: int) -> ProceduralSource:
        h = self.hparams.procedural_height
        return ProceduralSource(num_images, h, h * 4 // 3, seed=seed)

    def setup(self, stage: Optional[str] = None) -> None:
        hp = self.hparams
        photometric = None
        if hp.photometric:
            from stn_stab.data.procedural import photometric_augment

            # grey views: colour changes are irrelevant
            photometric = functools.partial(photometric_augment, p_color=0.0)
        if self.train_set is None:
            train_source = ImageFolderSource(hp.image_dir) if hp.image_dir else \
                self._procedural(hp.num_procedural_images, hp.seed)
            train_source[0]  # build a procedural pool once, before workers fork
            self.train_set = RandomWarpPairs(train_source, hp.train_length, self.jitter, photometric, grey=True,
                                             seed=hp.seed)
        if self.val_set is None:
            val_source = ImageFolderSource(hp.val_image_dir) if hp.val_image_dir else \
                self._procedural(max(hp.val_length // 4, 16), hp.seed + 1_000_003)
            self.val_set = RandomWarpPairs(val_source, hp.val_length, self.jitter, None, grey=True, seed=hp.seed + 7)

    def train_dataloader(self) -> DataLoader:
        self.train_set.set_epoch(self.trainer.current_epoch if self.trainer is not None else 0)
        return DataLoader(self.train_set, batch_size=self.hparams.batch_size, shuffle=False, drop_last=True,
                          num_workers=self.hparams.num_workers, persistent_workers=False)

    def val_dataloader(self) -> DataLoader:
        return DataLoader(self.val_set, batch_size=self.hparams.batch_size, num_workers=0)
