"""One frame, one layer: drivable mask -> skeleton -> local goal -> Hybrid A* (arrays only)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from stages.core import labels as L
from stages.core.calibration import RiskCalibration
from stages.core.distance import euclidean_distance_px, nearest_within
from stages.core.footprint import box_offsets_px, box_points_px
from stages.core.geometry import CAR_LENGTH_M, BevGeometry
from stages.planning.arms import Arms, road_arms
from stages.planning.hybrid_astar import PlannerConfig, PlanResult, hybrid_astar, safe_mask, standable_mask
from stages.planning.risk import RiskConfig, RiskField, assumed_road, pixel_risk, risk_field
from stages.planning.skeleton import (
    SkeletonConfig,
    SkeletonGraph,
    component_at,
    drivable_area,
    mask_options,
    skeleton_graph,
)

#: Which closing sizes a layer gets: the sparse scan, or a dense map (GT, inpainted).
LAYER_KIND = {"lidar": "scan", "gt": "map", "pred": "map"}
#: Layers whose own known obstacles no closing, filling or ego disc may make drivable under
#: every mask rule: GT's own plans are the reference row, and the yardstick checks them
#: against GT's raw road. Under the ``fixed`` rule the scan's are kept too (the lidar layer is
#: the scan; a prediction is bounded by the scan it was made from, :func:`skeletonize_frame`).
KEEPS_OBSTACLES = frozenset({"gt"})


def layer_kind(layer: str) -> str:
    return LAYER_KIND.get(layer, "map")


def start_pose(geom: BevGeometry) -> tuple[float, float, float]:
    """The ego: image centre, heading up (theta = pi / 2)."""
    cx, cy = geom.ego_px
    return (cx, cy, math.pi / 2)


def local_goal(
    graph: SkeletonGraph,
    goal_px: np.ndarray,
    reachable: np.ndarray | None = None,
    snap_px: float = 10.0,
    min_ahead_px: float | None = None,
    ego_py: float = 0.0,
) -> np.ndarray | None:
    """The local goal: the waypoint nearest the evaluation goal (px, py), as in the paper.

    With ``reachable`` (the pixels the car's centre can reach from the start), waypoints more
    than ``snap_px`` from it are skipped and the chosen one is moved onto its nearest
    reachable pixel: an end waypoint sits at the tip of the road mask, nearer its edge than
    the car's half-width. With ``min_ahead_px``, only waypoints at least that far ahead of the
    ego (``ego_py - py``: the BEV is heading up) qualify, or, where none is, the farthest ahead.
    None when no waypoint qualifies.
    """
    if len(graph.waypoints) == 0 or not np.all(np.isfinite(goal_px)):
        return None
    wp = graph.waypoints.astype(np.float64)
    if reachable is not None:
        if not reachable.any():
            return None
        r = np.clip(np.round(wp[:, 1]).astype(int), 0, reachable.shape[0] - 1)
        c = np.clip(np.round(wp[:, 0]).astype(int), 0, reachable.shape[1] - 1)
        dist, near_r, near_c = nearest_within(reachable, r, c, snap_px)
        ok = dist <= snap_px
        if not ok.any():
            return None
        wp = np.stack([near_c, near_r], axis=1).astype(np.float64)[ok]
    if min_ahead_px is not None:
        ahead = ego_py - wp[:, 1]
        wp = wp[ahead >= min(min_ahead_px, float(ahead.max()))]
    d = np.hypot(*(wp - np.asarray(goal_px, dtype=np.float64)).T)
    return wp[int(np.argmin(d))]


@dataclass
class FrameSkeleton:
    """One frame's drivable mask (what the planner may drive), skeleton graph (where the roads
    go: the local goal's waypoints) and road arms."""

    drivable: np.ndarray  # (H, W) bool
    graph: SkeletonGraph
    arms: Arms
    #: (H, W) bool the mask the graph was traced on, when it is not ``drivable``: a prediction's
    #: road before the scan's seen obstacles were cut out of it (None: ``drivable``; the lidar
    #: and GT layers).
    topology: np.ndarray | None = None
    #: False when the graph was not traced (``skeletonize_frame(..., with_graph=False)``): the
    #: risk mode traces its own.
    traced: bool = True


def skeletonize_frame(
    class_map: np.ndarray, layer: str, geom: BevGeometry, cfg: SkeletonConfig | None = None, *,
    scan: np.ndarray | None = None, rule: str = "fixed", with_arms: bool = True, with_graph: bool = True,
    own_obstacles: bool | None = None,
) -> FrameSkeleton:  # fmt: skip
    """Drivable mask, skeleton graph and road arms (:mod:`~stages.planning.arms`) of one layer's class map.

    ``rule`` is the mask rule (:data:`~stages.planning.skeleton.MASK_RULES`). Under ``fixed``
    what the scan saw as non-road stays non-drivable: on the lidar layer the class map is the
    scan; on a prediction (``pred``) pass the ``scan`` it was made from (without it only the
    prediction's own classes count). Without ``with_arms`` the road arms (a scoring figure,
    about a third of the time) are left empty: the online loop does not need them. Without
    ``with_graph`` the skeleton is not traced either (the risk mode traces its own, on its risk
    set: :func:`risk_skeleton`). ``own_obstacles`` keeps the class map's own known non-road
    out of the closing, the hole filling and the ego disc (None: the layer's rule,
    :data:`KEEPS_OBSTACLES`; the own-obstacles study tries it on predictions).
    """
    if layer == "lidar":
        scan = class_map
    elif layer == "gt":
        scan = None  # the reference row: GT's own known obstacles, whatever one scan saw
    keep_own = layer in KEEPS_OBSTACLES if own_obstacles is None else own_obstacles
    opts = mask_options(rule, layer_kind(layer), scan, own_obstacles=keep_own)
    obstacles = opts.pop("obstacles", None)
    area = drivable_area(class_map, m_per_px=geom.m_per_px, kind=layer_kind(layer), ego_px=geom.ego_px, **opts)  # type: ignore[arg-type]
    ex, ey, search = geom.ego_px[0], geom.ego_px[1], 4.0 / geom.m_per_px
    topology = None
    if obstacles is not None:
        if layer == "pred":
            # The scan's seen obstacles notch a model's mask (a parked car's few points beside the
            # kerb, 68 pieces a frame on val, median 2 px), and the skeleton grew a twig into
            # every notch: 17.5 junction branches a frame instead of 3.7, local goals on the twigs,
            # Ours' Frechet to GT's plan 13.9 -> 20.4 px on val. Where the roads go is traced on
            # the model's mask without them; what the car may drive keeps them. The scan's own
            # mask keeps its own obstacles for both: traced without them, OL's plans failed more
            # often on val (no path in 81 of 800 frames against 43; docs/planning.md).
            topology = component_at(area, ex, ey, search_px=search)
        area = area & ~np.asarray(obstacles, bool)
    drivable = component_at(area, ex, ey, search_px=search)
    if not with_graph:
        return FrameSkeleton(drivable, SkeletonGraph.empty(drivable.shape), Arms.none(), topology, traced=False)
    graph = skeleton_graph(drivable if topology is None else topology, m_per_px=geom.m_per_px,
                           cfg=cfg or SkeletonConfig())  # fmt: skip
    arms = road_arms(drivable, geom.ego_px, geom.m_per_px) if with_arms else Arms.none()
    return FrameSkeleton(drivable, graph, arms, topology)


@dataclass
class PlanProblem:
    """Everything Hybrid A* needs for one frame and layer."""

    drivable: np.ndarray  # (H, W) bool
    safe: np.ndarray  # (H, W) bool, pixels the car's centre may occupy
    start: tuple[float, float, float]
    goal: np.ndarray | None  # local goal (px, py), None when no waypoint qualifies
    failure: str | None  # the status to record when goal is None


def obstacle_clear(
    class_maps: tuple[np.ndarray, ...], geom: BevGeometry, cfg: PlannerConfig, *, drivable: np.ndarray | None = None
) -> np.ndarray | None:
    """(H, W) bool: where a footprint disc centre keeps ``clearance_m + obstacle_margin_m`` from
    every obstacle pixel (:data:`~stages.core.labels.OBSTACLE_IDS`) of any of ``class_maps`` (H, W)
    KITTI-360 ids; None when the margin is 0 (the footprint's own clearance is all).

    ``drivable`` (H, W) bool, when given, exempts the *last* map's obstacle pixels that lie in it
    (a prediction's pixels that its own mask declared road: the ego's blind disc, small holes);
    the earlier maps' obstacles (what the scan saw) always count.
    """
    if cfg.obstacle_margin_m <= 0:
        return None
    obstacle = np.zeros(class_maps[0].shape, bool)
    for i, m in enumerate(class_maps):
        if not any(m is seen for seen in class_maps[:i]):  # the lidar layer plans on the scan itself
            own = L.IS_OBSTACLE[m]  # fancy indexing: a fresh bool array
            if drivable is not None and i == len(class_maps) - 1:
                own &= ~drivable
            obstacle |= own
    return safe_mask(~obstacle, (cfg.clearance_m + cfg.obstacle_margin_m) / geom.m_per_px)


#: How far from the start (m) the start's own clearance replaces the footprint's
#: (:func:`start_relief`): the car's length, so the whole box can leave a tight spot.
START_RELIEF_M = CAR_LENGTH_M


def start_relief(drivable: np.ndarray, safe: np.ndarray, geom: BevGeometry, cfg: PlannerConfig) -> np.ndarray | None:
    """(H, W) bool: where the footprint's disc centres may also be near the start when the start
    itself is not in ``safe`` (closer to the mask's edge than the footprint's clearance, or to an
    obstacle than its margin), so that the car can leave the place it stands in (as Nav2's Smac
    planner lets a robot leave a tight spot); None when the start is safe, or when the car's own
    box at the start covers a pixel off ``drivable`` (then it is blocked: ``start_blocked``).

    Within :data:`START_RELIEF_M` of the start, a disc centre may be where the clearance from
    the mask's edge is at least the least clearance the start's own disc centres have (less half
    a pixel for the sampling; at most the footprint's), less the outward swing of the rear disc
    on the gentlest arc, ``R - sqrt(R^2 + d^2)`` for its radius ``R`` and the disc's offset
    ``d`` (0.13 m for the default car): the planner's car turns about its box centre, so moving
    away from a kerb on its right swings its tail towards it. Beyond, ``safe`` holds as
    everywhere."""
    start = np.array([start_pose(geom)])
    m = geom.m_per_px
    need_px = cfg.clearance_m / m
    offs = np.asarray(cfg.disc_offsets_m) / m
    th = start[0, 2]
    cx = start[0, 0] + offs * math.cos(th)
    cy = start[0, 1] - offs * math.sin(th)
    h, w = drivable.shape
    r = np.clip(np.floor(cy + 0.5).astype(int), 0, h - 1)
    c = np.clip(np.floor(cx + 0.5).astype(int), 0, w - 1)
    if np.all(safe[r, c]):
        return None
    pad = int(math.ceil(need_px)) + 2
    padded = np.pad(np.asarray(drivable, bool), pad, mode="edge")
    clearance = euclidean_distance_px(padded)[pad:-pad, pad:-pad]
    turning = np.abs(cfg.curvatures())
    turning = turning[turning > 0]
    swing_m = 0.0
    if len(turning):
        radius, d = 1.0 / float(turning.min()), float(np.max(np.abs(cfg.disc_offsets_m)))
        swing_m = math.hypot(radius, d) - radius
    have_px = min(float(np.min(clearance[r, c])) - 0.5, need_px) - swing_m / m
    # The box's own points, a hair inside its outline: an edge on a pixel's border touches it.
    box = box_offsets_px(m, cfg.car_length_m, cfg.car_width_m, grid_m=m / 2) * (1.0 - 1e-6)
    bx, by = box_points_px(start, box)
    br = np.floor(by[0] + 0.5).astype(int)
    bc = np.floor(bx[0] + 0.5).astype(int)
    inside = (br >= 0) & (br < h) & (bc >= 0) & (bc < w)
    if not np.all(drivable[br[inside], bc[inside]]) or have_px < 1.0:
        return None
    yy, xx = np.mgrid[0:h, 0:w]
    near = np.hypot(xx - start[0, 0], yy - start[0, 1]) <= START_RELIEF_M / m
    return near & (clearance >= have_px)


def plan_problem(
    drivable: np.ndarray, graph: SkeletonGraph, goal_px: np.ndarray, geom: BevGeometry, cfg: PlannerConfig, *,
    snap_m: float = 6.0, safe: np.ndarray | None = None, keep_off: np.ndarray | None = None,
    min_ahead_m: float | None = None,
) -> PlanProblem:  # fmt: skip
    """Start (the ego), safe set (for ``cfg``'s footprint) and local goal (see :func:`local_goal`;
    ``min_ahead_m``: only waypoints that far ahead of the ego) of one frame. ``keep_off``
    (:func:`obstacle_clear`), when given, narrows the safe set. Near
    a start that has less clearance than the footprint asks, the start's own clearance holds
    (:func:`start_relief`): ``start_blocked`` then means the car's box overlaps what is not road.

    A local goal within :data:`~stages.core.geometry.CAR_LENGTH_M` of the start is no goal (status
    ``goal_at_start``): a map whose skeleton collapses onto the ego (every pixel road) gives no
    way to go, and a plan that never moves must not score as a success.
    """
    start = start_pose(geom)
    if safe is None:
        safe = safe_mask(drivable, cfg.clearance_m / geom.m_per_px)
    if keep_off is not None:
        safe = safe & keep_off
    relief = start_relief(drivable, safe, geom, cfg)
    if relief is not None:
        safe = safe | relief
    reachable = component_at(safe, start[0], start[1], search_px=0.0)
    # The goal is a place the car can stop on, its whole box on the road (not the tip of a road
    # that ends, where only its centre would fit).
    standable = reachable & standable_mask(safe, cfg, geom.m_per_px)
    goal = local_goal(graph, goal_px, standable if standable.any() else reachable, snap_m / geom.m_per_px,
                      None if min_ahead_m is None else min_ahead_m / geom.m_per_px, start[1])  # fmt: skip
    failure = None
    if goal is None:
        failure = (
            "no_road" if len(graph.waypoints) == 0 else ("start_blocked" if not reachable.any() else "goal_blocked")
        )
    elif math.hypot(goal[0] - start[0], goal[1] - start[1]) * geom.m_per_px < CAR_LENGTH_M:
        goal, failure = None, "goal_at_start"
    return PlanProblem(drivable, safe, start, goal, failure)


def solve(prob: PlanProblem, geom: BevGeometry, cfg: PlannerConfig, cost_map: np.ndarray | None = None, *,
          safe_near: np.ndarray | None = None, near_m: float = 0.0) -> PlanResult:  # fmt: skip
    """Hybrid A* on a :class:`PlanProblem`; a problem without a local goal is its failure status."""
    if prob.goal is None:
        return PlanResult(np.zeros((0, 3)), False, prob.failure or "no_path", math.inf, 0, 0.0)
    goal = (float(prob.goal[0]), float(prob.goal[1]))
    return hybrid_astar(prob.drivable, prob.start, goal, m_per_px=geom.m_per_px, cfg=cfg, safe=prob.safe,
                        cost_map=cost_map, safe_near=safe_near, near_m=near_m)  # fmt: skip


def risk_skeleton(
    fs: FrameSkeleton, q: np.ndarray, geom: BevGeometry, cfg: PlannerConfig, risk: RiskConfig,
    calibration: RiskCalibration | None = None, skeleton_cfg: SkeletonConfig | None = None,
    assumed: np.ndarray | None = None, with_arms: bool = True,
) -> tuple[FrameSkeleton, RiskField]:  # fmt: skip
    """The risk mode's drivable set, skeleton and arms (:mod:`stages.planning.risk`) of a frame
    whose argmax skeleton is ``fs`` and pixel risk ``q``. Where ``q`` only says what the mask
    says (0 on it, 1 off it: the lidar and GT layers) the argmax skeleton is the risk mode's too
    (traced here when ``fs`` was not)."""
    field = risk_field(q, radius_px=cfg.clearance_m / geom.m_per_px, m_per_px=geom.m_per_px, cfg=risk,
                       calibration=calibration, assumed=assumed)  # fmt: skip
    if fs.traced and np.array_equal(field.drivable, fs.drivable):
        return fs, field
    ex, ey, search = geom.ego_px[0], geom.ego_px[1], 4.0 / geom.m_per_px
    drivable = component_at(field.drivable, ex, ey, search_px=search)
    topology = None
    if fs.topology is not None:  # the seen obstacles cut out of the argmax mask, put back for the tracing
        topology = component_at(field.drivable | (fs.topology & ~fs.drivable), ex, ey, search_px=search)
    graph = skeleton_graph(drivable if topology is None else topology, m_per_px=geom.m_per_px,
                           cfg=skeleton_cfg or SkeletonConfig())  # fmt: skip
    arms = road_arms(drivable, geom.ego_px, geom.m_per_px) if with_arms else Arms.none()
    return FrameSkeleton(drivable, graph, arms, topology), field


def plan_frame(
    drivable: np.ndarray,
    graph: SkeletonGraph,
    goal_px: np.ndarray,
    geom: BevGeometry,
    cfg: PlannerConfig,
    *,
    snap_m: float = 6.0,
    cost_map: np.ndarray | None = None,
) -> tuple[np.ndarray | None, PlanResult]:
    """Plan from the ego to the local goal on the drivable mask (with an optional per-pixel
    cost map).

    Returns
    -------
    local_goal : (2,) float64 or None
        None when no waypoint qualifies (status ``no_road``, ``start_blocked`` or ``goal_blocked``).
    result : PlanResult
    """
    prob = plan_problem(drivable, graph, goal_px, geom, cfg, snap_m=snap_m)
    return prob.goal, solve(prob, geom, cfg, cost_map)


def risk_problem(
    fs: FrameSkeleton, road_prob: np.ndarray | None, goal_px: np.ndarray, geom: BevGeometry, cfg: PlannerConfig,
    risk: RiskConfig, calibration: RiskCalibration | None = None, *, scan: np.ndarray | None = None,
    with_arms: bool = True, keep_off: np.ndarray | None = None, min_ahead_m: float | None = None,
) -> tuple[FrameSkeleton, RiskField, PlanProblem]:  # fmt: skip
    """The risk mode's view of one frame whose argmax skeleton is ``fs``: its skeleton, risk field
    and planning problem (:mod:`stages.planning.risk`). ``road_prob`` is None on the lidar and GT
    layers; ``scan`` gives what is sure (the scan's own road) and what the clearance term does
    not count as room (:func:`~stages.planning.risk.assumed_road`). ``keep_off``
    (:func:`obstacle_clear`), when given, narrows both of the field's safe sets."""
    q = pixel_risk(fs.drivable, road_prob=road_prob, scan=scan, m_per_px=geom.m_per_px, calibration=calibration)
    assumed = assumed_road(scan, geom.m_per_px) if scan is not None else None
    rfs, field = risk_skeleton(fs, q, geom, cfg, risk, calibration, assumed=assumed, with_arms=with_arms)
    if keep_off is not None:
        field = replace(field, safe_near=field.safe_near & keep_off, safe_far=field.safe_far & keep_off)
    relief = start_relief(rfs.drivable, field.safe_near, geom, cfg)
    if relief is not None:
        field = replace(field, safe_near=field.safe_near | relief, safe_far=field.safe_far | relief)
    return rfs, field, plan_problem(rfs.drivable, rfs.graph, goal_px, geom, cfg, safe=field.safe_far,
                                    min_ahead_m=min_ahead_m)  # fmt: skip


def plan_frame_risk(
    fs: FrameSkeleton, road_prob: np.ndarray | None, goal_px: np.ndarray, geom: BevGeometry, cfg: PlannerConfig,
    risk: RiskConfig, calibration: RiskCalibration | None = None, *, scan: np.ndarray | None = None,
) -> tuple[FrameSkeleton, np.ndarray | None, PlanResult]:  # fmt: skip
    """The risk mode on one frame (:func:`risk_problem`), solved: its skeleton, local goal and plan."""
    rfs, field, prob = risk_problem(fs, road_prob, goal_px, geom, cfg, risk, calibration, scan=scan)
    res = solve(prob, geom, risk.planner(cfg), field.cost, safe_near=field.safe_near, near_m=risk.executed_m)
    return rfs, prob.goal, res
