"""Uncertainty-aware planning: use the road probability a model predicts, not only its argmax.

The argmax map says road or not; the model also says how sure it is (``road_prob``, the
softmax's road channel, which ``occplan inpaint`` and ``occplan drive`` keep). The
probability-aware mode changes two things for Hybrid A*:

* **obstacles**: a pixel of the drivable mask whose road probability is below
  :data:`P_MIN_ROAD` is an obstacle, unless the scan itself saw road there;
* **cost**: a metre of path costs 1 on *observed* road (road in the scan, closed with the
  scan's closing sizes), and ``1 + PREDICTED_COST + UNCERTAINTY_COST * (1 - p)`` on road the
  model predicted with probability ``p``. So of two paths of equal length the one on observed
  road wins, and a path through doubtful prediction must be shorter by that margin to win.

The constants are a priori choices, tuned on neither val nor test; ``results/drive.md``
reports what they give against the argmax mode on the same frames.
"""

from __future__ import annotations

import numpy as np

from stages import labels as L
from stages.planning.skeleton import CLOSING_M, close_mask, road_mask

#: Road probability below which a predicted pixel is an obstacle.
P_MIN_ROAD = 0.35
#: Extra cost per metre on predicted (not observed) road.
PREDICTED_COST = 0.2
#: Extra cost per metre per unit of doubt (1 - p) on predicted road.
UNCERTAINTY_COST = 2.0


def observed_road(scan: np.ndarray, m_per_px: float, free_ids: tuple[int, ...] = L.DEFAULT_FREE_IDS) -> np.ndarray:
    """(H, W) bool: road the scan saw, closed like a scan layer (its rings joined)."""
    dilate_m, erode_m = CLOSING_M["scan"]
    return close_mask(road_mask(scan, free_ids), m_per_px=m_per_px, dilate_m=dilate_m, erode_m=erode_m)


def probability_drivable(drivable: np.ndarray, road_prob: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """(H, W) bool: the drivable mask without the pixels the model doubts (p < :data:`P_MIN_ROAD`)."""
    return drivable & ((np.asarray(road_prob, np.float32) >= P_MIN_ROAD) | observed)


def road_cost_map(road_prob: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """(H, W) float32 cost per pixel of path: 1 on observed road, more on predicted road."""
    p = np.clip(np.asarray(road_prob, np.float32), 0.0, 1.0)
    return np.where(observed, 1.0, 1.0 + PREDICTED_COST + UNCERTAINTY_COST * (1.0 - p)).astype(np.float32)
