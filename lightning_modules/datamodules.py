"""LightningDataModule for random-warp pairs from procedural images or any image folder."""

from __future__ import annotations

import functools
from typing import Optional

import lightning as L
import torch
from torch import Tensor
from torch.utils.data import DataLoader
from tqdm import tqdm

from stn_stab.data.random_warp_pairs import ImageFolderSource, JitterRange, ProceduralSource, RandomWarpPairs


class ProgressProceduralSource(ProceduralSource):
    """:class:`ProceduralSource` that shows a progress bar while it makes its pool (2000 images take minutes on
    a CPU); the same images, drawn in the same order from the same generator.

    Args:
        progress: show the bar (on stderr; ``None``: only where stderr is a terminal, else a line every 10 %).
    """

    def __init__(self, num_images: int = 2000, height: int = 192, width: int = 256, seed: int = 0,
                 progress: Optional[bool] = True) -> None:
        super().__init__(num_images, height, width, seed)
        self.progress = progress

    def _build(self) -> Tensor:
        from stn_stab.data.procedural import random_image

        gen = torch.Generator().manual_seed(self.seed)
        pool = torch.empty(self.num_images, 3, self.height, self.width, dtype=torch.uint8)
        bar = tqdm(total=self.num_images, desc="procedural images", unit="img", disable=self.progress is False,
                   mininterval=1.0, miniters=max(1, self.num_images // 10))
        with bar:
            for i in range(self.num_images):
                image = random_image(self.height, self.width, gen, augment_prob=0.0)
                pool[i] = (image * 255).round().clamp(0, 255).to(torch.uint8)
                bar.update(1)
        return pool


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
        progress: a progress bar while the procedural pool is made (stderr, rank 0 only).

    The ``test`` stage uses the validation pairs.
    """

    def __init__(self, image_dir: Optional[str] = None, val_image_dir: Optional[str] = None,
                 num_procedural_images: int = 2000, procedural_height: int = 192,
                 train_length: int = 20000, val_length: int = 512, jitter: Optional[JitterRange] = None,
                 photometric: bool = True, batch_size: int = 64, num_workers: int = 1, seed: int = 0,
                 progress: bool = True) -> None:
        super().__init__()
        self.save_hyperparameters()
        self.jitter = jitter if jitter is not None else JitterRange()
        self.train_set: Optional[RandomWarpPairs] = None
        self.val_set: Optional[RandomWarpPairs] = None

    def _procedural(self, num_images: int, seed: int) -> ProceduralSource:
        h = self.hparams.procedural_height
        rank_zero = self.trainer is None or self.trainer.is_global_zero
        return ProgressProceduralSource(num_images, h, h * 4 // 3, seed=seed,
                                        progress=bool(self.hparams.progress) and rank_zero)

    def setup(self, stage: Optional[str] = None) -> None:
        hp = self.hparams
        photometric = None
        if hp.photometric:
            from stn_stab.data.procedural import photometric_augment

            # grey views: colour changes are irrelevant
            photometric = functools.partial(photometric_augment, p_color=0.0)
        if self.train_set is None and stage in (None, "fit"):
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

    def test_dataloader(self) -> DataLoader:
        return self.val_dataloader()
