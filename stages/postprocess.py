"""Post-processing of predicted maps a planner would do anyway: no region smaller than a car.

A GAN's map is speckled: isolated pixels of one class inside another (a road pixel in a
building, a sidewalk speck in the road). No street holds a region smaller than a car, so
:func:`clean_map` gives every predicted region smaller than :data:`SPECK_M2` (of any class)
the class around it. Observed pixels never change, and a region that holds an observed pixel
is kept whatever its size (a lidar-seen pole is real). It applies to every model's maps alike
(``occplan clean``), and the tables report it as its own row, "<model> + cleanup".

The road probability follows the class: a pixel that changes class takes the road
probability of the pixel whose class it took.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.ndimage import distance_transform_edt

from stages.core.map_quality import SPECK_M2

#: Suffix of a cleaned row's name in the tables.
CLEANUP_SUFFIX = " + cleanup"


def speck_mask(pred: np.ndarray, scan: np.ndarray, m_per_px: float, min_region_m2: float = SPECK_M2) -> np.ndarray:
    """(H, W) bool: pixels of 8-connected one-class regions of ``pred`` smaller than
    ``min_region_m2`` that hold no pixel the scan saw.

    Parameters
    ----------
    pred, scan : (H, W) uint8
        Predicted class map and the scan it was predicted from (any class ids, 0 = unknown).
    m_per_px : float
        Metres per pixel.
    min_region_m2 : float
        Smallest region kept (m²).
    """
    max_px = min_region_m2 / (m_per_px * m_per_px)
    seen = scan > 0
    specks = np.zeros(pred.shape, bool)
    for c in np.unique(pred):
        n, lab, stats, _ = cv2.connectedComponentsWithStats((pred == c).astype(np.uint8), connectivity=8)
        small = stats[:, cv2.CC_STAT_AREA] < max_px
        small[0] = False  # label 0 is everything not of class c
        if not small.any():
            continue
        observed = np.zeros(n, bool)
        observed[np.unique(lab[seen])] = True
        specks |= (small & ~observed)[lab]
    return specks


def clean_map(
    pred: np.ndarray, scan: np.ndarray, m_per_px: float, road_prob: np.ndarray | None = None,
    min_region_m2: float = SPECK_M2,
) -> tuple[np.ndarray, np.ndarray | None]:  # fmt: skip
    """``pred`` (H, W) uint8 with every speck (:func:`speck_mask`) given the class of the nearest
    pixel outside any speck; ``road_prob`` (H, W), when given, follows the same pixels.

    Returns
    -------
    cleaned : (H, W) uint8
    road_prob : (H, W) float32 or None
    """
    specks = speck_mask(pred, scan, m_per_px, min_region_m2)
    if not specks.any() or specks.all():
        return pred.copy(), None if road_prob is None else road_prob.astype(np.float32)
    _, (rr, cc) = distance_transform_edt(specks, return_indices=True)
    cleaned = pred[rr, cc]
    prob = None if road_prob is None else road_prob.astype(np.float32)[rr, cc]
    return cleaned.astype(np.uint8), prob
