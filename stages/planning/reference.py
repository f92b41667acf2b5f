"""Reckless reference rows: planners the yardstick must rank below OL.

A metric that can be won by a planner that ignores the world, or by one that never moves, is
not a yardstick. Three such planners, each scored exactly as a model's row (``occplan score``'s
pipeline, in memory):

* **Optimistic map**: the classic "unknown is free": every pixel the scan did not see is road,
  planned by the normal planner (layer ``pred``). Where its map closes into all road (the legacy
  mask closed most of the street's frames so), the skeleton collapses onto the ego and the
  local goal sits at the start: the ``goal_at_start`` failure, never a success that goes
  nowhere; elsewhere it plans through what it never saw, and the safety figures catch it.
* **Map-blind**: Hybrid A* straight to the route's goal on a map where every pixel is road.
* **Always-left**: Hybrid A* on an all-road map to a point :data:`LEFT_AHEAD_M` ahead and as
  far to the left, whatever the route does (it used to get full credit on every left turn).

Each must lose to OL on the headline safety figure (compliant plans of all frames) and on safe
commitment (frames planned ahead in the tables; commitment distance in a log replay, driven by
:class:`ReferenceStepPlanner`), and none may be bold (``tests/test_reference_rows.py``,
``bench/reference_rows_bench.py``).
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable

import numpy as np

from stages.core import labels as L
from stages.core.geometry import BevGeometry
from stages.planning.frame import plan_frame, skeletonize_frame, start_pose
from stages.planning.hybrid_astar import PlannerConfig, PlanResult, hybrid_astar
from stages.planning.online import StepResult

#: How far ahead, and as far to the left, the always-left planner aims (m).
LEFT_AHEAD_M = 15.0


def optimistic_map(scan: np.ndarray) -> np.ndarray:
    """The scan (H, W) uint8 with every pixel it did not see (class 0) made road."""
    return np.where(scan == L.UNLABELED, L.ROAD, scan).astype(np.uint8)


def _blind(goal_px: np.ndarray, geom: BevGeometry, cfg: PlannerConfig) -> PlanResult:
    free = np.ones((geom.size_px, geom.size_px), bool)
    return hybrid_astar(free, start_pose(geom), (float(goal_px[0]), float(goal_px[1])), m_per_px=geom.m_per_px, cfg=cfg)


def _left_goal(geom: BevGeometry) -> np.ndarray:
    cx, cy = start_pose(geom)[:2]
    return np.array([cx - LEFT_AHEAD_M / geom.m_per_px, cy - LEFT_AHEAD_M / geom.m_per_px])


#: Row name -> planner of one frame: ``(scan, goal_px, geom, cfg) -> (path, status, arm rows)``.
Planner = Callable[[np.ndarray, np.ndarray, BevGeometry, PlannerConfig], tuple[np.ndarray, str, np.ndarray]]


def _optimistic(scan: np.ndarray, goal_px: np.ndarray, geom: BevGeometry, cfg: PlannerConfig):  # noqa: ANN202
    fs = skeletonize_frame(optimistic_map(scan), "pred", geom)
    _, res = plan_frame(fs.drivable, fs.graph, goal_px, geom, cfg)
    return res.path, res.status, fs.arms.as_rows()


@functools.lru_cache(maxsize=4)
def _all_road_arms(geom: BevGeometry) -> np.ndarray:
    """The arms of an all-road map (one per ring: the whole circle), computed once per geometry."""
    return skeletonize_frame(np.full((geom.size_px, geom.size_px), L.ROAD, np.uint8), "pred", geom).arms.as_rows()


def _map_blind(scan: np.ndarray, goal_px: np.ndarray, geom: BevGeometry, cfg: PlannerConfig):  # noqa: ANN202
    res = _blind(goal_px, geom, cfg)
    return res.path, res.status, _all_road_arms(geom)


def _always_left(scan: np.ndarray, goal_px: np.ndarray, geom: BevGeometry, cfg: PlannerConfig):  # noqa: ANN202
    res = _blind(_left_goal(geom), geom, cfg)
    return res.path, res.status, _all_road_arms(geom)


REFERENCE_ROWS: dict[str, Planner] = {"Optimistic map": _optimistic, "Map-blind": _map_blind,
                                      "Always-left": _always_left}  # fmt: skip


class ReferenceStepPlanner:
    """Reference row ``name`` as a log-replay planner (``drive_file(..., planner=...)``), so the
    drive's figures (safe commitment, compliance) are held to the same test as the tables'."""

    def __init__(self, name: str, geom: BevGeometry, cfg: PlannerConfig | None = None) -> None:
        self.name, self.geom, self.cfg = name, geom, cfg or PlannerConfig()
        self.plan_one = REFERENCE_ROWS[name]

    def reset(self) -> None:  # it keeps nothing from frame to frame
        pass

    def step(self, scan: np.ndarray, gt: np.ndarray, goal_px: np.ndarray, world_from_ego: np.ndarray) -> StepResult:
        from stages.planning.skeleton import SkeletonGraph

        t0 = time.perf_counter()
        path, status, _ = self.plan_one(scan, goal_px, self.geom, self.cfg)
        ms = 1000 * (time.perf_counter() - t0)
        path = np.asarray(path, np.float64).reshape(-1, 3)
        length = float(np.sum(np.hypot(*np.diff(path[:, :2], axis=0).T))) * self.geom.m_per_px
        ok = status == "ok"
        plan = PlanResult(path, ok, status, length if ok else math.inf, 0, ms)
        n = self.geom.size_px
        class_map = optimistic_map(scan) if self.name == "Optimistic map" else np.full((n, n), L.ROAD, np.uint8)
        graph = SkeletonGraph.empty((n, n))
        return StepResult(class_map, None, class_map == L.ROAD, graph, None, plan, False,
                          {"inpaint": 0.0, "skeleton": 0.0, "plan": ms, "total": ms})  # fmt: skip
