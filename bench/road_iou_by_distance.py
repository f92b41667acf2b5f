"""Where the road IoU on unseen pixels is lost: the val diagnosis's road IoU, binned by each
unseen pixel's distance (metres) to the nearest pixel the scan observed.

Usage: python bench/road_iou_by_distance.py --frames data/frames_seq0{0,2,3}.h5 \
           --models models/ours.h5 models/pix2pixhd.h5

Scores the same val frames as the val diagnosis (``VAL_FRAMES_PER_FILE`` evenly spread per
file), at the frames' size. Each cell: IoU of class road on the unseen pixels (scan unknown,
GT known) of that distance band, the band's share of all unseen pixels, and GT's road share in
it. A perfect model at the work size (GT pooled and expanded back, as training and ``inpaint``
do) is the last row: a band where it stays near 0.95 and a model falls is the model's, not the
resolution's.

With two or more models, the first is the reference: each other model's difference in road IoU
on all unseen pixels comes with a paired 95 % interval, from a block bootstrap over runs of
``--block`` consecutive scored frames of one file (neighbouring val frames see the same street,
so frames are not resampled one by one), the same draws for every model (``stages.metrics.score``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from stages.core.calibration import DISTANCE_BANDS_M, distance_to_scan_m
from stages.core.labels import to_compact
from stages.metrics.score import Clusters, percentile_interval, replicate_weights
from stages.models.data import expand_classes, pool_classes
from stages.models.inference import predict_maps
from stages.pipelines.diagnosis import VAL_FRAMES_PER_FILE, val_frames
from stages.pipelines.models import load_trained

#: Distance bands (metres from the nearest observed pixel; the calibration's edges, and all
#: of them), upper bounds inclusive.
BANDS_M = (*zip(DISTANCE_BANDS_M[:-1], DISTANCE_BANDS_M[1:], strict=True), (0.0, np.inf))


def road_iou_by_band(
    pred: np.ndarray, x: np.ndarray, y: np.ndarray, dist_m: np.ndarray
) -> list[tuple[float, float, float]]:
    """(IoU of road, band share of unseen pixels, GT road share) per band of :data:`BANDS_M`;
    ``pred``, ``x``, ``y`` (N, H, W) compact classes (road = 1), ``dist_m`` (N, H, W) metres."""
    unseen = (x == 0) & (y > 0)
    out = []
    for lo, hi in BANDS_M:
        band = unseen & (dist_m <= hi) & ((dist_m > lo) if lo > 0 else True)
        p, t = pred[band] == 1, y[band] == 1
        union = np.sum(p | t)
        out.append((float(np.sum(p & t) / union) if union else np.nan, band.sum() / unseen.sum(), float(t.mean())))
    return out


def road_counts(pred: np.ndarray, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame intersection and union (pixels, float) of class road on the unseen pixels;
    arrays (N, H, W) compact classes as in :func:`road_iou_by_band`."""
    unseen = (x == 0) & (y > 0)
    p, t = unseen & (pred == 1), unseen & (y == 1)
    return np.sum(p & t, axis=(1, 2)).astype(float), np.sum(p | t, axis=(1, 2)).astype(float)


def block_clusters(group: np.ndarray, block: int) -> Clusters:
    """Clusters of ``block`` consecutive frames within each group (file), one stratum."""
    pos = np.concatenate([np.arange(n) for n in np.bincount(group)])
    _, code = np.unique(np.stack([group, pos // block], axis=1), axis=0, return_inverse=True)
    code = code.reshape(-1).astype(np.int64)
    return Clusters(code, np.zeros(int(code.max()) + 1, bool))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=Path, nargs="+", required=True)
    ap.add_argument("--models", type=Path, nargs="*", default=[])
    ap.add_argument("--per-file", type=int, default=VAL_FRAMES_PER_FILE)
    ap.add_argument("--block", type=int, default=10, help="scored frames of one file per bootstrap cluster")
    args = ap.parse_args()
    torch.set_num_threads(2)
    per_file = [val_frames([f], args.per_file) for f in args.frames]
    scans, gt = (np.concatenate([v[i] for v in per_file]) for i in (0, 1))
    geom = per_file[0][2]
    group = np.repeat(np.arange(len(per_file)), [len(v[0]) for v in per_file])
    x, y = to_compact(scans), to_compact(gt)
    dist_m = np.stack([distance_to_scan_m(xi, geom.m_per_px) for xi in x])
    print(f"{len(y)} val frames, {geom.size_px} px at {geom.m_per_px} m/px")
    bands = [f"{lo:g}-{hi:g} m" if np.isfinite(hi) else (f"> {lo:g} m" if lo > 0 else "all") for lo, hi in BANDS_M]
    print("| row | " + " | ".join(bands) + " |")
    print("|---|" + "---|" * len(bands))

    def row(name: str, pred: np.ndarray) -> None:
        cells = road_iou_by_band(pred, x, y, dist_m)
        text = (f"{iou:.3f} ({100 * s:.0f} %, road {100 * r:.0f} %)" for iou, s, r in cells)
        print(f"| {name} | " + " | ".join(text) + " |")

    work_px = 128
    counts: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for path in args.models:
        model, cfg, *_ = load_trained(path, torch.device("cpu"))
        work_px = cfg.work_px
        cpu = torch.device("cpu")
        preds = [predict_maps(model, scans[i : i + 16], cfg.work_px, cpu)[0] for i in range(0, len(scans), 16)]
        pred = to_compact(np.concatenate(preds))
        row(path.stem, pred)
        counts[path.stem] = road_counts(pred, x, y)
    factor = geom.size_px // work_px
    row(f"GT at {work_px} px (a perfect model)", expand_classes(pool_classes(y, factor), factor))
    if len(counts) < 2:
        return
    clusters = block_clusters(group, args.block)
    weights = replicate_weights(clusters)
    reps = {}
    for name, (inter, union) in counts.items():
        i_c, u_c = (np.bincount(clusters.code, v, minlength=clusters.n) for v in (inter, union))
        reps[name] = (i_c.sum() / u_c.sum(), (weights @ i_c) / (weights @ u_c))
    ref = next(iter(reps))
    print(
        f"\nroad IoU on all unseen pixels minus {ref}'s, paired 95 % block-bootstrap interval "
        f"({clusters.n} blocks of {args.block} frames):"
    )
    for name, (value, r) in reps.items():
        if name != ref:
            lo, hi = percentile_interval(r - reps[ref][1])
            print(f"  {name}: {value - reps[ref][0]:+.3f} [{lo:+.3f}, {hi:+.3f}]")


if __name__ == "__main__":
    main()
