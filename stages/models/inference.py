"""Inference: frames -> predicted class maps at the frames' size, and the measured speed."""

from __future__ import annotations

import time
from collections.abc import Callable
from contextlib import nullcontext

import numpy as np
import torch

from stages.core.labels import from_compact, to_compact
from stages.models.base import InpaintModel
from stages.models.data import pool_classes, work_size


def predict_maps(
    model: InpaintModel, lidar_ids: np.ndarray, work_px: int, device: torch.device, *, bf16: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """(N, H, W) KITTI-360 id scans -> (N, H, W) predicted ids and road probabilities (float16).

    The scans are pooled to the model's ``work_px`` (0: none, the network sees the frames'
    size); its class scores are upsampled bilinearly back to the frames' size before the argmax
    and the softmax (:meth:`InpaintModel.predict`).
    """
    factor = lidar_ids.shape[-1] // work_size(work_px, lidar_ids.shape[-1])
    x = torch.from_numpy(pool_classes(to_compact(lidar_ids), factor)).long().to(device)
    ctx = torch.autocast(device.type, dtype=torch.bfloat16) if bf16 else nullcontext()
    with torch.no_grad(), ctx:
        cls, road = model.predict(x, upsample=factor)
    pred = from_compact(cls.cpu().numpy().astype(np.uint8))
    road_p = road.float().cpu().numpy().astype(np.float16)
    return pred, road_p


def measure_fps(model: InpaintModel, sample: np.ndarray, work_px: int, device: torch.device, *, bf16: bool = False,
                warmup: int = 3, runs: int = 20) -> float:  # fmt: skip
    """Frames per second at batch 1, warm-up excluded (median of ``runs`` single-frame calls)."""
    times = []
    for k in range(warmup + runs):
        frame = sample[k % len(sample)][None]
        if device.type == "cuda":
            torch.cuda.synchronize()
        t = time.perf_counter()
        predict_maps(model, frame, work_px, device, bf16=bf16)
        if device.type == "cuda":
            torch.cuda.synchronize()
        if k >= warmup:
            times.append(time.perf_counter() - t)
    return 1.0 / float(np.median(times))


def inpaint_all(
    model: InpaintModel, read: Callable[[int, int], np.ndarray], n: int, work_px: int, device: torch.device, *,
    bf16: bool = False, batch: int = 8, progress: Callable[[int, int], None] | None = None,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Predict every frame (``read(start, stop)`` returns lidar ids), in batches."""
    preds, roads = [], []
    for i in range(0, n, batch):
        p, r = predict_maps(model, read(i, min(i + batch, n)), work_px, device, bf16=bf16)
        preds.append(p)
        roads.append(r)
        if progress is not None:
            progress(min(i + batch, n), n)
    return np.concatenate(preds), np.concatenate(roads)
