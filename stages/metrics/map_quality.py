"""How good a predicted map is before anything plans on it: class IoU on the pixels the scan
did not see, speckle, and the skeleton branches it invents.

Used by the per-epoch validation of ``occplan train`` (curves in ``losses.csv`` and
TensorBoard) and by ``occplan reproduce --ablations`` (the val diagnosis in
``results/ablations.md``). Every function takes plain arrays; class maps are compact classes
(:mod:`stages.labels`, 0 = unknown, 1 = road).

Speckle is what a planner sees as noise: a GAN's output sprinkled with isolated pixels of
other classes. Two counts, both per km² of map:

* ``road_islands``: 8-connected road components smaller than a car (:data:`SPECK_M2`): road a
  car could not stand on, which closing then grows into spurs;
* ``road_holes``: 4-connected non-road components smaller than a car that road encloses (a
  maximal non-road component that does not touch the image border has only road around it).

The GT maps' own counts are the reference: an aggregated map has a few of each (lidar
shadows), a speckled prediction many more.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from stages.geometry import BevGeometry
from stages.labels import from_compact
from stages.metrics.safety import CAR_HALF_WIDTH_M

#: Length of the car (m); its width is the safety check's (2 x CAR_HALF_WIDTH_M).
CAR_LENGTH_M = 4.5
#: A car's footprint (m²): road smaller than this is no road a car could stand on, and a
#: non-road patch smaller than this inside road is no obstacle a map would hold.
SPECK_M2 = CAR_LENGTH_M * 2.0 * CAR_HALF_WIDTH_M


def unseen_iou(pred: np.ndarray, x: np.ndarray, y: np.ndarray, n_known: int) -> dict[str, float]:
    """Per-class IoU on the pixels unknown in the scan and known in GT.

    Parameters
    ----------
    pred, x, y : (N, H, W) uint8
        Compact class maps: the prediction, the scan, the aggregated map.
    n_known : int
        Known classes (1..n_known are scored).

    Returns
    -------
    dict
        ``iou_<class>`` for each class present in prediction or GT there (NaN otherwise),
        ``miou`` (their mean) and ``road_iou`` (class 1).
    """
    sel = (x == 0) & (y > 0)
    p, t = pred[sel], y[sel]
    out: dict[str, float] = {}
    for c in range(1, n_known + 1):
        union = int(np.sum((p == c) | (t == c)))
        out[class_key(c)] = float(np.sum((p == c) & (t == c)) / union) if union else math.nan
    values = [v for v in out.values() if not math.isnan(v)]
    out["miou"] = float(np.mean(values)) if values else math.nan
    out["road_iou"] = out[class_key(1)]
    return out


def class_key(compact_class: int) -> str:
    """``iou_<name>`` of a compact class, with the name's "/" as "_" (a CSV column, a TensorBoard tag)."""
    from stages.labels import COMPACT_CLASSES

    return "iou_" + COMPACT_CLASSES[compact_class][0].replace("/", "_")


def speckle_counts(classes: np.ndarray, m_per_px: float, speck_m2: float = SPECK_M2) -> tuple[int, int]:
    """Road islands and road holes smaller than ``speck_m2`` in one map (see the module docstring).

    Parameters
    ----------
    classes : (H, W) uint8
        Compact classes; unknown counts as non-road.
    m_per_px : float
        Metres per pixel.

    Returns
    -------
    road_islands, road_holes : int
    """
    road = (classes == 1).astype(np.uint8)
    max_px = speck_m2 / (m_per_px * m_per_px)
    _, _, stats, _ = cv2.connectedComponentsWithStats(road, connectivity=8)
    islands = int(np.sum(stats[1:, cv2.CC_STAT_AREA] < max_px))
    _, _, stats, _ = cv2.connectedComponentsWithStats(1 - road, connectivity=4)
    h, w = road.shape
    x, y, bw, bh, area = (stats[1:, i] for i in range(5))
    inside = (x > 0) & (y > 0) & (x + bw < w) & (y + bh < h)
    return islands, int(np.sum(inside & (area < max_px)))


def speckle_per_km2(maps: np.ndarray, m_per_px: float) -> tuple[float, float]:
    """Mean road islands and road holes per km² over (N, H, W) compact maps."""
    if len(maps) == 0:
        return math.nan, math.nan
    counts = np.array([speckle_counts(m, m_per_px) for m in maps], dtype=np.float64)
    km2 = maps.shape[1] * maps.shape[2] * m_per_px * m_per_px / 1e6
    islands, holes = counts.mean(axis=0) / km2
    return float(islands), float(holes)


def branch_counts(maps: np.ndarray, geom: BevGeometry, layer: str) -> np.ndarray:
    """Skeleton branch count (as the planner counts them) of each (N, H, W) compact map."""
    from stages.planning.frame import skeletonize_frame

    return np.array([skeletonize_frame(from_compact(m), layer, geom).graph.branch_count for m in maps], np.int64)


def branch_summary(n: np.ndarray, n_gt: np.ndarray) -> dict[str, float]:
    """Bounded branch accuracy (mean over frames, %), branch ratio (sum N / sum N_gt, %) and
    the mean branch count.

    The ratio of sums, unlike the mean of per-frame ratios, is not dominated by frames with
    one GT branch; above 100 % the map invents branches, below it misses them.
    """
    from stages.metrics.registry import branch_accuracy_pct

    total_gt = float(np.sum(n_gt))
    return {"branch_acc_pct": float(np.mean(branch_accuracy_pct(n, n_gt))) if len(n) else math.nan,
            "branch_ratio_pct": 100.0 * float(np.sum(n)) / total_gt if total_gt else math.nan,
            "branches_per_frame": float(np.mean(n)) if len(n) else math.nan}  # fmt: skip


def map_quality(
    pred: np.ndarray, x: np.ndarray, y: np.ndarray, geom: BevGeometry, n_known: int,
    gt_branches: np.ndarray | None = None,
) -> dict[str, float]:  # fmt: skip
    """Every figure of the module for (N, H, W) compact prediction, scan and GT at ``geom``.

    ``gt_branches`` (the GT maps' branch counts) can be passed in when the same GT is scored
    every epoch. Keys: those of :func:`unseen_iou`, ``road_islands_per_km2``,
    ``road_holes_per_km2``, ``branch_acc_pct``, ``branch_ratio_pct``, ``branches_per_frame``.
    """
    out = unseen_iou(pred, x, y, n_known)
    out["road_islands_per_km2"], out["road_holes_per_km2"] = speckle_per_km2(pred, geom.m_per_px)
    gt_n = branch_counts(y, geom, "gt") if gt_branches is None else gt_branches
    out |= branch_summary(branch_counts(pred, geom, "pred"), gt_n)
    return out
