"""The closed loop: the car drives its own plans through the town, and sees what it drove into.

Every ``1 / hz`` seconds (:class:`SimConfig`; 10 Hz), from the car's pose and nothing logged:

1. **sense**: cast the lidar at the pose (:class:`~stages.sim.sensor.SimSensor`, ``synth``'s sensor
   model) and rasterise its BEV; for the GT row, the scene's GT BEV at the pose
   (:meth:`~stages.sim.world.SceneRaster.gt_bev`);
2. **plan**: the navigator's target (:mod:`stages.sim.navigation`) in the BEV's pixels, then one
   step of the planner (:class:`~stages.planning.online.StepPlanner`: inpaint, mask, skeleton,
   local goal, Hybrid A*, plan reuse), exactly what ``occplan drive`` runs on a logged frame;
3. **move**: the car follows a plan with pure pursuit and its speed profile
   (:mod:`stages.sim.vehicle`), integrated in :attr:`SimConfig.substeps` substeps, and each
   substep's box is checked against the scene (:meth:`~stages.sim.world.SceneRaster.check_boxes`).

**Compute latency.** The car keeps moving while it plans: the plan made from the scan at time
``t`` is driven from ``t + latency_steps / hz`` (one period by default), and until then the car
follows the plan before it. One period is what a planner that meets the 100 ms step budget
costs; it is fixed rather than the measured time so that a row's episodes do not depend on how
busy the machine was (the measured latency is reported beside them).

**A failed plan.** When the planner fails (no road, no path, start blocked), the car brakes at
its full deceleration along its last plan and plans again next step. A local goal within a car's
length (status ``goal_at_start``: the car is at the end of the road it sees, or at its
destination) is not a failure: the car keeps its last plan, which stops at its end.

**The car's reference point** is the centre of its box, above which the lidar sits (the ego of
the BEV, as in the frames), and the kinematic bicycle of :mod:`stages.sim.vehicle` moves that
point. That is the motion model Hybrid A* plans with (arcs about the pose point, the box centred
on it), so the car can drive what it plans. A real car's rear axle is about a metre behind its box
centre: tracking a plan with it, moved back by the same, made the car turn late at every replan
(the rear point's path turns more gently than the centre's in its first metres) and run wide at
every corner of the GT oracle's episodes.

**Outcomes** (:data:`OUTCOMES`, first to happen ends the episode):

* ``reached``: the box centre within :attr:`SimConfig.reach_m` of the route's true end;
* ``collision``: the box overlaps an obstacle of the scene (:mod:`stages.sim.world`);
* ``off_road``: the box past the road by more than the yardstick's tolerance
  (:data:`~stages.core.footprint.TOLERANCE_M`) for :attr:`SimConfig.off_road_run_m` of
  driving in a row (a corner over a kerb for a moment is non-compliant distance, not an end);
* ``stuck``: less than :attr:`SimConfig.stuck_m` of movement in the last :attr:`SimConfig.stuck_s`;
* ``timeout``: more than :func:`timeout_s` of driving.

The world is static: parked cars, buildings, poles, no one else moves.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from stages.core.footprint import TOLERANCE_M
from stages.core.geometry import BevGeometry, ego_from_sensor, resample_path
from stages.metrics.registry import safely_committed, takes_the_turn
from stages.planning.online import DriveConfig, StepPlanner, StepResult
from stages.render.memory import ScanMemory
from stages.sim.episode import Episode
from stages.sim.navigation import NEAR_M, Navigator, goal_px_of
from stages.sim.scores import expert_progress_m, mean_progress_m, projected_poses, time_to_collision_s
from stages.sim.sensor import SimSensor
from stages.sim.vehicle import (
    VehicleConfig,
    VehicleState,
    bicycle_step,
    follow,
    pure_pursuit_steer,
    smooth_path,
    speed_profile,
    stitch_path,
)
from stages.sim.world import SceneRaster, box_offsets_m
from stages.synth.generate import world_from_pose
from stages.synth.town import Route

#: Per-step timings (ms): the lidar and its BEV, the scene's GT (GT row only), the planner's
#: stages, the car's move and checks, the whole step.
STEP_STAGES = ("sense", "gt", "inpaint", "skeleton", "plan", "move", "total")
#: An instruction's turn (deg, left positive), for ``takes_the_turn``.
TURN_DEG = {"straight": 0.0, "left": 90.0, "right": -90.0}
#: Poses of a plan checked against the scene for "safe" (m apart), and the box grid for it (m).
PLAN_CHECK_STEP_M = 0.4
PLAN_CHECK_GRID_M = 0.2


@dataclass(frozen=True)
class SimConfig:
    """The loop's clock and its rules (SI units; module docstring)."""

    hz: float = 10.0
    substeps: int = 5
    #: Periods (of ``1 / hz``) between a scan and the moment its plan acts on the car; meanwhile the
    #: car follows the plan before (:func:`latency_steps_of`: a measured latency in whole periods).
    latency_steps: int = 1
    reach_m: float = 5.0
    tolerance_m: float = TOLERANCE_M
    off_road_run_m: float = 2.0
    stuck_s: float = 10.0
    stuck_m: float = 1.0
    timeout_base_s: float = 20.0
    #: The timeout allows the route at this mean speed, plus the base (m/s).
    timeout_speed_m_s: float = 3.0
    #: Progress along the route counts while the car is this near it (m).
    on_route_m: float = 4.0
    #: The car farther than this from the route ends the episode (CARLA's route deviation, m).
    route_deviation_m: float = 30.0
    #: Fill each scan with those of this many seconds before (0: off; :mod:`stages.render.memory`).
    scan_memory_s: float = 0.0
    #: Drive each plan stitched onto the car and smoothed as a path
    #: (:func:`~stages.sim.vehicle.stitch_path`, :func:`~stages.sim.vehicle.smooth_path`).
    smooth: bool = True
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)

    def __post_init__(self) -> None:
        if self.hz <= 0 or self.substeps < 1 or self.latency_steps < 0:
            raise ValueError("hz must be > 0, substeps >= 1 and latency_steps >= 0")


def latency_steps_of(latency_ms: float, hz: float = 10.0) -> int:
    """A compute latency (ms) in whole periods of a ``hz`` loop, rounded up (0 ms: 0 periods)."""
    if not (math.isfinite(latency_ms) and latency_ms >= 0):
        raise ValueError(f"a latency must be a finite number of ms >= 0, not {latency_ms}")
    return int(math.ceil(round(latency_ms * hz / 1000.0, 9)))


def world_planner(cfg: DriveConfig, geom: BevGeometry) -> DriveConfig:
    """``cfg`` for a car in the world: its planner keeps half a pixel more clearance from the
    map's obstacles (:attr:`~stages.planning.hybrid_astar.PlannerConfig.obstacle_margin_m`).

    The tables score a plan on the GT raster whose pixel centres the planner checks, so there the
    footprint's own clearance is exact. The sim scores the car's box against the scene's true
    outlines, which lie up to half a pixel beyond the raster's: the GT oracle's two collisions of
    the 40-episode run at d95d817 were box edges 0.2 m inside parked cars whose pixel was road.
    Road edges and unknown pixels keep the footprint's clearance: with the margin there too, the
    box no longer fitted at the tip of a scan's short road, the local goal fell on the waypoint
    behind the car, and OL stuck in 20 of 40 episodes (8 with the margin on obstacles only)."""
    return replace(cfg, planner=replace(cfg.planner, obstacle_margin_m=geom.m_per_px / 2))


def route_curvature(heading_rad: np.ndarray, s_m: np.ndarray) -> np.ndarray:
    """(K,) signed curvature (1/m) of a route from its headings (K,) along its arc length (K,)."""
    if len(s_m) < 2:
        return np.zeros(len(s_m))
    return np.gradient(np.unwrap(np.asarray(heading_rad, np.float64)), np.asarray(s_m, np.float64))


#: Straight road for :func:`straight_speed_m_s`: no curvature over this (1/m) from
#: ``STRAIGHT_BEHIND_M`` behind to ``STRAIGHT_AHEAD_M`` ahead along the route, after ``STRAIGHT_AFTER_S``.
STRAIGHT_KAPPA = 0.01
STRAIGHT_BEHIND_M, STRAIGHT_AHEAD_M, STRAIGHT_AFTER_S = 10.0, 30.0, 5.0


def straight_speed_m_s(trail: np.ndarray, route_m: np.ndarray, route: Route) -> float:
    """The median speed (m/s) of the trail's samples (T, 5) where the route is straight around
    the car's route progress ``route_m`` (T,) (module constants); NaN where none is."""
    if len(trail) == 0:
        return float("nan")
    kappa = np.abs(route_curvature(route.heading_rad, route.s_m))
    bent_s = route.s_m[kappa > STRAIGHT_KAPPA]
    keep = trail[:, 0] >= STRAIGHT_AFTER_S
    if len(bent_s):
        lo = np.searchsorted(bent_s, route_m - STRAIGHT_BEHIND_M)
        hi = np.searchsorted(bent_s, route_m + STRAIGHT_AHEAD_M, side="right")
        keep &= hi == lo
    return float(np.median(trail[keep, 4])) if keep.any() else float("nan")


def timeout_s(cfg: SimConfig, route_length_m: float) -> float:
    """How long an episode may last (s): the route at :attr:`SimConfig.timeout_speed_m_s`, plus a base."""
    return cfg.timeout_base_s + route_length_m / cfg.timeout_speed_m_s


@dataclass
class EpisodeResult:
    """One episode: how it ended and what the car did.

    Attributes
    ----------
    trail : (T, 5) float64
        ``t_s, x_m, y_m, heading_rad, speed_m_s`` of the box centre at every step.
    step_ms : (S, len(STEP_STAGES)) float64
        The timings of each step.
    step_status : list of str
        The planner's status at each step (``ok``, ``no_path``, ...).
    step_reused, step_safe : (S,) bool
        Whether the step's plan was the previous one kept, and whether it was safe in the scene.
    turns : list of (str, float, bool, int)
        Per left or right instruction the car reached: the turn, the safe commitment distance (m),
        whether the car left the junction the way it was told, and the instruction's index (rows
        are paired by turn on it).
    plans : list of (K, 3) float64
        Each step's plan in the world (m, m, rad); (0, 3) where it failed.
    step_depth_m, step_first_violation_m : (S,) float64
        Each step's plan against the scene (:class:`PlanCheck`); None in records made by hand
        (read as no plan: NaN).
    """

    seed: int
    outcome: str
    time_s: float
    distance_m: float
    noncompliant_m: float
    route_completion: float
    route_length_m: float
    collision_label: int
    trail: np.ndarray
    step_ms: np.ndarray
    step_status: list[str]
    step_reused: np.ndarray
    step_safe: np.ndarray
    turns: list[tuple[str, float, bool, int]]
    plans: list[np.ndarray]
    step_depth_m: np.ndarray | None = None
    step_first_violation_m: np.ndarray | None = None
    #: The box's deepest point past the road over every substep (m), the runs of non-compliant
    #: driving, the mean route progress over the episode's time (m), the expert's over the same
    #: time (m; :mod:`stages.sim.scores`: ``expert_progress_m``, ``mean_progress_m``) and each
    #: step's time to collision (s, inf: none within the horizon). Defaults: records made by hand.
    max_offroad_m: float = 0.0
    offroad_events: int = 0
    progress_m: float = 0.0
    expert_progress_m: float = 0.0
    step_ttc_s: np.ndarray | None = None
    #: The median speed (m/s) where the route is straight (no curvature over 0.01 /m from 10 m
    #: behind to 30 m ahead of the car) after the first 5 s; NaN where there was none.
    straight_speed_m_s: float = float("nan")

    def step_check(self) -> tuple[np.ndarray, np.ndarray]:
        """(depth, first violation) of each step's plan, NaN where not recorded."""
        n = len(self.step_status)
        nan = np.full(n, np.nan)
        return (
            nan if self.step_depth_m is None else np.asarray(self.step_depth_m, np.float64),
            nan if self.step_first_violation_m is None else np.asarray(self.step_first_violation_m, np.float64),
        )

    def ttc(self) -> np.ndarray:
        """(S,) each step's time to collision (s), inf where not recorded."""
        n = len(self.step_status)
        return np.full(n, np.inf) if self.step_ttc_s is None else np.asarray(self.step_ttc_s, np.float64)


def centre_pose(state: VehicleState) -> np.ndarray:
    """(3,) ``x_m, y_m, heading_rad`` of the box centre (the bicycle's reference point)."""
    return np.array([state.x_m, state.y_m, state.heading_rad])


def plan_to_world(path_px: np.ndarray, world_from_ego: np.ndarray, geom: BevGeometry) -> np.ndarray:
    """(K, 3) world poses ``x_m, y_m, heading_rad`` of a plan (K, 3) ``px, py, theta`` of the
    BEV at the level ego pose (4, 4)."""
    p = np.asarray(path_px, np.float64).reshape(-1, 3)
    ego = geom.px_to_ego(p[:, :2])
    t = np.asarray(world_from_ego, np.float64)
    xy = ego @ t[:2, :2].T + t[:2, 3]
    yaw = math.atan2(t[1, 0], t[0, 0])
    return np.c_[xy, yaw + p[:, 2] - math.pi / 2]


@dataclass(frozen=True)
class PlanCheck:
    """A step's plan against the scene: the car's box along it."""

    safe: bool  # within the tolerance of the road all along, and touching no obstacle
    depth_m: float  # deepest the box goes past the road (m); NaN: no plan
    first_violation_m: float  # along the plan, its first pose past the tolerance or on an obstacle (m); inf: none


def check_plan(raster: SceneRaster, plan_world: np.ndarray, tolerance_m: float) -> PlanCheck:
    """The car's box along a world plan (K, 3) against the scene's road and obstacles."""
    if len(plan_world) == 0:
        return PlanCheck(False, float("nan"), float("nan"))
    dense = resample_path(plan_world, PLAN_CHECK_STEP_M) if len(plan_world) > 1 else plan_world
    check = raster.check_boxes(dense, box_offsets_m(grid_m=PLAN_CHECK_GRID_M))
    safe = bool(np.all(check.depth_m <= tolerance_m) and not np.any(check.obstacle))
    bad = np.flatnonzero(~(check.depth_m <= tolerance_m) | (check.obstacle > 0))
    along = np.r_[0.0, np.cumsum(np.hypot(*np.diff(dense[:, :2], axis=0).T))]
    first = float(along[bad[0]]) if len(bad) else float("inf")
    return PlanCheck(safe, float(np.max(check.depth_m)), first)


def plan_is_safe(raster: SceneRaster, plan_world: np.ndarray, tolerance_m: float) -> bool:
    """Whether the car's box along a world plan (K, 3) stays within ``tolerance_m`` of the road
    and touches no obstacle of the scene."""
    return check_plan(raster, plan_world, tolerance_m).safe


def _heading_change_deg(plan_world: np.ndarray, heading_rad: float) -> float:
    a = float(np.unwrap(np.r_[heading_rad, plan_world[:, 2]])[-1] - heading_rad)
    return math.degrees(a)


class _RouteProgress:
    """How far along the route (m) the car has got: the furthest route point within
    ``on_route_m`` of it, sought a little behind and ahead of the last one (a route that passes
    the same street twice is not skipped ahead)."""

    def __init__(self, route_xy: np.ndarray, route_s: np.ndarray, on_route_m: float) -> None:
        self.xy, self.s, self.on_route_m, self.index = route_xy, route_s, on_route_m, 0

    def update(self, xy: np.ndarray) -> None:
        s0 = self.s[self.index]
        lo = int(np.searchsorted(self.s, s0 - 10.0))
        hi = int(np.searchsorted(self.s, s0 + 20.0, side="right"))
        d = np.hypot(self.xy[lo:hi, 0] - xy[0], self.xy[lo:hi, 1] - xy[1])
        near = np.flatnonzero(d <= self.on_route_m)
        if len(near):
            self.index = max(self.index, lo + int(near[-1]))

    @property
    def s_m(self) -> float:
        return float(self.s[self.index])


def safe_commitment_m(junction_m: np.ndarray, committed: np.ndarray, decide_m: float = NEAR_M) -> float:
    """Safe commitment distance (m) to one junction, from the steps before it (in order): the
    distance to the junction at the first step of the unbroken run of safe plans that take the
    turn and that holds at the decision step, the first within ``decide_m`` of the junction; 0
    when the decision step's plan does not (or no step came that near)."""
    near = np.flatnonzero(junction_m <= decide_m)
    if len(near) == 0:
        return 0.0
    k = int(near[0])
    if not committed[k]:
        return 0.0
    first = k
    while first > 0 and committed[first - 1]:
        first -= 1
    return float(junction_m[first])


class Car:
    """The car in the world: its state, the plan it follows, and the plans it made that have not
    reached it yet (the compute latency, module docstring): a queue of ``latency_steps``."""

    def __init__(self, state: VehicleState, cfg: SimConfig) -> None:
        self.state, self.cfg = state, cfg
        self.active: np.ndarray | None = None  # (K, 2) the plan being followed
        self.profile: np.ndarray | None = None
        self.braking = False
        #: The plans made in the last ``latency_steps`` steps, oldest first (None: keep the plan).
        self.pending: deque[tuple[np.ndarray, bool] | None] = deque([None] * cfg.latency_steps)

    def take(self, made: tuple[np.ndarray, bool] | None) -> None:
        """Queue ``made`` (None: no new plan, keep the last) and adopt the plan made
        ``latency_steps`` periods ago; a failed plan brakes along the last one."""
        self.pending.append(made)
        due = self.pending.popleft()
        if due is not None:
            plan_now, ok = due
            if ok and len(plan_now) >= 2:
                # The plan as a path the car drives: joined onto where the car is now (it was made
                # a period or more ago), then smoothed (docs/sim.md, "The car").
                xy = np.array([self.state.x_m, self.state.y_m])
                self.active = smooth_path(stitch_path(plan_now[:, :2], xy)) if self.cfg.smooth else plan_now[:, :2]
                self.profile = speed_profile(self.active, self.cfg.vehicle)
                self.braking = False
            else:
                self.braking = True

    def substep(self, dt_s: float) -> None:
        vc = self.cfg.vehicle
        if self.active is None:
            self.state = bicycle_step(self.state, self.state.steer_rad, -vc.max_decel_m_s2, dt_s, vc,
                                      vc.emergency_jerk_m_s3)  # fmt: skip
        elif self.braking:
            steer, _ = pure_pursuit_steer(self.state, self.active, vc)
            self.state = bicycle_step(self.state, steer, -vc.max_decel_m_s2, dt_s, vc, vc.emergency_jerk_m_s3)
        else:
            self.state = follow(self.state, self.active, dt_s, vc, self.profile)


class Criteria:
    """How an episode ends (module docstring, "Outcomes"), as observers of the car: per substep
    reached, collision, off-road and route deviation (in that order, the first ends it), per
    step stuck and timeout; and what they count on the way (distance, non-compliant distance,
    the runs of it, the box's deepest point past the road)."""

    def __init__(self, episode: Episode, cfg: SimConfig) -> None:
        self.cfg, self.end_xy, self.route_xy = cfg, episode.route.xy[-1], episode.route.xy
        self.limit_s = timeout_s(cfg, float(episode.route.s_m[-1]))
        self.history: list[tuple[float, float, float]] = []
        self.distance_m = self.noncompliant_m = self.run_m = self.max_depth_m = 0.0
        self.offroad_events = 0
        self.collision_label = 0

    def start_step(self, t: float, pose: np.ndarray) -> None:
        self.history.append((t, pose[0], pose[1]))

    def substep(self, pose: np.ndarray, ds: float, raster: SceneRaster) -> str | None:
        self.distance_m += ds
        check = raster.check_boxes(pose[None])
        self.max_depth_m = max(self.max_depth_m, float(check.depth_m[0]))
        if float(np.hypot(*(pose[:2] - self.end_xy))) <= self.cfg.reach_m:
            return "reached"
        if check.obstacle[0]:
            self.collision_label = int(check.obstacle[0])
            return "collision"
        if check.depth_m[0] > self.cfg.tolerance_m:
            self.offroad_events += self.run_m == 0.0
            self.noncompliant_m += ds
            self.run_m += ds
        else:
            self.run_m = 0.0
        if self.run_m >= self.cfg.off_road_run_m:
            return "off_road"
        off_route = float(np.min(np.hypot(self.route_xy[:, 0] - pose[0], self.route_xy[:, 1] - pose[1])))
        return "route_deviation" if off_route > self.cfg.route_deviation_m else None

    def end_of_step(self, t: float, pose: np.ndarray) -> str | None:
        past = [h for h in self.history if h[0] <= t - self.cfg.stuck_s]
        if past and float(np.hypot(pose[0] - past[-1][1], pose[1] - past[-1][2])) < self.cfg.stuck_m:
            return "stuck"
        return "timeout" if t >= self.limit_s else None


class Recorder:
    """What an episode leaves: the trail, each step's timings, plan status, reuse and safety, the
    plans, and each step's view of the next turn (for its safe commitment)."""

    def __init__(self) -> None:
        self.trail: list[tuple[float, float, float, float, float]] = []
        self.step_ms: list[list[float]] = []
        self.statuses: list[str] = []
        self.reused: list[bool] = []
        self.safe: list[bool] = []
        self.depth: list[float] = []
        self.first_violation: list[float] = []
        self.plans: list[np.ndarray] = []
        self.turn_log: list[tuple[int, float, bool]] = []  # (instruction index, junction distance, committed)
        self.ttc: list[float] = []
        self.route_m: list[float] = []  # route progress at each trail sample

    def time_to_collision(self, raster: SceneRaster, pose: np.ndarray, speed_m_s: float) -> None:
        """This step's time to collision: the box carried forward at its speed and heading."""
        hits = raster.check_boxes(projected_poses(pose, speed_m_s)).obstacle
        self.ttc.append(time_to_collision_s(hits))

    def at(self, t: float, state: VehicleState, route_m: float) -> np.ndarray:
        pose = centre_pose(state)
        self.trail.append((t, pose[0], pose[1], pose[2], state.speed_m_s))
        self.route_m.append(route_m)
        return pose

    def timings(self, sense_ms: list[float], plan_ms: dict[str, float], move_ms: float, think_ms: float) -> None:
        """One step's row of :data:`STEP_STAGES` (ms); the total is the car's compute and its move."""
        planned = [plan_ms.get(k, 0.0) for k in ("inpaint", "skeleton", "plan")]
        self.step_ms.append([*sense_ms, *planned, move_ms, think_ms + move_ms])

    def plan(self, step: StepResult, plan_w: np.ndarray, check: PlanCheck) -> None:
        self.statuses.append(step.plan.status)
        self.reused.append(step.reused)
        self.safe.append(check.safe)
        self.depth.append(check.depth_m)
        self.first_violation.append(check.first_violation_m)
        self.plans.append(plan_w)

    def result(self, episode: Episode, outcome: str, t: float, crit: Criteria, completion: float,
               took_exit: list[bool], cfg: SimConfig) -> EpisodeResult:  # fmt: skip
        route = episode.route
        vc = cfg.vehicle
        times = np.array([row[0] for row in self.trail])
        expert = expert_progress_m(route.s_m, route_curvature(route.heading_rad, route.s_m), times,
                                   cruise_m_s=VehicleConfig().cruise_m_s,
                                   max_lateral_accel_m_s2=vc.max_lateral_accel_m_s2,
                                   max_accel_m_s2=vc.max_accel_m_s2, max_decel_m_s2=vc.max_decel_m_s2)  # fmt: skip
        ego = np.array(self.route_m)
        if outcome == "reached":
            ego[-1] = float(route.s_m[-1])
        return EpisodeResult(
            seed=episode.seed, outcome=outcome, time_s=t, distance_m=crit.distance_m,
            noncompliant_m=crit.noncompliant_m, route_completion=completion,
            route_length_m=float(episode.route.s_m[-1]), collision_label=crit.collision_label,
            trail=np.asarray(self.trail, np.float64),
            step_ms=np.asarray(self.step_ms, np.float64).reshape(-1, len(STEP_STAGES)), step_status=self.statuses,
            step_reused=np.asarray(self.reused, bool), step_safe=np.asarray(self.safe, bool),
            turns=_turn_outcomes(episode, self.turn_log, took_exit), plans=self.plans,
            step_depth_m=np.asarray(self.depth, np.float64), step_first_violation_m=np.asarray(self.first_violation),
            max_offroad_m=crit.max_depth_m, offroad_events=crit.offroad_events,
            progress_m=mean_progress_m(times, ego), expert_progress_m=mean_progress_m(times, np.asarray(expert)),
            step_ttc_s=np.asarray(self.ttc, np.float64),
            straight_speed_m_s=straight_speed_m_s(np.asarray(self.trail), ego, route),
        )  # fmt: skip


def _sense(
    sensor: SimSensor, raster: SceneRaster, geom: BevGeometry, pose: np.ndarray, seed: int, needs_gt: bool,
    memory: ScanMemory | None = None, t_s: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[float]]:  # fmt: skip
    """(scan BEV, what the car saw (the scan, or with ``memory`` the scan filled from the last
    ones; timed as sensing), GT BEV or zeros, world_from_ego, [sense ms, gt ms]) at the
    box-centre ``pose``."""
    t0 = time.perf_counter()
    world_from_pose_ = world_from_pose(pose[None, :2], pose[None, 2])[0]
    scan = sensor.scan_bev(world_from_pose_, geom, seed=seed)
    world_from_ego = ego_from_sensor(world_from_pose_ @ sensor.pose_from_velo)
    seen = memory.update(scan, world_from_ego, t_s) if memory is not None else scan
    t1 = time.perf_counter()
    gt = raster.gt_bev(world_from_ego, geom) if needs_gt else np.zeros((geom.size_px, geom.size_px), np.uint8)
    return scan, seen, gt, world_from_ego, [1000 * (t1 - t0), 1000 * (time.perf_counter() - t1)]


def _judge_plan(step: StepResult, world_from_ego: np.ndarray, raster: SceneRaster, nav: Navigator, pose: np.ndarray,
                turn: str | None, idx: int, geom: BevGeometry, cfg: SimConfig, rec: Recorder,
                episode: Episode) -> np.ndarray:  # fmt: skip
    """The step's plan in the world, scored (not the car's work: untimed): its safety in the scene,
    and whether it safely commits to the next turn by the tables' rule
    (:func:`~stages.metrics.registry.safely_committed`: compliant over the first 10 m, never more
    than 1 m past the road, ending within 4 m of the route beyond the junction: GT's exit)."""
    plan_w = plan_to_world(step.plan.path, world_from_ego, geom) if step.plan.success else np.zeros((0, 3))
    check = check_plan(raster, plan_w, cfg.tolerance_m)
    if turn is not None and turn != "straight" and nav.approach_rad is not None:
        committed = False
        if step.plan.success and len(plan_w):
            # The plan's turn is measured from the approach, not from the car's heading: the car
            # that is half-way round the corner still takes the turn.
            change = _heading_change_deg(plan_w, nav.approach_rad)
            ins = episode.instructions[idx]
            exit_xy = episode.route.xy[episode.route.s_m >= ins.at_s_m - NEAR_M]
            end_m = float(np.min(np.hypot(*(exit_xy - plan_w[-1, :2]).T))) if len(exit_xy) else math.inf
            committed = takes_the_turn(change, TURN_DEG[turn]) and safely_committed(
                check.first_violation_m, check.depth_m, end_m
            )
        rec.turn_log.append((idx, nav.junction_distance_m(pose[:2]), bool(committed)))
    rec.plan(step, plan_w, check)
    return plan_w


def _move(car: Car, crit: Criteria, progress: _RouteProgress, raster: SceneRaster, pose: np.ndarray, t: float,
          cfg: SimConfig) -> tuple[float, np.ndarray, str | None]:  # fmt: skip
    """One period of driving in :attr:`SimConfig.substeps` substeps, each judged by the criteria:
    (the clock after it, the last pose, the outcome that ended the episode or None)."""
    sub_dt = 1.0 / cfg.hz / cfg.substeps
    for _ in range(cfg.substeps):
        car.substep(sub_dt)
        t += sub_dt
        new = centre_pose(car.state)
        ds, pose = float(np.hypot(*(new[:2] - pose[:2]))), new
        progress.update(pose[:2])
        if (outcome := crit.substep(pose, ds, raster)) is not None:
            return t, pose, outcome
    return t, pose, None


def run_episode(
    episode: Episode, sensor: SimSensor, raster: SceneRaster, planner: StepPlanner, geom: BevGeometry,
    cfg: SimConfig | None = None, *, needs_gt: bool = False,
    on_step: Callable[[dict], None] | None = None,
) -> EpisodeResult:  # fmt: skip
    """Drive one episode with ``planner`` (module docstring): sense, plan, move under the
    :class:`Criteria`, record. ``needs_gt`` casts the scene's GT BEV for the planner (the GT row);
    ``on_step`` receives, per step, what a video needs."""
    cfg = cfg or SimConfig()
    car, crit, rec = Car(VehicleState(*episode.start), cfg), Criteria(episode, cfg), Recorder()
    progress = _RouteProgress(episode.route.xy, episode.route.s_m, cfg.on_route_m)
    nav = Navigator(episode, see_m=geom.half_extent_m)
    memory = ScanMemory(geom, cfg.scan_memory_s) if cfg.scan_memory_s > 0 else None
    planner.reset()
    t, outcome = 0.0, None
    while outcome is None:
        pose = rec.at(t, car.state, progress.s_m)
        crit.start_step(t, pose)
        rec.time_to_collision(raster, pose, car.state.speed_m_s)
        t0 = time.perf_counter()
        seed = episode.seed * 100003 + len(rec.trail)
        scan, seen, gt, world_from_ego, sense_ms = _sense(sensor, raster, geom, pose, seed, needs_gt, memory, t)
        target = nav.target(pose[:2], float(pose[2]))
        idx, turn = nav.next_index, nav.next_turn
        step = planner.step(scan, gt, goal_px_of(target, world_from_ego, geom), world_from_ego,
                            goal_min_ahead_m=nav.min_ahead_m, seen=seen if memory is not None else None)  # fmt: skip
        think_s = time.perf_counter() - t0  # sense and plan: the car's compute
        plan_w = _judge_plan(step, world_from_ego, raster, nav, pose, turn, idx, geom, cfg, rec, episode)
        if on_step is not None:
            on_step({"scan": scan, "step": step, "pose": pose, "world_from_ego": world_from_ego, "plan_world": plan_w,
                     "trail": np.asarray(rec.trail), "target": target, "t_s": t, "turn": turn,
                     "route_m": progress.s_m, "route_length_m": float(episode.route.s_m[-1])})  # fmt: skip
        car.take((plan_w, step.plan.success) if step.plan.success or step.plan.status != "goal_at_start" else None)
        t4 = time.perf_counter()
        t, pose, outcome = _move(car, crit, progress, raster, pose, t, cfg)
        rec.timings(sense_ms, step.ms, 1000 * (time.perf_counter() - t4), 1000 * think_s)
        outcome = outcome or crit.end_of_step(t, pose)
    rec.at(t, car.state, progress.s_m)
    completion = 1.0 if outcome == "reached" else progress.s_m / float(episode.route.s_m[-1])
    return rec.result(episode, outcome, t, crit, completion, nav.took_exit, cfg)


def _turn_outcomes(
    episode: Episode, log: list[tuple[int, float, bool]], took_exit: list[bool]
) -> list[tuple[str, float, bool, int]]:
    """Per left or right instruction the car reached (within NEAR_M of its junction): the turn,
    its safe commitment distance, whether the car left the junction along the exit, and the
    instruction's index."""
    out = []
    for i, ins in enumerate(episode.instructions):
        if ins.turn == "straight":
            continue
        rows = [(d, c) for k, d, c in log if k == i]
        if not rows or min(d for d, _ in rows) > NEAR_M:
            continue
        d = np.array([r[0] for r in rows])
        c = np.array([r[1] for r in rows])
        out.append((ins.turn, safe_commitment_m(d, c), i < len(took_exit) and took_exit[i], i))
    return out
