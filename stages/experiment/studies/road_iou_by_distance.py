"""Where the road IoU on unseen pixels is lost: the val diagnosis's road IoU, binned by each unseen
pixel's distance (metres) to the nearest pixel the scan observed.

Every table model (Ours first) on the training sequences' val splits. Scores the same val frames
as the val diagnosis (``VAL_FRAMES_PER_FILE`` evenly spread per file), at the frames' size. Each
cell: IoU of class road on the unseen pixels (scan unknown, GT known) of that distance band, the
band's share of all unseen pixels, and GT's road share in it. A perfect model at the work size
(GT pooled and expanded back, as training and ``inpaint`` do) is the last row: a band where it
stays near 0.95 and a model falls is the model's, not the resolution's.

A second table gives the road boundary error in the same bands
(:func:`stages.core.map_quality.road_boundary_error_m`: the average symmetric distance, metres,
between the predicted and GT road boundaries inside the area GT knows; each boundary pixel in the
band of its own distance to the scan, so the first band holds the seen pixels too).

Ours is the reference: each other model's difference in road IoU on all unseen pixels, and in
road boundary error, comes with a paired 95 % interval, from a block bootstrap over runs of
:data:`BLOCK` consecutive scored frames of one file (neighbouring val frames see the same street,
so frames are not resampled one by one), the same draws for every model
(``stages.metrics.score``).
"""

from __future__ import annotations

import numpy as np
import torch

from stages.core.calibration import DISTANCE_BANDS_M, distance_to_scan_m
from stages.core.labels import to_compact
from stages.core.map_quality import road_boundary_error_m
from stages.core.stats import percentile_interval
from stages.experiment.studies import Study, StudyInputs, StudyReport, markdown_table
from stages.metrics.score import Clusters, replicate_weights
from stages.models.data import expand_classes, pool_classes, work_size
from stages.models.inference import predict_maps
from stages.pipelines.diagnosis import VAL_FRAMES_PER_FILE, val_frames
from stages.pipelines.models import load_trained, resolve_device

#: Scored frames of one file per bootstrap cluster; the reference model.
BLOCK = 10
REFERENCE = "ours"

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


def boundary_sums(pred: np.ndarray, y: np.ndarray, m_per_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame sum of boundary distances (m) and boundary pixel count, whose ratio of sums is
    :func:`road_boundary_error_m` over the frames; arrays (N, H, W) compact classes."""
    per_frame = [road_boundary_error_m(p[None], t[None], m_per_px)[0] for p, t in zip(pred, y, strict=True)]
    n = np.array([c for _, c in per_frame], dtype=float)
    return np.array([e * c if c else 0.0 for e, c in per_frame]), n


def paired_lines(sums: dict[str, tuple[np.ndarray, np.ndarray]], clusters: Clusters, what: str,
                 digits: int) -> list[str]:  # fmt: skip
    """Markdown lines: each model's ratio of sums (numerator / denominator over frames) minus the
    first model's, with a paired 95 % interval over the same draws of ``clusters``."""
    weights = replicate_weights(clusters)
    reps = {}
    for name, (num, den) in sums.items():
        n_c, d_c = (np.bincount(clusters.code, v, minlength=clusters.n) for v in (num, den))
        reps[name] = (n_c.sum() / d_c.sum(), (weights @ n_c) / (weights @ d_c))
    ref = next(iter(reps))
    lines = [f"{what} minus {ref}'s, paired 95 % block-bootstrap interval ({clusters.n} blocks of {BLOCK} frames):\n"]
    for name, (value, r) in reps.items():
        if name != ref:
            lo, hi = percentile_interval(r - reps[ref][1])
            lines.append(f"* {name}: {value - reps[ref][0]:+.{digits}f} [{lo:+.{digits}f}, {hi:+.{digits}f}]")
    return lines


def block_clusters(group: np.ndarray, block: int) -> Clusters:
    """Clusters of ``block`` consecutive frames within each group (file), one stratum."""
    pos = np.concatenate([np.arange(n) for n in np.bincount(group)])
    _, code = np.unique(np.stack([group, pos // block], axis=1), axis=0, return_inverse=True)
    code = code.reshape(-1).astype(np.int64)
    return Clusters(code, np.zeros(int(code.max()) + 1, bool))


def run(inputs: StudyInputs, per_file_frames: int = VAL_FRAMES_PER_FILE) -> StudyReport:
    per_file = [val_frames([f], per_file_frames) for _, f in sorted(inputs.frames.items())]
    scans, gt = (np.concatenate([v[i] for v in per_file]) for i in (0, 1))
    geom = per_file[0][2]
    group = np.repeat(np.arange(len(per_file)), [len(v[0]) for v in per_file])
    x, y = to_compact(scans), to_compact(gt)
    dist_m = np.stack([distance_to_scan_m(xi, geom.m_per_px) for xi in x])
    md = [f"{len(y)} val frames, {geom.size_px} px at {geom.m_per_px} m/px. Each cell: road IoU on the unseen "
          "pixels of the band (the band's share of unseen pixels, GT's road share in it).\n"]  # fmt: skip
    bands = [f"{lo:g}-{hi:g} m" if np.isfinite(hi) else (f"> {lo:g} m" if lo > 0 else "all") for lo, hi in BANDS_M]
    table, boundary_table = [], []

    def row(name: str, pred: np.ndarray) -> None:
        cells = road_iou_by_band(pred, x, y, dist_m)
        table.append([name, *(f"{iou:.3f} ({100 * s:.0f} %, road {100 * r:.0f} %)" for iou, s, r in cells)])
        errors = road_boundary_error_m(pred, y, geom.m_per_px, dist_m, BANDS_M)
        boundary_table.append([name, *(f"{e:.2f} ({n:,} px)" for e, n in errors)])

    work_px = 128
    counts: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    boundary: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    dev = resolve_device(inputs.device)
    names = sorted(inputs.models, key=lambda m: m != REFERENCE)
    for name in names:
        model, cfg, *_ = load_trained(inputs.models[name], dev)
        work_px = cfg.work_px
        with torch.no_grad():
            preds = [predict_maps(model, scans[i : i + 16], cfg.work_px, dev)[0] for i in range(0, len(scans), 16)]
        pred = to_compact(np.concatenate(preds))
        row(name, pred)
        counts[name] = road_counts(pred, x, y)
        boundary[name] = boundary_sums(pred, y, geom.m_per_px)
    work_px = work_size(work_px, geom.size_px)
    factor = geom.size_px // work_px
    row(f"GT at {work_px} px (a perfect model)", expand_classes(pool_classes(y, factor), factor))
    md.append(markdown_table(["row", *bands], table))
    md.append("\nRoad boundary error (m; the average symmetric distance between the predicted and GT road "
              "boundaries inside the area GT knows, each boundary pixel in the band of its distance to the scan; "
              "in brackets the boundary pixels of both maps it averages):\n")  # fmt: skip
    md.append(markdown_table(["row", *bands], boundary_table))
    if len(counts) >= 2:
        clusters = block_clusters(group, BLOCK)
        md.append("")
        md.extend(paired_lines(counts, clusters, "Road IoU on all unseen pixels", 3))
        md.append("")
        md.extend(paired_lines(boundary, clusters, "Road boundary error (m) on all GT-known pixels", 2))
    return StudyReport("\n".join(md))


STUDY = Study("road-iou-by-distance", "Where is the road IoU on unseen pixels lost, by distance to the scan?", run)
