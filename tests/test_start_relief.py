"""A car never refuses to start where it stands: the start and its first metres are planned with
the clearance the car has (``stages.planning.frame.start_relief``); ``start_blocked`` means the
car's own box overlaps what is not road."""

from __future__ import annotations

import numpy as np

from stages.core import labels as L
from stages.core.geometry import BevGeometry
from stages.planning.frame import obstacle_clear, plan_problem, skeletonize_frame, solve, start_pose
from stages.planning.hybrid_astar import PlannerConfig, safe_mask

#: 0.1 m pixels: a kerb's edge where it is, to 5 cm. A disc centre's clearance is counted to the
#: nearest off-road pixel's centre, half a pixel beyond the edge: the footprint's discs (1.10 m)
#: need the edge 1.05 m off here, the box (half width 0.95 m) fits from 0.95 m.
GEOM = BevGeometry(size_px=640, m_per_px=0.1)
CFG = PlannerConfig()


def _street(right_m: float, left_m: float = 6.0) -> np.ndarray:
    """A straight street along the heading (up), its right kerb's edge ``right_m`` from the ego."""
    m = np.full((GEOM.size_px, GEOM.size_px), L.SIDEWALK, np.uint8)
    cx = GEOM.ego_px[0]
    # Pixel k covers [k - 0.5, k + 0.5): the road's last pixel ends right_m from the ego's centre.
    lo, hi = int(round(cx - left_m / GEOM.m_per_px)), int(np.floor(cx + right_m / GEOM.m_per_px + 0.5 + 1e-9))
    m[:, lo:hi] = L.ROAD
    return m


def _plan(class_map: np.ndarray, keep_off: np.ndarray | None = None):  # noqa: ANN202
    fs = skeletonize_frame(class_map, "gt", GEOM, with_arms=False)
    goal = np.array([GEOM.ego_px[0], GEOM.ego_px[1] - 40.0 / GEOM.m_per_px])  # 40 m ahead
    prob = plan_problem(fs.drivable, fs.graph, goal, GEOM, CFG, keep_off=keep_off)
    return fs, prob, solve(prob, GEOM, CFG)


def _start_in(safe: np.ndarray) -> bool:
    x, y, _ = start_pose(GEOM)
    return bool(safe[int(round(y)), int(round(x))])


def test_a_lane_one_metre_from_the_kerb_is_planned() -> None:
    street = _street(right_m=0.95)  # the box's edge on the kerb's
    fs, _, res = _plan(street)
    # The footprint's clearance (1.10 m) alone would refuse this start ...
    assert not _start_in(safe_mask(fs.drivable, CFG.clearance_m / GEOM.m_per_px))
    # ... the car's box (half width 0.95 m) fits, so it plans and drives off.
    assert res.success, res.status
    along = np.r_[0.0, np.cumsum(np.hypot(*np.diff(res.path[:, :2], axis=0).T))] * GEOM.m_per_px
    assert along[-1] > 20.0
    # Beyond the first car length the plan keeps the footprint's clearance (it moves over).
    far = res.path[along > 8.0]
    kerb_px = GEOM.ego_px[0] + 0.95 / GEOM.m_per_px
    assert np.all(kerb_px - far[:, 0] >= CFG.clearance_m / GEOM.m_per_px - 1.0)


def test_a_start_beside_a_parked_car_is_planned() -> None:
    street = _street(right_m=4.0)
    cx, cy = GEOM.ego_px
    # A parked car whose side is 1.2 m right of the ego's centre (0.25 m from its box).
    c0 = int(round(cx + 1.2 / GEOM.m_per_px))
    street[int(cy - 6 / GEOM.m_per_px) : int(cy + 6 / GEOM.m_per_px), c0 : c0 + 20] = L.CAR
    margin = PlannerConfig(obstacle_margin_m=0.2)  # the closed loop's planner at 0.4 m pixels
    keep_off = obstacle_clear((street,), GEOM, margin)
    assert keep_off is not None and not _start_in(keep_off)
    _, _, res = _plan(street, keep_off)
    assert res.success, res.status


def test_a_box_over_the_kerb_is_start_blocked() -> None:
    _, _, res = _plan(_street(right_m=0.85))  # the box (half width 0.95 m) 10 cm over the kerb
    assert not res.success and res.status == "start_blocked"
