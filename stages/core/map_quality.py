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

Where a plan goes, the road's edge matters more than its area: the road boundary error
(:func:`road_boundary_error_m`) is the average symmetric distance, in metres, between the
prediction's road boundary and GT's inside the area GT knows, per band of distance to the scan
if asked; a road drawn too wide or too narrow by k pixels scores k pixels.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from stages.core.distance import euclidean_distance_px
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


def road_boundary(classes: np.ndarray, known: np.ndarray) -> np.ndarray:
    """(H, W) bool: the road pixels of ``classes`` (H, W, compact) with a 4-neighbour that
    ``known`` (H, W) bool says is known and ``classes`` says is not road.

    Road beside an unknown pixel or the image border is no boundary: nothing says where the
    road ends there.
    """
    road = classes == 1
    other = known & ~road
    edge = np.zeros_like(road)
    edge[1:] |= other[:-1]
    edge[:-1] |= other[1:]
    edge[:, 1:] |= other[:, :-1]
    edge[:, :-1] |= other[:, 1:]
    return road & known & edge


def _distance_to_px(boundary: np.ndarray) -> np.ndarray:
    """(H, W) float64 pixels to the nearest True pixel of ``boundary``; the image's diagonal
    everywhere when it has none (as far as a boundary inside the image could be)."""
    if not boundary.any():
        return np.full(boundary.shape, math.hypot(*boundary.shape))
    return euclidean_distance_px(~boundary)


def road_boundary_error_m(
    pred: np.ndarray,
    gt: np.ndarray,
    m_per_px: float,
    band_m: np.ndarray | None = None,
    bands_m: tuple[tuple[float, float], ...] = ((0.0, math.inf),),
) -> list[tuple[float, int]]:
    """Road boundary error: the average symmetric distance (m) between the predicted and the
    GT road boundaries inside the area GT knows, per band.

    A boundary pixel (:func:`road_boundary`) is a road pixel beside a known non-road pixel, both
    inside GT's known area, for the prediction as for GT. Each boundary pixel of either map
    contributes its distance to the nearest boundary pixel of the other map (anywhere in the
    frame); a band's error is the mean over the boundary pixels of both maps that lie in it,
    pooled over frames (the average symmetric surface distance). Identical maps give 0; a road
    drawn 3 px too wide gives ``3 * m_per_px``; a map with no road boundary where GT has one
    scores each of GT's boundary pixels at the image's diagonal, the worst a boundary inside
    the image could be, so missing a boundary never scores better than drawing it badly.

    Parameters
    ----------
    pred, gt : (N, H, W) uint8
        Compact class maps (road = 1, unknown = 0): the prediction and the aggregated map.
    m_per_px : float
        Metres per pixel.
    band_m : (N, H, W) float, optional
        The value that places a pixel in a band (e.g. its distance to the scan, metres); with
        ``bands_m``, each ``(lo, hi)`` taking ``lo < v <= hi`` (``0 <= v <= hi`` when ``lo`` is 0).
    bands_m : tuple of (lo, hi)
        The bands; the default, one band of everything, needs no ``band_m``.

    Returns
    -------
    list of (error_m, boundary_px)
        Per band: the error (NaN where neither map has a boundary pixel in the band) and the
        number of boundary pixels (both maps) it averages.
    """
    pred, gt = np.asarray(pred), np.asarray(gt)
    if pred.shape != gt.shape or pred.ndim != 3:
        raise ValueError(f"pred and gt must be (N, H, W) of one shape, not {pred.shape} and {gt.shape}")
    if band_m is None:
        band_m = np.zeros(gt.shape)
    sums, counts = np.zeros(len(bands_m)), np.zeros(len(bands_m), dtype=np.int64)
    for p, g, v in zip(pred, gt, band_m, strict=True):
        known = g != 0
        b_pred, b_gt = road_boundary(p, known), road_boundary(g, known)
        d_pred, d_gt = _distance_to_px(b_gt)[b_pred], _distance_to_px(b_pred)[b_gt]
        d, at = np.concatenate([d_pred, d_gt]), np.concatenate([v[b_pred], v[b_gt]])
        for i, (lo, hi) in enumerate(bands_m):
            sel = (at <= hi) & ((at > lo) if lo > 0 else (at >= lo))
            sums[i] += d[sel].sum()
            counts[i] += int(sel.sum())
    return [(float(s / n * m_per_px) if n else math.nan, int(n)) for s, n in zip(sums, counts, strict=True)]
