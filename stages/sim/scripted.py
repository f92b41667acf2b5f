"""A planner that is not one: the episode's own route as every plan, to check the simulator.

:class:`RouteFollower` hands the loop the next stretch of the route (the lane ``synth`` drives),
optionally moved sideways: it knows the road geometry that no row may see. It answers "is the
simulator wrong?" apart from "is the planner wrong?": on the route the car must reach every
destination without a collision, and the five outcomes of :mod:`stages.sim.loop` are tested on
it (a route into a parked car collides, a route moved over the kerb leaves the road, a follower
that never plans gets stuck).
"""

from __future__ import annotations

import math

import numpy as np

from stages.core.geometry import BevGeometry, invert_rigid
from stages.planning.hybrid_astar import PlanResult
from stages.planning.online import StepResult
from stages.planning.skeleton import SkeletonGraph
from stages.synth.town import Route


class RouteFollower:
    """Plans ``ahead_m`` of ``route`` from its point nearest the car, moved ``offset_m`` to the
    right (ramped in over the first 10 m); with ``fail`` every plan fails (``no_path``)."""

    def __init__(self, route: Route, geom: BevGeometry, *, ahead_m: float = 30.0, offset_m: float = 0.0,
                 fail: bool = False) -> None:  # fmt: skip
        self.route, self.geom, self.ahead_m, self.offset_m, self.fail = route, geom, ahead_m, offset_m, fail

    def reset(self) -> None:
        """Nothing to forget."""

    def step(self, scan: np.ndarray, gt: np.ndarray, goal_px: np.ndarray, world_from_ego: np.ndarray, *,
             goal_min_ahead_m: float | None = None, seen: np.ndarray | None = None) -> StepResult:  # fmt: skip
        n = self.geom.size_px
        empty = StepResult(scan, None, np.zeros((n, n), bool), SkeletonGraph.empty((n, n)), None,
                           PlanResult(np.zeros((0, 3)), False, "no_path", math.inf, 0, 0.0), False, {})  # fmt: skip
        if self.fail:
            return empty
        t = np.asarray(world_from_ego, np.float64)
        xy, s = self.route.xy, self.route.s_m
        i = int(np.argmin(np.hypot(xy[:, 0] - t[0, 3], xy[:, 1] - t[1, 3])))
        j = int(np.searchsorted(s, s[i] + self.ahead_m, side="right"))
        if j - i < 2:
            return empty
        pts, head = xy[i:j], self.route.heading_rad[i:j]
        ramp = np.clip((s[i:j] - s[i]) / 10.0, 0.0, 1.0) * self.offset_m
        pts = pts + ramp[:, None] * np.c_[np.sin(head), -np.cos(head)]  # to the right of the heading
        ego = invert_rigid(t)
        local = pts @ ego[:2, :2].T + ego[:2, 3]
        yaw = math.atan2(t[1, 0], t[0, 0])
        path = np.c_[self.geom.ego_to_px(local), head - yaw + math.pi / 2]
        length = float(s[j - 1] - s[i])
        return StepResult(scan, None, empty.drivable, empty.graph, path[-1, :2],
                          PlanResult(path, True, "ok", length, 0, 0.0), False, {})  # fmt: skip


class StraightAhead:
    """The straight-ahead reference (docs/sim.md, "Rows"): every step, a straight plan
    ``ahead_m`` along the car's heading, whatever the map or the route says. The car drives it at
    cruise; it must lose to OL, or the scores reward ignoring the world."""

    def __init__(self, geom: BevGeometry, *, ahead_m: float = 40.0) -> None:
        self.geom, self.ahead_m = geom, ahead_m

    def reset(self) -> None:
        """Nothing to forget."""

    def step(self, scan: np.ndarray, gt: np.ndarray, goal_px: np.ndarray, world_from_ego: np.ndarray, *,
             goal_min_ahead_m: float | None = None, seen: np.ndarray | None = None) -> StepResult:  # fmt: skip
        n, geom = self.geom.size_px, self.geom
        ahead = np.arange(0.0, self.ahead_m + 1e-9, 0.8)
        px = geom.ego_to_px(np.stack([ahead, np.zeros_like(ahead)], axis=1))  # ego +x is the heading
        path = np.c_[px, np.full(len(ahead), math.pi / 2)]
        return StepResult(scan, None, np.zeros((n, n), bool), SkeletonGraph.empty((n, n)), path[-1, :2],
                          PlanResult(path, True, "ok", self.ahead_m, 0, 0.0), False, {})  # fmt: skip
