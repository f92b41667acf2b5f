"""Inpainting quality on the test split: road IoU and mIoU on the pixels the scan did not see.

Usage: python bench/inpaint_quality.py --model models/ours.h5 --frames data/frames_seq00.h5 [...]

Compares the model with the raw scan (OL), whose prediction on its own unknown pixels is
"unknown" (so its IoU there is 0 by construction), and also reports both on all known-GT
pixels, where OL's observed pixels count.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from stages.core.labels import to_compact
from stages.core.map_quality import unseen_iou
from stages.io.frames import open_frames
from stages.models.common import N_KNOWN
from stages.models.inference import predict_maps
from stages.pipelines.models import load_trained


def _iou_all(pred: np.ndarray, y: np.ndarray) -> float:
    sel = y > 0
    p, t = pred[sel], y[sel]
    union = np.sum((p == 1) | (t == 1))
    return float(np.sum((p == 1) & (t == 1)) / union) if union else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", type=Path, required=True)
    ap.add_argument("--frames", type=Path, nargs="+", required=True)
    args = ap.parse_args()
    dev = torch.device("cpu")
    model, tcfg, _, name = load_trained(args.model, dev)
    xs, ys, ps = [], [], []
    t = time.perf_counter()
    for path in args.frames:
        with open_frames(path) as f:
            rows = np.nonzero(f["split"][...] == 2)[0]
            lidar, gt = f["lidar"][rows], f["gt"][rows]
        for i in range(0, len(rows), 16):
            pred, _ = predict_maps(model, lidar[i : i + 16], tcfg.work_px, dev)
            ps.append(to_compact(pred))
        xs.append(to_compact(lidar))
        ys.append(to_compact(gt))
    x, y, p = np.concatenate(xs), np.concatenate(ys), np.concatenate(ps)
    print(f"{len(x)} test frames from {', '.join(map(str, args.frames))}; {name}, {time.perf_counter() - t:.0f} s")
    m_miou, m_road = (unseen_iou(p, x, y, N_KNOWN)[k] for k in ("miou", "road_iou"))
    o_miou, o_road = (unseen_iou(x, x, y, N_KNOWN)[k] for k in ("miou", "road_iou"))
    print(f"pixels unknown to the scan, known in GT ({int(((x == 0) & (y > 0)).sum()):,}):")
    print(f"  {name:10s} road IoU {m_road:.3f}  mIoU {m_miou:.3f}")
    print(f"  {'OL':10s} road IoU {o_road:.3f}  mIoU {o_miou:.3f}")
    print("all pixels known in GT:")
    print(f"  {name:10s} road IoU {_iou_all(p, y):.3f}")
    print(f"  {'OL':10s} road IoU {_iou_all(x, y):.3f}")


if __name__ == "__main__":
    main()
