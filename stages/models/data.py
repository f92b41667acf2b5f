"""Training data from ``occplan.frames`` files: (scan, aggregated map) pairs as compact class maps."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from stages.errors import InputError
from stages.geometry import BevGeometry
from stages.io.artifacts import geometry_of
from stages.io.frames import open_frames
from stages.labels import to_compact
from stages.render.split import split_rows


def pool_classes(compact: np.ndarray, factor: int) -> np.ndarray:
    """Downsample (..., H, W) compact maps by ``factor``: each block takes its most frequent
    known class, unknown only when the block has no known pixel (a scan's few points survive)."""
    if factor == 1:
        return compact
    *lead, h, w = compact.shape
    blocks = compact.reshape(*lead, h // factor, factor, w // factor, factor)
    blocks = np.moveaxis(blocks, -3, -2).reshape(*lead, h // factor, w // factor, factor * factor)
    n = int(compact.max(initial=0)) + 1
    counts = (blocks[..., None] == np.arange(1, max(n, 2))).sum(axis=-2)  # (..., h', w', n-1)
    best = counts.argmax(axis=-1) + 1
    return np.where(counts.max(axis=-1) > 0, best, 0).astype(np.uint8)


def expand_classes(compact: np.ndarray, factor: int) -> np.ndarray:
    """Nearest upsampling of (..., h, w) class maps by ``factor``."""
    if factor == 1:
        return compact
    return np.repeat(np.repeat(compact, factor, axis=-2), factor, axis=-1)


def load_pairs(files: list[Path], split: str, work_px: int) -> tuple[np.ndarray, np.ndarray, BevGeometry]:
    """All frames of ``split`` from the files: x (N, work_px, work_px) scans, y maps, uint8 compact."""
    xs, ys, geom = [], [], None
    for path in files:
        with open_frames(path) as f:
            g = geometry_of(f)
            if geom is None:
                geom = g
            elif g != geom:
                raise InputError(path, f"has BEV geometry {g}, the other frames files have {geom}")
            if g.size_px % work_px:
                raise InputError(path, f"frames of {g.size_px} px cannot be pooled to {work_px} px")
            rows = split_rows(f["split"][...], split)
            if len(rows) == 0:
                continue
            factor = g.size_px // work_px
            for k in range(0, len(rows), 64):  # chunks: pooling builds a per-class count array
                chunk = np.sort(rows)[k : k + 64]
                xs.append(pool_classes(to_compact(f["lidar"][chunk]), factor))
                ys.append(pool_classes(to_compact(f["gt"][chunk]), factor))
    if geom is None or not xs:
        raise InputError(files[0], f"the frames files hold no {split} frames")
    return np.concatenate(xs), np.concatenate(ys), geom


class PairDataset(Dataset):
    def __init__(self, x: np.ndarray, y: np.ndarray) -> None:
        self.x, self.y = torch.from_numpy(x), torch.from_numpy(y)

    def __len__(self) -> int:
        return len(self.x)

    def __getitem__(self, i: int) -> tuple[torch.Tensor, torch.Tensor]:
        return self.x[i].long(), self.y[i].long()
