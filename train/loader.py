"""Training batches: a torch Dataset over an ImageSet, reproducible per (seed, epoch, index)."""

from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from train.augment import AugmentConfig, training_sample
from train.dataset import ImageSet


class TrainSamples(Dataset):
    """Augmented training samples; call set_epoch() before each epoch so every epoch sees new augmentations."""

    def __init__(self, data: ImageSet, shape_hw: tuple[int, int], cfg: AugmentConfig, seed: int):
        self.data, self.shape_hw, self.cfg, self.seed = data, tuple(shape_hw), cfg, seed
        self.epoch = 0
        self.mosaic: bool | None = None  # None = random per cfg.mosaic; False after close_mosaic

    def set_epoch(self, epoch: int, mosaic: bool | None = None) -> None:
        self.epoch, self.mosaic = epoch, mosaic

    def __len__(self) -> int:
        return len(self.data)

    def __getitem__(self, index: int):
        rng = np.random.default_rng([self.seed, self.epoch, index])
        img, labels = training_sample(self.data, index, self.shape_hw, self.cfg, rng, mosaic=self.mosaic)
        chw = torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1)[::-1]))  # BGR HWC -> RGB CHW
        return chw, torch.from_numpy(labels)


def collate(batch):
    """Stack images (B, 3, H, W) uint8 and join labels into (T, 6) `image cls cx cy w h`."""
    imgs, labels = zip(*batch)
    rows = [torch.cat((torch.full((len(lab), 1), float(i)), lab), 1) for i, lab in enumerate(labels)]
    return torch.stack(imgs, 0), torch.cat(rows, 0) if rows else torch.zeros((0, 6))


def make_loader(samples: Dataset, batch: int, shuffle_seed: int, workers: int) -> DataLoader:
    """A shuffling DataLoader whose order depends only on shuffle_seed."""
    generator = torch.Generator()
    generator.manual_seed(shuffle_seed)
    return DataLoader(samples, batch_size=batch, shuffle=True, num_workers=workers,
                      collate_fn=collate, generator=generator, drop_last=False,
                      persistent_workers=workers > 0)
