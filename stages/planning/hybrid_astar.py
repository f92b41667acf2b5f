"""Hybrid A* (Dolgov et al.) on a BEV free-space mask.

The search runs in a right-handed frame ``X = px, Y = -py`` so that theta is the usual CCW
angle; at the API the path is returned as ``(px, py, theta)`` with theta as in
:mod:`stages.core.geometry` (0 = image right, CCW on screen), which is the same number.

* **States** are continuous ``(x, y, theta)``; each lives in a discrete closed-set cell of
  ``cell_px`` x ``cell_px`` x ``2 pi / heading_bins``; a cell is expanded once.
* **Motion primitives**: arcs of length ``step_m`` at curvatures spread evenly over
  ``[-1/R, +1/R]`` (``n_steer`` of them) for a kinematic bicycle with minimum turning
  radius R = ``min_turn_radius_m``; forward only unless ``reverse``.
* **Collision**: every primitive is sampled every 0.5 px; a sample (a pose) is safe when the
  centre of every disc covering the car's box (``box_discs`` in a row along the heading,
  :attr:`PlannerConfig.clearance_m` each) lies inside the image on a pixel whose clearance
  (Euclidean distance transform of the free mask, the mask padded with its own edge so roads
  leaving the image are not walled in) is at least that radius (at least 1 px: the pixel
  itself must be free). The discs cover the box the yardstick checks
  (:mod:`stages.compliance`), ends and corners included.
* **Heuristic**: max(obstacle-aware 8-connected Dijkstra distance from the goal over the
  safe pixels, divided by 1.0824 -- the largest factor by which an octile grid distance
  exceeds the Euclidean one -- minus 1 px for pixel rounding; obstacle-free Dubins distance).
  With a cost map the Dijkstra distance is weighted by the smallest cost a pose there can
  have (:func:`_grid_lower_bound`), so the heuristic keeps up with the costs it bounds.
  Both are lower bounds, so the search is admissible; ``heuristic_weight`` > 1 inflates it.
  With ``reverse`` the Dubins term is replaced by the Euclidean distance (Dubins is not a
  lower bound for paths that may reverse).
* **Analytic expansion**: a Dubins path to the goal (a turn-then-straight path for a goal
  without heading) is tried every ``analytic_every`` expansions, and at every expansion once
  the heuristic is below ``analytic_near_m``; it is accepted when collision-free.
* **Goal**: within ``goal_tol_m`` (and ``goal_heading_tol_deg`` when the goal has a heading);
  the search stops after ``max_expansions`` (status ``node_limit``).

Costs are path length in pixels (reverse length times ``reverse_cost``), each arc weighted
by the mean of an optional per-pixel cost map (>= 1) along it, a pose's value being the
largest under its footprint discs' centres. An optional tighter safe set holds for the first
``near_m`` of path (the risk-aware mode's receding horizon, :mod:`stages.planning.risk`).
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass

import cv2
import numba
import numpy as np

from stages.core.catalog import PROFILE_NAMES
from stages.core.codes import STATUSES
from stages.core.distance import euclidean_distance_px
from stages.core.geometry import CAR_LENGTH_M, CAR_WIDTH_M, resample_path
from stages.planning.dubins import arc_end, dubins_point, dubins_pose

#: Indices into :data:`~stages.core.codes.STATUSES`. ``goal_at_start``: the local goal lies
#: within a car length of the start -- no plan (a path that goes nowhere would otherwise win
#: every column it is not failed on).
OK, NO_PATH, START_BLOCKED, GOAL_BLOCKED, NO_ROAD, NODE_LIMIT, GOAL_AT_START = range(7)
#: The largest factor by which an 8-connected grid distance exceeds the Euclidean one.
OCTILE_OVER_EUCLID = 1.0824


@dataclass(frozen=True)
class PlannerConfig:
    """Hybrid A* options. Lengths in metres unless the name says px."""

    min_turn_radius_m: float = 5.5
    step_m: float = 1.6
    n_steer: int = 5
    curvatures_per_m: tuple[float, ...] | None = None  # explicit set (the paper profile)
    heading_bins: int = 72
    cell_px: float = 2.0
    #: The car's footprint for collision: ``box_discs`` discs in a row along the heading that
    #: cover its ``car_length_m`` x ``car_width_m`` box (4: radius 1.10 m at -1.69, -0.56, +0.56,
    #: +1.69 m for the 4.5 x 1.9 m car the yardstick checks; 3 discs of 1.21 m left the ego
    #: unable to start beside a parked car 1.2 m off); 0 discs: a point at the pose, widened by
    #: ``half_width_m`` (the paper's point robot has 0).
    box_discs: int = 4
    car_length_m: float = CAR_LENGTH_M
    car_width_m: float = CAR_WIDTH_M
    half_width_m: float = 1.0
    #: Clearance beyond the footprint's from pixels of obstacles (m; :data:`~stages.core.labels.OBSTACLE_IDS`),
    #: for a planner facing the world rather than a raster: a BEV's outline of an object lies up
    #: to half a pixel inside the object, and the discs keep their clearance from pixel centres.
    #: Road edges and unknown pixels keep the footprint's clearance (the yardstick's tolerance
    #: absorbs half a pixel there). 0 where plans are scored on the same raster (the tables);
    #: ``occplan sim`` plans with half a pixel (``stages.sim.loop.world_planner``).
    obstacle_margin_m: float = 0.0
    goal_tol_m: float = 2.0  # the box must fit at the goal too: 1.0 m failed 7 of 111 val scans (2.0: 2)
    goal_heading_tol_deg: float = 15.0
    reverse: bool = False
    reverse_cost: float = 2.0
    heuristic: str = "dijkstra_dubins"  # or "euclidean"
    heuristic_weight: float = 1.0
    analytic: bool = True
    analytic_every: int = 5
    analytic_near_m: float = 15.0
    max_expansions: int = 30_000
    path_spacing_m: float = 0.8

    @property
    def clearance_m(self) -> float:
        """The clearance every disc centre needs (m): the covering discs' radius."""
        if self.box_discs <= 0:
            return self.half_width_m
        return math.hypot(self.car_length_m / (2 * self.box_discs), self.car_width_m / 2)

    @property
    def disc_offsets_m(self) -> tuple[float, ...]:
        """Where the discs' centres sit along the heading, from the pose (m)."""
        if self.box_discs <= 0:
            return (0.0,)
        n, length = self.box_discs, self.car_length_m
        return tuple((i + 0.5) * length / n - length / 2 for i in range(n))

    def curvatures(self) -> np.ndarray:
        if self.curvatures_per_m is not None:
            return np.asarray(self.curvatures_per_m, dtype=np.float64)
        return np.linspace(-1.0, 1.0, self.n_steer) / self.min_turn_radius_m


def paper_profile(m_per_px: float) -> PlannerConfig:
    """The authors' constants: steering {0, +-1, +-1.2} deg on a 1 px wheelbase, 10 px steps,
    25 px goal radius, 10,000 nodes, Euclidean heuristic, no analytic expansion, no vehicle width.
    (occplan still checks every primitive along its length, which the original did not.)"""
    wheelbase_px = 1.0
    kappa_per_px = [math.tan(math.radians(d)) / wheelbase_px for d in (-1.2, -1.0, 0.0, 1.0, 1.2)]
    return PlannerConfig(
        min_turn_radius_m=m_per_px / max(abs(k) for k in kappa_per_px),
        step_m=10 * m_per_px,
        curvatures_per_m=tuple(k / m_per_px for k in kappa_per_px),
        goal_tol_m=25 * m_per_px,
        max_expansions=10_000,
        heuristic="euclidean",
        analytic=False,
        box_discs=0,
        half_width_m=0.0,
        cell_px=5.0,
    )


PROFILES = PROFILE_NAMES


def profile_config(profile: str, m_per_px: float) -> PlannerConfig:
    """The :class:`PlannerConfig` of a named profile (:data:`PROFILES`) at a BEV resolution.

    Change single fields of the result with :func:`dataclasses.replace`.
    """
    if profile == "default":
        return PlannerConfig()
    if profile == "paper":
        return paper_profile(m_per_px)
    raise ValueError(f"unknown planner profile {profile!r}; choose from {', '.join(PROFILES)}")


@dataclass
class PlanResult:
    """Outcome of one plan.

    Attributes
    ----------
    path
        (K, 3) float64 ``px, py, theta`` (rad), spaced ``path_spacing_m`` apart; start
        pose first. Empty (0, 3) when the plan failed.
    success
        whether a path reached the goal.
    status
        one of :data:`STATUSES`.
    cost
        path length in metres (reverse weighted), inf on failure.
    expansions
        nodes expanded.
    ms
        wall time of the call.
    """

    path: np.ndarray
    success: bool
    status: str
    cost: float
    expansions: int
    ms: float


# ----------------------------------------------------------------- compiled parts


@numba.njit(cache=True)
def _heap_push(hf, hi, n, f, i):  # noqa: ANN001, ANN202
    k = n
    hf[k] = f
    hi[k] = i
    while k > 0:
        p = (k - 1) >> 1
        if hf[p] <= hf[k]:
            break
        hf[p], hf[k] = hf[k], hf[p]
        hi[p], hi[k] = hi[k], hi[p]
        k = p
    return n + 1


@numba.njit(cache=True)
def _heap_pop(hf, hi, n):  # noqa: ANN001, ANN202
    top = hi[0]
    n -= 1
    hf[0] = hf[n]
    hi[0] = hi[n]
    k = 0
    while True:
        a = 2 * k + 1
        if a >= n:
            break
        b = a + 1
        c = b if b < n and hf[b] < hf[a] else a
        if hf[k] <= hf[c]:
            break
        hf[c], hf[k] = hf[k], hf[c]
        hi[c], hi[k] = hi[k], hi[c]
        k = c
    return top, n


@numba.njit(cache=True)
def dijkstra_from(safe, gr, gc, weight):  # noqa: ANN001, ANN201
    """8-connected grid distance (px) from pixel (gr, gc) over ``safe`` pixels; inf elsewhere.

    Each step costs its length times the smaller ``weight`` of its two pixels (``weight`` of
    shape (1, 1): unit weight)."""
    unit = weight.shape[0] == 1
    h, w = safe.shape
    dist = np.full((h, w), np.inf)
    if not safe[gr, gc]:
        return dist
    hf = np.empty(h * w * 8 + 1)
    hi = np.empty(h * w * 8 + 1, np.int64)
    n = _heap_push(hf, hi, 0, 0.0, gr * w + gc)
    dist[gr, gc] = 0.0
    diag = math.sqrt(2.0)
    while n > 0:
        d = hf[0]
        idx, n = _heap_pop(hf, hi, n)
        r, c = idx // w, idx % w
        if d > dist[r, c]:
            continue
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                if dr == 0 and dc == 0:
                    continue
                r2, c2 = r + dr, c + dc
                if 0 <= r2 < h and 0 <= c2 < w and safe[r2, c2]:
                    step = diag if dr != 0 and dc != 0 else 1.0
                    nd = d + (step if unit else step * min(weight[r, c], weight[r2, c2]))
                    if nd < dist[r2, c2]:
                        dist[r2, c2] = nd
                        n = _heap_push(hf, hi, n, nd, r2 * w + c2)
    return dist


@numba.njit(cache=True)
def _safe_at(safe, x, y):  # noqa: ANN001, ANN202
    c = int(math.floor(x + 0.5))
    r = int(math.floor(-y + 0.5))
    h, w = safe.shape
    return 0 <= r < h and 0 <= c < w and safe[r, c]


@numba.njit(cache=True)
def _pose_safe(safe, offs, x, y, th):  # noqa: ANN001, ANN202
    """The pose is in the image and every disc centre of the car's footprint (``offs``: px
    along the heading) is safe; a disc centre beyond the border takes the border pixel's
    answer (the mask continues its edge, as the clearance does: a car nosing out of the view
    along a road is not off it)."""
    if not _safe_at(safe, x, y):
        return False
    h, w = safe.shape
    ct, st = math.cos(th), math.sin(th)
    for k in range(offs.shape[0]):
        c = min(max(int(math.floor(x + offs[k] * ct + 0.5)), 0), w - 1)
        r = min(max(int(math.floor(-(y + offs[k] * st) + 0.5)), 0), h - 1)
        if not safe[r, c]:
            return False
    return True


@numba.njit(cache=True)
def _pose_cost(cost_map, offs, x, y, th):  # noqa: ANN001, ANN202
    """The largest ``cost_map`` value under the centres of the car's footprint discs (the
    border's value beyond it): a pose costs what its worst disc costs, not its centre line."""
    h, w = cost_map.shape
    ct, st = math.cos(th), math.sin(th)
    worst = 0.0
    for k in range(offs.shape[0]):
        c = min(max(int(math.floor(x + offs[k] * ct + 0.5)), 0), w - 1)
        r = min(max(int(math.floor(-(y + offs[k] * st) + 0.5)), 0), h - 1)
        worst = max(worst, cost_map[r, c])
    return worst


@numba.njit(cache=True)
def _arc_cost(safe_near, safe, offs, cost_map, x, y, th, kappa, s, s0, horizon):  # noqa: ANN001, ANN202
    """Mean pose cost (:func:`_pose_cost`) over an arc sampled every 0.5 px, or -1 when a sample
    is unsafe: on ``safe_near`` while the path length so far (``s0`` plus the sample's, px) is
    within ``horizon``, on ``safe`` beyond (``cost_map`` of shape (1, 1) means unit cost)."""
    n = max(1, int(math.ceil(abs(s) / 0.5)))
    unit = cost_map.shape[0] == 1
    total = 0.0
    for i in range(1, n + 1):
        xi, yi, thi = arc_end(x, y, th, kappa, s * i / n)
        mask = safe_near if s0 + abs(s) * i / n <= horizon else safe
        if not _pose_safe(mask, offs, xi, yi, thi):
            return -1.0
        total += 1.0 if unit else _pose_cost(cost_map, offs, xi, yi, thi)
    return total / n


@numba.njit(cache=True)
def _segs_cost(safe_near, safe, offs, cost_map, x, y, th, segs, s0, horizon):  # noqa: ANN001, ANN202
    """Cost (length x mean cost) of a Dubins shot's segments from path length ``s0``, or -1
    when one is unsafe."""
    total = 0.0
    for i in range(segs.shape[0]):
        if segs[i, 1] <= 0.0:
            continue
        c = _arc_cost(safe_near, safe, offs, cost_map, x, y, th, segs[i, 0], segs[i, 1], s0, horizon)
        if c < 0.0:
            return -1.0
        total += c * segs[i, 1]
        s0 += segs[i, 1]
        x, y, th = arc_end(x, y, th, segs[i, 0], segs[i, 1])
    return total


@numba.njit(cache=True)
def _h_value(h2d, x, y, th, gx, gy, gth, has_gth, radius, use_dubins, segs):  # noqa: ANN001, ANN202
    c = int(math.floor(x + 0.5))
    r = int(math.floor(-y + 0.5))
    h, w = h2d.shape
    if not (0 <= r < h and 0 <= c < w):
        return np.inf
    lower = h2d[r, c]  # the grid's lower bound on the cost to go (hybrid_astar computes it)
    if not np.isfinite(lower):
        return np.inf
    euclid = math.hypot(gx - x, gy - y)
    free = euclid
    if use_dubins:
        dl = (
            dubins_pose(x, y, th, gx, gy, gth, radius, segs)
            if has_gth
            else dubins_point(x, y, th, gx, gy, radius, segs)
        )
        if np.isfinite(dl):
            free = dl
    return max(lower, free)


@numba.njit(cache=True)
def _search(  # noqa: ANN201, PLR0913
    safe_near,
    horizon,
    safe,
    offs,
    cost_map,
    h2d,
    sx,
    sy,
    sth,
    gx,
    gy,
    gth,
    has_gth,
    curv,
    step,
    allow_reverse,
    reverse_cost,
    cell,
    n_hb,
    goal_tol,
    goal_htol,
    radius,
    use_dubins,
    weight,
    analytic,
    every,
    near,
    max_exp,
    queue_shots,
):  # noqa: ANN001
    h, w = safe.shape
    ncx = int(w / cell) + 2
    ncy = int(h / cell) + 2
    best = np.full(ncx * ncy * n_hb, np.inf)
    closed = np.zeros(ncx * ncy * n_hb, np.bool_)
    n_dir = 2 if allow_reverse else 1
    cap = max_exp * curv.shape[0] * n_dir + 2
    # One row per node: x, y, theta, g (cost so far), parent, curvature and length of its arc,
    # path length from the start (px; which safe set its next arcs are checked on).
    nodes = np.empty((cap, 8))
    hf = np.empty(cap)
    hi = np.empty(cap, np.int64)
    segs = np.zeros((3, 2))
    shot = np.zeros((3, 2))
    # With a cost map a collision-free shot is not the cheapest way to the goal: it becomes a
    # goal candidate in the queue at its true cost, and the search ends when one is popped.
    shot_of = np.full(cap if queue_shots else 1, -1, np.int64)
    shot_store = np.zeros((max_exp + 2 if queue_shots else 1, 3, 2))
    n_shots = 0
    nodes[0, 0], nodes[0, 1], nodes[0, 2], nodes[0, 3], nodes[0, 4], nodes[0, 5], nodes[0, 6], nodes[0, 7] = (
        sx,
        sy,
        sth,
        0.0,
        -1,
        0.0,
        0.0,
        0.0,
    )
    count = 1
    h0 = _h_value(h2d, sx, sy, sth, gx, gy, gth, has_gth, radius, use_dubins, segs)
    n_heap = _heap_push(hf, hi, 0, weight * h0, 0)
    expansions = 0
    two_pi = 2.0 * math.pi
    while n_heap > 0:
        node, n_heap = _heap_pop(hf, hi, n_heap)
        if queue_shots and shot_of[node] >= 0:
            return OK, int(nodes[node, 4]), expansions, nodes[:count], shot_store[shot_of[node]], True
        x, y, th = nodes[node, 0], nodes[node, 1], nodes[node, 2]
        hb = int(math.floor(((th % two_pi) / two_pi) * n_hb)) % n_hb
        key = (int(math.floor(-y / cell)) * ncx + int(math.floor(x / cell))) * n_hb + hb
        if closed[key]:
            continue
        closed[key] = True
        expansions += 1
        dth = abs(((th - gth + math.pi) % two_pi) - math.pi)
        if math.hypot(x - gx, y - gy) <= goal_tol and (not has_gth or dth <= goal_htol):
            return OK, node, expansions, nodes[:count], shot, False
        if expansions > max_exp:
            return NODE_LIMIT, -1, expansions, nodes[:count], shot, False
        if analytic:
            hnode = _h_value(h2d, x, y, th, gx, gy, gth, has_gth, radius, use_dubins, segs)
            if expansions % every == 0 or hnode < near:
                if has_gth:
                    length = dubins_pose(x, y, th, gx, gy, gth, radius, shot)
                else:
                    length = dubins_point(x, y, th, gx, gy, radius, shot)
                s_here = nodes[node, 7]
                shot_cost = (_segs_cost(safe_near, safe, offs, cost_map, x, y, th, shot, s_here, horizon)
                             if np.isfinite(length) else -1.0)  # fmt: skip
                if shot_cost >= 0.0 and not queue_shots:
                    return OK, node, expansions, nodes[:count], shot, True
                if shot_cost >= 0.0:
                    nodes[count, 0], nodes[count, 1], nodes[count, 2] = gx, gy, gth
                    nodes[count, 3], nodes[count, 4], nodes[count, 5], nodes[count, 6] = (
                        nodes[node, 3] + shot_cost, node, 0.0, 0.0)  # fmt: skip
                    nodes[count, 7] = s_here + length
                    shot_store[n_shots] = shot
                    shot_of[count] = n_shots
                    n_heap = _heap_push(hf, hi, n_heap, nodes[count, 3], count)
                    n_shots += 1
                    count += 1
        for d in range(n_dir):
            s = step if d == 0 else -step
            for k in range(curv.shape[0]):
                kap = curv[k]
                mean_cost = _arc_cost(safe_near, safe, offs, cost_map, x, y, th, kap, s, nodes[node, 7], horizon)
                if mean_cost < 0.0:
                    continue
                cost = step * mean_cost * (1.0 if d == 0 else reverse_cost)
                x2, y2, th2 = arc_end(x, y, th, kap, s)
                hb2 = int(math.floor(((th2 % two_pi) / two_pi) * n_hb)) % n_hb
                cx2 = int(math.floor(x2 / cell))
                cy2 = int(math.floor(-y2 / cell))
                if cx2 < 0 or cy2 < 0 or cx2 >= ncx or cy2 >= ncy:
                    continue
                key2 = (cy2 * ncx + cx2) * n_hb + hb2
                if closed[key2]:
                    continue
                g2 = nodes[node, 3] + cost
                if g2 >= best[key2]:
                    continue
                h2 = _h_value(h2d, x2, y2, th2, gx, gy, gth, has_gth, radius, use_dubins, segs)
                if not np.isfinite(h2):
                    continue
                best[key2] = g2
                nodes[count, 0], nodes[count, 1], nodes[count, 2], nodes[count, 3] = x2, y2, th2, g2
                nodes[count, 4], nodes[count, 5], nodes[count, 6] = node, kap, s
                nodes[count, 7] = nodes[node, 7] + step
                n_heap = _heap_push(hf, hi, n_heap, g2 + weight * h2, count)
                count += 1
    return NO_PATH, -1, expansions, nodes[:count], shot, False


# ----------------------------------------------------------------- public API


def _grid_lower_bound(safe: np.ndarray, gr: int, gc: int, costs: np.ndarray, offs: np.ndarray) -> np.ndarray:
    """(H, W) lower bound (px of cost) on the cost from each pixel's pose to the goal pixel.

    Unit cost: the 8-connected grid distance over ``safe`` divided by :data:`OCTILE_OVER_EUCLID`,
    minus 1 px for the rounding of both ends to pixels. With a cost map, a pose costs the largest
    value under its footprint discs' centres, all within ``max |offs|`` (+ 1 px of rounding) of
    its own pixel, so it costs at least the smallest value in that square: the grid distance is
    weighted by that minimum filter (each step by the smaller of its two pixels'), and the
    rounding slack grows by the largest weight.
    """
    if costs.shape[0] == 1:
        grid = dijkstra_from(safe, gr, gc, costs)
        return np.maximum(grid / OCTILE_OVER_EUCLID - 1.0, 0.0)
    k = 2 * (int(math.ceil(float(np.max(np.abs(offs))))) + 1) + 1
    floor = cv2.erode(costs.astype(np.float32), np.ones((k, k), np.uint8), borderType=cv2.BORDER_REPLICATE)
    grid = dijkstra_from(safe, gr, gc, floor.astype(np.float64))
    return np.maximum(grid / OCTILE_OVER_EUCLID - float(floor.max()), 0.0)


def safe_mask(free: np.ndarray, margin_px: float) -> np.ndarray:
    """Pixels whose clearance (EDT, edge-padded) is at least ``max(margin_px, 1)``."""
    pad = int(math.ceil(margin_px)) + 2
    padded = np.pad(free.astype(bool), pad, mode="edge")
    clearance = euclidean_distance_px(padded)[pad:-pad, pad:-pad]
    return clearance >= max(margin_px, 1.0)


def nearest_shift_px(dx: float, dy: float) -> tuple[int, int]:
    """The whole-pixel shift ``(sx, sy)`` that OpenCV's nearest-neighbour ``warpAffine`` applies
    when it samples an image at ``(c + dx, r + dy)``: its fixed-point rounding, read off a probe
    image rather than re-derived (a translation moves every pixel by the same whole pixels)."""
    k = int(math.ceil(max(abs(dx), abs(dy)))) + 2  # the probe's centre, beyond any shift
    n = 2 * k + 1
    probe = np.arange(n * n, dtype=np.float32).reshape(n, n)  # each pixel's own index, exact in float32
    moved = cv2.warpAffine(probe, np.array([[1.0, 0.0, -dx], [0.0, 1.0, -dy]]), (n, n), flags=cv2.INTER_NEAREST,
                           borderMode=cv2.BORDER_REPLICATE)  # fmt: skip
    r, c = divmod(int(moved[k, k]), n)
    return c - k, r - k


@functools.lru_cache(maxsize=64)
def _heading_shifts(offs_px: tuple[float, ...], n_headings: int) -> tuple[frozenset[tuple[int, int]], ...]:
    """Per heading of half a turn (the discs are symmetric), the distinct whole-pixel shifts of
    the discs at ``offs_px`` along it (:func:`nearest_shift_px`)."""
    return tuple(
        frozenset(nearest_shift_px(off * math.cos(theta), -off * math.sin(theta)) for off in offs_px)
        for theta in np.arange(n_headings) * (math.pi / n_headings)
    )


def standable_mask(safe: np.ndarray, cfg: PlannerConfig, m_per_px: float, n_headings: int = 16) -> np.ndarray:
    """(H, W) bool: pixels of ``safe`` where the car's footprint discs all fit for at least one
    of ``n_headings`` headings (a goal the car's centre can stop on with its nose on the road:
    at the tip of a road that ends, 2.7 m short of it for the default car).

    A disc at offset ``off`` along heading ``theta`` needs ``safe`` at ``(c + dx, r + dy)``,
    rounded to the nearest pixel as OpenCV's nearest-neighbour warp rounds it
    (:func:`nearest_shift_px`), the image continued by its edge. Every such sample is a view
    into the edge-padded mask: 3x faster than warping the mask once per heading and disc.
    """
    offs = tuple(o / m_per_px for o in cfg.disc_offsets_m if o != 0.0)
    if not offs:
        return safe.copy()
    h, w = safe.shape
    shifts = _heading_shifts(offs, n_headings)
    pad = max(max(abs(sx), abs(sy)) for heading in shifts for sx, sy in heading)
    padded = np.pad(np.asarray(safe, bool), pad, mode="edge")
    out = np.zeros((h, w), bool)
    for heading in shifts:
        fits = safe.copy()
        for sx, sy in heading:
            fits &= padded[pad + sy : pad + sy + h, pad + sx : pad + sx + w]
        out |= fits
    return out


def poses_safe(safe: np.ndarray, poses_px: np.ndarray, cfg: PlannerConfig, m_per_px: float) -> bool:
    """Whether the car's footprint discs (:attr:`PlannerConfig.disc_offsets_m`) are on ``safe``
    (its :func:`safe_mask` for ``cfg.clearance_m``) at every pose ``px, py, theta`` (K, 3)."""
    poses = np.asarray(poses_px, dtype=np.float64).reshape(-1, 3)
    h, w = safe.shape
    c, r = np.floor(poses[:, 0] + 0.5).astype(int), np.floor(poses[:, 1] + 0.5).astype(int)
    if not ((c >= 0) & (c < w) & (r >= 0) & (r < h)).all():
        return False
    for off in np.asarray(cfg.disc_offsets_m) / m_per_px:  # beyond the border: the border's answer
        x = poses[:, 0] + off * np.cos(poses[:, 2])
        y = poses[:, 1] - off * np.sin(poses[:, 2])  # image rows grow downwards
        c = np.clip(np.floor(x + 0.5).astype(int), 0, w - 1)
        r = np.clip(np.floor(y + 0.5).astype(int), 0, h - 1)
        if not safe[r, c].all():
            return False
    return True


def _sample_segments(x: float, y: float, th: float, segs: list[tuple[float, float]]) -> np.ndarray:
    pts = [(x, y, th)]
    for kappa, s in segs:
        n = max(1, int(math.ceil(abs(s) / 0.25)))
        for i in range(1, n + 1):
            pts.append(arc_end(x, y, th, kappa, s * i / n))
        x, y, th = arc_end(x, y, th, kappa, s)
    return np.array(pts)


def hybrid_astar(
    free: np.ndarray,
    start: tuple[float, float, float],
    goal: tuple[float, float] | tuple[float, float, float],
    *,
    m_per_px: float,
    cfg: PlannerConfig = PlannerConfig(),  # noqa: B008 (frozen)
    safe: np.ndarray | None = None,
    cost_map: np.ndarray | None = None,
    safe_near: np.ndarray | None = None,
    near_m: float = 0.0,
) -> PlanResult:
    """Plan a curvature-bounded path on a BEV free-space mask.

    Parameters
    ----------
    free : (H, W) bool
        True where the car may drive (e.g. the closed road mask).
    start : (px, py, theta)
        Pixels and radians (theta 0 = image right, CCW on screen).
    goal : (px, py) or (px, py, theta)
        The goal position, optionally with a heading.
    m_per_px : float
        Metres per pixel.
    cfg : PlannerConfig
        Planner options (:func:`profile_config` gives the named profiles).
    safe : (H, W) bool, optional
        :func:`safe_mask` of ``free`` for ``cfg.clearance_m``, when the caller has it.
    cost_map : (H, W) float, optional
        Cost of a pose per pixel of path, at least 1, read at the centres of the car's
        footprint discs (a pose costs its worst disc's value; the risk-aware mode,
        :mod:`stages.planning.risk`); None: the cost is the path's length. The heuristic stays
        the unit-cost one, a lower bound since every cost is >= 1.
    safe_near : (H, W) bool, optional
        A tighter safe set for the first ``near_m`` metres of path (the receding horizon of
        the risk-aware mode: what the car drives before it replans); None: ``safe`` all along.

    Returns
    -------
    PlanResult
        A failure is a status, never an exception.
    """
    t0 = time.perf_counter()
    free = np.asarray(free, dtype=bool)

    def fail(status: int, expansions: int = 0) -> PlanResult:
        return PlanResult(
            np.zeros((0, 3)), False, STATUSES[status], math.inf, expansions, 1000 * (time.perf_counter() - t0)
        )

    if not free.any():
        return fail(NO_ROAD)
    if not (np.all(np.isfinite(start)) and np.all(np.isfinite(goal))):
        return fail(NO_PATH)
    if safe is None:
        safe = safe_mask(free, cfg.clearance_m / m_per_px)
    offs = np.asarray(cfg.disc_offsets_m, dtype=np.float64) / m_per_px
    h, w = free.shape
    sx, sy, sth = float(start[0]), -float(start[1]), float(start[2])
    has_gth = len(goal) == 3
    gx, gy = float(goal[0]), -float(goal[1])
    gth = float(goal[2]) if has_gth else 0.0  # type: ignore[misc]
    horizon_px = near_m / m_per_px if safe_near is not None else -1.0
    near = np.asarray(safe_near, dtype=bool) if safe_near is not None else safe
    if not _pose_safe(near if horizon_px >= 0 else safe, offs, sx, sy, sth):
        return fail(START_BLOCKED)
    goal_tol_px = cfg.goal_tol_m / m_per_px
    gr, gc = int(math.floor(-gy + 0.5)), int(math.floor(gx + 0.5))
    if not (0 <= gr < h and 0 <= gc < w) or not safe[gr, gc]:
        # Snap the goal to the nearest safe pixel within the goal tolerance.
        rr, cc = np.nonzero(safe)
        if len(rr) == 0:
            return fail(GOAL_BLOCKED)
        d = np.hypot(cc - gx, rr + gy)
        k = int(np.argmin(d))
        if d[k] > goal_tol_px:
            return fail(GOAL_BLOCKED)
        gr, gc = int(rr[k]), int(cc[k])
        gx, gy = float(gc), -float(gr)
        goal_tol_px = max(goal_tol_px - float(d[k]), 0.5)
    use_grid = cfg.heuristic == "dijkstra_dubins"
    costs = np.ones((1, 1)) if cost_map is None else np.ascontiguousarray(np.maximum(cost_map, 1.0), np.float64)
    h2d = _grid_lower_bound(safe, gr, gc, costs, offs) if use_grid else np.zeros((h, w))
    sr, sc = int(math.floor(-sy + 0.5)), int(math.floor(sx + 0.5))
    if not np.isfinite(h2d[sr, sc]):
        return fail(NO_PATH)
    radius_px = cfg.min_turn_radius_m / m_per_px
    status, node, exps, nodes, shot, used_shot = _search(
        near, horizon_px, safe, offs, costs, h2d, sx, sy, sth, gx, gy, gth, has_gth, cfg.curvatures() * m_per_px,
        cfg.step_m / m_per_px,
        cfg.reverse, cfg.reverse_cost, cfg.cell_px, cfg.heading_bins, goal_tol_px,
        math.radians(cfg.goal_heading_tol_deg), radius_px, use_grid and not cfg.reverse, cfg.heuristic_weight,
        cfg.analytic, max(1, cfg.analytic_every), cfg.analytic_near_m / m_per_px, cfg.max_expansions,
        cost_map is not None,
    )  # fmt: skip
    if status != OK:
        return fail(status, int(exps))
    chain = []
    k = int(node)
    while k > 0:
        chain.append((float(nodes[k, 5]), float(nodes[k, 6])))
        k = int(nodes[k, 4])
    segs = chain[::-1]
    cost_px = float(nodes[int(node), 3])
    if used_shot:
        segs += [(float(a), float(b)) for a, b in shot if b > 0]
        last = nodes[int(node)]
        cost_px += float(_segs_cost(near, safe, offs, costs, float(last[0]), float(last[1]), float(last[2]), shot,
                                    float(last[7]), horizon_px))  # fmt: skip
    dense = _sample_segments(sx, sy, sth, segs)
    path = resample_path(dense, cfg.path_spacing_m / m_per_px)
    # The search checks arcs every 0.5 px, which can step over the corner of an unsafe pixel,
    # and the reported path is sampled elsewhere. Never report a success the margin does not
    # hold for (hypothesis found such a map, seed 615): check every point handed out.
    along = np.r_[0.0, np.cumsum(np.hypot(*np.diff(path[:, :2], axis=0).T))]
    if not all(_pose_safe(near if a <= horizon_px else safe, offs, float(x), float(y), float(t))
               for (x, y, t), a in zip(path, along, strict=True)):  # fmt: skip
        return fail(NO_PATH, int(exps))
    out = np.stack([path[:, 0], -path[:, 1], (path[:, 2] + math.pi) % (2 * math.pi) - math.pi], axis=1)
    return PlanResult(out, True, "ok", cost_px * m_per_px, int(exps), 1000 * (time.perf_counter() - t0))
