"""Reckless reference rows: planners the yardstick must rank below OL.

A metric that can be won by a planner that ignores the world, or by one that never moves, is
not a yardstick. Three such planners, each a registered planner mode
(:mod:`stages.planning.modes`: ``optimistic``, ``map-blind``, ``always-left``), so the tables,
the log replay and the closed loop plan them through the one per-frame planner, scored exactly
as a model's row:

* **Optimistic map**: the classic "unknown is free": every pixel the scan did not see is road,
  planned by the normal planner (layer ``pred``). Where its map closes into all road (the legacy
  mask closed most of the street's frames so), the skeleton collapses onto the ego and the
  local goal sits at the start: the ``goal_at_start`` failure, never a success that goes
  nowhere; elsewhere it plans through what it never saw, and the safety figures catch it.
* **Map-blind**: Hybrid A* straight to the route's goal on a map where every pixel is road.
* **Always-left**: Hybrid A* on an all-road map to a point :data:`LEFT_AHEAD_M` ahead and as
  far to the left, whatever the route does (it used to get full credit on every left turn).

Each must lose to OL on the headline safety figure (compliant plans of all frames) and on safe
commitment (frames planned ahead in the tables; commitment distance in a log replay and in the
closed loop), and none may be bold (``tests/test_reference_rows.py``,
``bench/reference_rows_bench.py``).
"""

from __future__ import annotations

import functools

import numpy as np

from stages.core import labels as L
from stages.core.geometry import BevGeometry
from stages.planning.frame import skeletonize_frame, start_pose

#: How far ahead, and as far to the left, the always-left planner aims (m).
LEFT_AHEAD_M = 15.0
#: Table row -> the planner mode that plans it (:mod:`stages.planning.modes`).
REFERENCE_ROWS: dict[str, str] = {"Optimistic map": "optimistic", "Map-blind": "map-blind",
                                  "Always-left": "always-left"}  # fmt: skip


def optimistic_map(scan: np.ndarray) -> np.ndarray:
    """The scan (H, W) uint8 with every pixel it did not see (class 0) made road."""
    return np.where(scan == L.UNLABELED, L.ROAD, scan).astype(np.uint8)


def left_goal(geom: BevGeometry) -> np.ndarray:
    """(2,) px: :data:`LEFT_AHEAD_M` ahead of the ego and as far to its left."""
    cx, cy = start_pose(geom)[:2]
    return np.array([cx - LEFT_AHEAD_M / geom.m_per_px, cy - LEFT_AHEAD_M / geom.m_per_px])


@functools.lru_cache(maxsize=4)
def all_road_arms(geom: BevGeometry) -> np.ndarray:
    """The arms of an all-road map (one per ring: the whole circle), computed once per geometry."""
    return skeletonize_frame(np.full((geom.size_px, geom.size_px), L.ROAD, np.uint8), "pred", geom).arms.as_rows()
