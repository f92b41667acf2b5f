"""One frame of the online loop, the way a car runs it: this frame's scan only.

scan BEV -> (inpaint) -> drivable mask and skeleton -> local goal -> Hybrid A*, optionally
reusing the previous plan. Nothing from the future is used except the route goal, as in
``occplan plan``. Every stage is timed (wall clock, ms).

**Plan reuse (warm start).** The previous frame's plan, carried into this frame by the pose
change, is kept when the car is still on it (within :data:`REUSE_MAX_OFFSET_M` and
:data:`REUSE_MAX_HEADING_DEG` of its nearest node), every remaining node is safe on this
frame's map, and it still ends at this frame's local goal (within the goal tolerance). Else
Hybrid A* plans from scratch. Reuse is what a real planner does to stay consistent and cheap;
``occplan drive --no-warm-start`` turns it off. In the risk mode the kept plan is re-checked
against this frame's risk: its first ``executed_m`` on the tight bound, the rest on the guide
bound (:mod:`stages.planning.risk`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from stages.core.calibration import RiskCalibration
from stages.core.catalog import LAYER_NAMES
from stages.core.geometry import BevGeometry, path_to_other_frame, resample_path, wrap_angle
from stages.planning.frame import start_pose
from stages.planning.hybrid_astar import PlannerConfig, PlanResult, poses_safe
from stages.planning.modes import MODES, Frame
from stages.planning.planner import FramePlanner
from stages.planning.risk import RiskConfig
from stages.planning.skeleton import MASK_RULES, SkeletonGraph

#: Layers the loop can plan on: the scan (OL), the aggregated map (GT, an oracle), a model's prediction.
LAYERS = LAYER_NAMES
#: The car must be this close to the previous plan, and this well aligned, to keep it.
REUSE_MAX_OFFSET_M = 0.5
REUSE_MAX_HEADING_DEG = 10.0

#: Predicts ``(class map, road probability)`` (H, W) from one scan (H, W) of KITTI-360 ids.
Predictor = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class DriveConfig:
    """How the loop plans.

    Attributes
    ----------
    layer : str
        One of :data:`LAYERS`.
    mode : str
        One of :data:`MODES`; ``risk`` on the lidar and GT layers plans on their masks' 0/1 risk.
    warm_start : bool
        Reuse the previous plan when it still holds.
    planner : PlannerConfig
        Hybrid A*'s options.
    rule : str
        The mask rule (:data:`~stages.planning.skeleton.MASK_RULES`).
    risk : RiskConfig
        The risk mode's bounds and costs.
    calibration : RiskCalibration or None
        Turns the model's road probability into a chance (risk mode, layer pred).
    """

    layer: str = "pred"
    mode: str = "argmax"
    warm_start: bool = True
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    rule: str = "fixed"
    risk: RiskConfig = field(default_factory=RiskConfig)
    calibration: RiskCalibration | None = None

    def __post_init__(self) -> None:
        if self.layer not in LAYERS or self.mode not in MODES or self.rule not in MASK_RULES:
            raise ValueError(f"layer must be one of {LAYERS}, mode one of {list(MODES)} and rule one of {MASK_RULES}")

    def frame_planner(self, geom: BevGeometry) -> FramePlanner:
        """The per-frame planner of the tables, with this loop's options."""
        return FramePlanner(geom, self.planner, self.mode, self.rule, self.risk, self.calibration)


@dataclass
class StepResult:
    """What one frame of the loop produced."""

    class_map: np.ndarray  # (H, W) uint8 the map planned on
    road_prob: np.ndarray | None  # (H, W) float32, pred only
    drivable: np.ndarray  # (H, W) bool, the risk mode's drivable set in that mode
    graph: SkeletonGraph
    local_goal: np.ndarray | None
    plan: PlanResult
    reused: bool
    ms: dict[str, float]  # inpaint, skeleton, plan, total


class StepPlanner(Protocol):
    """What a log replay drives (:func:`~stages.pipelines.drive.drive_file`): :class:`OnlinePlanner`,
    or any planner of one frame at a time (the reckless reference rows of
    :mod:`stages.planning.reference`)."""

    def reset(self) -> None: ...

    def step(self, scan: np.ndarray, gt: np.ndarray, goal_px: np.ndarray, world_from_ego: np.ndarray, *,
             goal_min_ahead_m: float | None = None, seen: np.ndarray | None = None) -> StepResult: ...  # fmt: skip


def reuse_previous(
    prev_path: np.ndarray, safe: np.ndarray, local_goal: np.ndarray | None, geom: BevGeometry, cfg: PlannerConfig,
    *, safe_near: np.ndarray | None = None, near_m: float = 0.0,
) -> np.ndarray | None:  # fmt: skip
    """The previous plan (already in this frame's pixels) from the car on, when it still holds
    (module docstring); None otherwise. ``safe`` is where the centres of the car's footprint
    discs may be (:func:`~stages.planning.hybrid_astar.safe_mask` for ``cfg.clearance_m``);
    ``safe_near``, when given, is where they may be within the first ``near_m`` of the plan."""
    if local_goal is None or len(prev_path) < 2:
        return None
    start = np.array(start_pose(geom))
    d = np.hypot(prev_path[:, 0] - start[0], prev_path[:, 1] - start[1])
    i = int(np.argmin(d))
    heading = abs(float(wrap_angle(prev_path[i, 2] - start[2])))
    if d[i] * geom.m_per_px > REUSE_MAX_OFFSET_M or math.degrees(heading) > REUSE_MAX_HEADING_DEG:
        return None
    rest = np.vstack([start, prev_path[i + 1 :]])
    if len(rest) < 2 or np.hypot(*(rest[-1, :2] - local_goal)) * geom.m_per_px > cfg.goal_tol_m:
        return None
    # Every pose every 0.5 px, the car's footprint discs at each, must be safe on this frame's map.
    dense = resample_path(rest, 0.5)
    if safe_near is not None:
        along_m = np.r_[0.0, np.cumsum(np.hypot(*np.diff(dense[:, :2], axis=0).T))] * geom.m_per_px
        near = along_m <= near_m
        if not poses_safe(safe_near, dense[near], cfg, geom.m_per_px):
            return None
        dense = dense[~near]
    if len(dense) and not poses_safe(safe, dense, cfg, geom.m_per_px):
        return None
    return rest


class OnlinePlanner:
    """Runs :class:`DriveConfig` frame after frame, keeping the previous plan for reuse."""

    def __init__(self, cfg: DriveConfig, geom: BevGeometry, predictor: Predictor | None = None) -> None:
        if cfg.layer == "pred" and predictor is None:
            raise ValueError("layer pred needs a predictor (a trained model)")
        self.cfg, self.geom, self.predictor = cfg, geom, predictor
        self.planner = cfg.frame_planner(geom)
        self.prev_path: np.ndarray | None = None
        self.prev_world_from_ego: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the previous plan (a jump in the drive)."""
        self.prev_path, self.prev_world_from_ego = None, None

    def step(self, scan: np.ndarray, gt: np.ndarray, goal_px: np.ndarray, world_from_ego: np.ndarray, *,
             goal_min_ahead_m: float | None = None, seen: np.ndarray | None = None) -> StepResult:  # fmt: skip
        """Plan one frame from its scan (and, for the GT layer, its aggregated map); with
        ``goal_min_ahead_m`` only waypoints that far ahead may be the local goal. ``seen``, when
        given, is what the car saw of this frame beyond its scan (the scan filled from memory,
        :mod:`stages.render.memory`): the lidar layer plans on it, and a prediction's mask keeps
        what it saw; the model still inpaints the single scan it was trained on."""
        t0 = time.perf_counter()
        road_prob = None
        seen = scan if seen is None else seen
        if self.cfg.layer == "pred":
            assert self.predictor is not None
            class_map, road_prob = self.predictor(scan)
            road_prob = np.asarray(road_prob, np.float32)
        else:
            class_map = seen if self.cfg.layer == "lidar" else gt
        t1 = time.perf_counter()
        cfg = self.cfg
        frame = Frame(class_map, cfg.layer, seen, road_prob, goal_px, goal_min_ahead_m)
        fs = self.planner.skeleton(class_map, cfg.layer, seen, with_arms=False)
        prepared = self.planner.prepare(fs, frame, with_arms=False)
        prob = prepared.problem
        t2 = time.perf_counter()
        result, reused = None, False
        if (self.planner.spec.reusable and cfg.warm_start and self.prev_path is not None
                and self.prev_world_from_ego is not None):  # fmt: skip
            cur_from_prev = np.linalg.inv(world_from_ego) @ self.prev_world_from_ego
            kept = reuse_previous(path_to_other_frame(self.prev_path, self.geom, cur_from_prev), prob.safe, prob.goal,
                                  self.geom, cfg.planner, safe_near=prepared.safe_near,
                                  near_m=prepared.near_m if prepared.safe_near is not None else 0.0)  # fmt: skip
            if kept is not None:
                length = float(np.sum(np.hypot(*np.diff(kept[:, :2], axis=0).T))) * self.geom.m_per_px
                result, reused = PlanResult(kept, True, "ok", length, 0, 0.0), True
        if result is None:
            result = prepared.solve(self.geom)
        t3 = time.perf_counter()
        self.prev_path = result.path if result.success else None
        self.prev_world_from_ego = np.asarray(world_from_ego, np.float64)
        ms = {"inpaint": 1000 * (t1 - t0), "skeleton": 1000 * (t2 - t1), "plan": 1000 * (t3 - t2),
              "total": 1000 * (t3 - t0)}  # fmt: skip
        return StepResult(class_map, road_prob, prepared.skeleton.drivable, prepared.skeleton.graph, prob.goal, result,
                          reused, ms)  # fmt: skip
