"""The map-blind reference mode: Hybrid A* straight to the route's goal on an all-road map
(:mod:`stages.planning.reference`)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from stages.planning.arms import Arms
from stages.planning.frame import FrameSkeleton, PlanProblem, start_pose
from stages.planning.hybrid_astar import safe_mask
from stages.planning.modes.base import Frame, ModeSpec, PlannerMode, Prepared
from stages.planning.reference import all_road_arms
from stages.planning.skeleton import SkeletonGraph

if TYPE_CHECKING:
    from stages.planning.planner import FramePlanner


def blind_problem(planner: FramePlanner, goal_px: np.ndarray) -> Prepared:
    """Every pixel road, the goal where it is asked for (no local goal, no skeleton)."""
    geom = planner.geom
    free = np.ones((geom.size_px, geom.size_px), bool)
    safe = safe_mask(free, planner.cfg.clearance_m / geom.m_per_px)
    prob = PlanProblem(free, safe, start_pose(geom), np.asarray(goal_px, np.float64), None)
    fs = FrameSkeleton(free, SkeletonGraph.empty(free.shape), Arms.from_rows(all_road_arms(geom)))
    return Prepared(fs, prob, planner.cfg)


class MapBlindMode(PlannerMode):
    """Ignores every map: plans to the route's goal as if all were road."""

    spec = ModeSpec("map-blind", label="map-blind", traces_own_skeleton=True, reusable=False)

    def prepare(self, planner: FramePlanner, fs: FrameSkeleton, frame: Frame, *, keep_off: np.ndarray | None,
                with_arms: bool) -> Prepared:  # fmt: skip
        return blind_problem(planner, frame.goal_px)
