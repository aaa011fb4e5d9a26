"""torch Dataset over a `DetectionDataset`: images cached in memory, augmentation seeded per (epoch, index)."""

from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import Dataset

from edgegrasp.datasets import DetectionDataset, load_image
from edgegrasp.datasets.dataset import DatasetError
from edgegrasp.model_zoo.augment import AugmentConfig, flips, hsv_jitter, mosaic, random_affine, resize_long_side
from edgegrasp.runtime.preprocess import letterbox_image


class TrainDataset(Dataset):
    """Yields (image float [3, S, S] RGB 0..1, targets float [M, 5] = class, x1, y1, x2, y2 px, index).

    Images are decoded once, resized so the long side is S, and kept in RAM
    (`cache=True`): on two cores, decoding every epoch costs as much as the
    forward pass. An image that fails to decode mid-run is counted in
    `self.failures` and replaced by an empty (background) sample.
    """

    def __init__(self, data: DetectionDataset, imgsz: int, augment: AugmentConfig, seed: int = 0, cache: bool = True):
        self.data = data
        self.imgsz = int(imgsz)
        self.augment = augment
        self.seed = int(seed)
        self.epoch = 0
        self.failures: list[str] = []
        self._cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.cache = cache

    def __len__(self) -> int:
        return len(self.data)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def _load(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s = self.data[i]
        if i in self._cache:
            img, boxes = self._cache[i]
        else:
            try:
                img = load_image(s.image, rgb=True)
            except DatasetError as e:
                self.failures.append(str(e))
                img = np.full((self.imgsz, self.imgsz, 3), 114, np.uint8)
                return img, np.zeros((0, 4), np.float32), np.zeros(0, np.int64)
            img, boxes = resize_long_side(img, s.boxes.astype(np.float32), self.imgsz)
            if self.cache:
                self._cache[i] = (img, boxes)
        return img, boxes.copy(), s.class_ids.copy()

    def rng_for(self, index: int) -> np.random.Generator:
        return np.random.default_rng([self.seed, self.epoch, index])

    def __getitem__(self, index: int):
        rng = self.rng_for(index)
        cfg = self.augment
        S = self.imgsz
        if rng.random() < cfg.mosaic:
            idx = [index] + list(rng.integers(0, len(self), 3))
            parts = [self._load(int(i)) for i in idx]
            img, boxes, cls = mosaic([p[0] for p in parts], [p[1] for p in parts], [p[2] for p in parts], S, rng)
            img, boxes, cls = random_affine(img, boxes, cls, S, cfg, rng, base_scale=1.0)
        else:
            img, boxes, cls = self._load(index)
            if cfg.degrees or cfg.translate or cfg.scale != (1.0, 1.0) or cfg.shear:
                img, boxes, cls = random_affine(img, boxes, cls, S, cfg, rng)
            else:  # plain letterbox, as the runtime does
                img, t = letterbox_image(img, S)
                boxes = t.to_input(boxes) if len(boxes) else boxes
        img = hsv_jitter(img, cfg, rng)
        img, boxes = flips(img, boxes, cfg, rng)
        tensor = torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1))).float().div_(255.0)
        targets = torch.from_numpy(np.concatenate([cls[:, None].astype(np.float32), boxes.astype(np.float32)], 1).reshape(-1, 5))
        return tensor, targets, index


def collate(batch):
    images = torch.stack([b[0] for b in batch])
    targets = [b[1] for b in batch]
    indices = [b[2] for b in batch]
    return images, targets, indices
