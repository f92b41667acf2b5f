"""Training data from ``occplan.frames`` files: (scan, aggregated map) pairs as compact class maps."""

from __future__ import annotations

from pathlib import Path

import numba
import numpy as np
import torch
from torch.utils.data import Dataset

from stages.core.errors import InputError
from stages.core.geometry import BevGeometry
from stages.core.labels import to_compact
from stages.core.splits import split_rows
from stages.io.artifacts import geometry_of
from stages.io.frames import open_frames


@numba.njit(cache=True, parallel=True)
def _pool(compact, factor, n_classes):  # noqa: ANN001, ANN202
    n, h, w = compact.shape
    out = np.zeros((n, h // factor, w // factor), np.uint8)
    for i in numba.prange(n):
        counts = np.zeros(n_classes, np.int32)
        for r in range(h // factor):
            for c in range(w // factor):
                counts[:] = 0
                for dr in range(factor):
                    for dc in range(factor):
                        counts[compact[i, r * factor + dr, c * factor + dc]] += 1
                best, best_n = 0, 0
                for k in range(1, n_classes):  # ties go to the lower class id, as argmax does
                    if counts[k] > best_n:
                        best, best_n = k, counts[k]
                out[i, r, c] = best
    return out


def work_size(work_px: int, frames_px: int) -> int:
    """The side a network sees for frames of ``frames_px``: ``work_px``, 0 meaning the frames' own."""
    return frames_px if work_px == 0 else work_px


def pool_classes(compact: np.ndarray, factor: int) -> np.ndarray:
    """Downsample (..., H, W) compact maps by ``factor``: each block takes its most frequent
    known class, unknown only when the block has no known pixel (a scan's few points survive)."""
    if factor == 1:
        return compact
    *lead, h, w = compact.shape
    flat = np.ascontiguousarray(compact.reshape(-1, h, w), dtype=np.uint8)
    n_classes = int(flat.max(initial=0)) + 1
    return _pool(flat, factor, max(n_classes, 2)).reshape(*lead, h // factor, w // factor)


def expand_classes(compact: np.ndarray, factor: int) -> np.ndarray:
    """Nearest upsampling of (..., h, w) class maps by ``factor``."""
    if factor == 1:
        return compact
    return np.repeat(np.repeat(compact, factor, axis=-2), factor, axis=-1)


#: Pairs already loaded in this process: (file hashes, split, work_px) -> arrays. Reproduce
#: trains every model on the same frames, and pooling 18,000 frames takes a while.
_LOADED: dict[tuple[tuple[str, ...], str, int], tuple[np.ndarray, np.ndarray, BevGeometry]] = {}


def load_pairs(files: list[Path], split: str, work_px: int) -> tuple[np.ndarray, np.ndarray, BevGeometry]:
    """All frames of ``split`` from the files: x (N, px, px) scans, y maps, uint8 compact, with
    px = ``work_px`` (the frames' own size when 0).

    Memoised per process by the files' content hashes (the arrays are not copied: treat them
    as read-only).
    """
    from stages.io.artifacts import sha256_file

    key = (tuple(sha256_file(p) for p in files), split, work_px)
    if key not in _LOADED:
        _LOADED[key] = _load_pairs(files, split, work_px)
    return _LOADED[key]


def _load_pairs(files: list[Path], split: str, work_px: int) -> tuple[np.ndarray, np.ndarray, BevGeometry]:
    xs, ys, geom = [], [], None
    for path in files:
        with open_frames(path) as f:
            g = geometry_of(f)
            if geom is None:
                geom = g
            elif g != geom:
                raise InputError(path, f"has BEV geometry {g}, the other frames files have {geom}")
            px = work_size(work_px, g.size_px)
            if g.size_px % px:
                raise InputError(path, f"frames of {g.size_px} px cannot be pooled to {px} px")
            rows = split_rows(f["split"][...], split)
            if len(rows) == 0:
                continue
            factor = g.size_px // px
            for k in range(0, len(rows), 256):
                chunk = np.sort(rows)[k : k + 256]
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
