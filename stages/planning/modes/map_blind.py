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


def clip_into_view(goal_px: np.ndarray, size_px: int, margin_px: float) -> np.ndarray:
    """(2,) the goal (px, py) moved along the ray from the image centre towards it until it lies
    ``margin_px`` inside the image (a goal inside stays where it is)."""
    g = np.asarray(goal_px, np.float64)
    c = np.array([size_px / 2, size_px / 2])
    half = size_px / 2 - margin_px
    reach = float(np.max(np.abs(g - c)))
    return g if reach <= half else c + (g - c) * (half / reach)


def blind_problem(planner: FramePlanner, goal_px: np.ndarray) -> Prepared:
    """Every pixel road, the goal where it is asked for, clipped into the view (no local goal, no
    skeleton): the closed loop's target lies beyond the view, where no plan can end."""
    geom = planner.geom
    free = np.ones((geom.size_px, geom.size_px), bool)
    clearance_px = planner.cfg.clearance_m / geom.m_per_px
    safe = safe_mask(free, clearance_px)
    goal = clip_into_view(goal_px, geom.size_px, clearance_px + 1.0)
    prob = PlanProblem(free, safe, start_pose(geom), goal, None)
    fs = FrameSkeleton(free, SkeletonGraph.empty(free.shape), Arms.from_rows(all_road_arms(geom)))
    return Prepared(fs, prob, planner.cfg)


class MapBlindMode(PlannerMode):
    """Ignores every map: plans to the route's goal as if all were road."""

    spec = ModeSpec("map-blind", label="map-blind", traces_own_skeleton=True, reusable=False)

    def prepare(self, planner: FramePlanner, fs: FrameSkeleton, frame: Frame, *, keep_off: np.ndarray | None,
                with_arms: bool) -> Prepared:  # fmt: skip
        return blind_problem(planner, frame.goal_px)
