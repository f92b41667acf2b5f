"""How good a predicted map is before anything plans on it: class IoU on the pixels the scan
did not see, speckle, and the skeleton branches it invents.

This module holds what needs no planner (the pixel figures); the skeleton branches a map
invents are :mod:`stages.metrics.map_quality`'s. Used by the per-epoch validation of
``occplan train`` (curves in ``losses.csv`` and TensorBoard) and by ``occplan reproduce
--ablations`` (the val diagnosis in ``results/ablations.md``). Every function takes plain
arrays; class maps are compact classes (:mod:`stages.core.labels`, 0 = unknown, 1 = road).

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

from stages.core.geometry import CAR_HALF_WIDTH_M, CAR_LENGTH_M

#: A car's footprint (m²): road smaller than this is no road a car could stand on, and a
#: non-road patch smaller than this inside road is no obstacle a map would hold.
#: (The car's length times the safety check's swept width, 2 x CAR_HALF_WIDTH_M.)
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
    from stages.core.labels import COMPACT_CLASSES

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
