"""The yardstick's own reference does not move under motions that mean nothing: GT against GT
shifted, turned, pooled and scaled keeps its branch F1 at the targets (issue 23), and GT's own
plan stays put. Maps: hand-made streets with ragged kerbs, parked cars and a ragged border,
and a town-like block grid with unknown patches (GT knows about a third of a real view)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from stages.core import labels as L
from stages.metrics.invariance import MOTIONS, Motion, branch_f1_under, plan_shift_m
from stages.planning.hybrid_astar import PlannerConfig
from tests.test_arms import GEOM, cross, parked_cars, ragged, ragged_border, straight, t_junction, y_fork


def _grid_town(seed: int) -> np.ndarray:
    """Streets on a jittered grid about the ego, buildings between, cars along kerbs, and
    unknown blobs where a drive would not have seen (class 0)."""
    rng = np.random.default_rng(seed)
    m = np.full((256, 256), L.BUILDING, np.uint8)
    for k in range(-1, 3):
        x = int(128 + 100 * k - rng.integers(-15, 15))
        y = int(128 + 90 * k - rng.integers(-15, 15) - 60)
        w = int(rng.integers(16, 24))
        cv2.line(m, (x, 0), (x + int(rng.integers(-30, 30)), 255), int(L.SIDEWALK), w + 10)
        cv2.line(m, (0, y), (255, y + int(rng.integers(-30, 30))), int(L.SIDEWALK), w + 10)
    road = cv2.erode((m == L.SIDEWALK).astype(np.uint8), np.ones((9, 9), np.uint8))
    m[road.astype(bool)] = L.ROAD
    cv2.line(m, (128, 255), (128, 0), int(L.ROAD), 18)  # the ego's street
    for _ in range(12):  # parked cars on the road's edge
        y, x = rng.integers(0, 256, 2)
        if m[y, x] == L.ROAD:
            m[y : y + 11, x : x + 5] = np.where(m[y : y + 11, x : x + 5] == L.ROAD, L.CAR, m[y : y + 11, x : x + 5])
    for _ in range(6):  # what GT does not know
        cv2.circle(m, tuple(int(v) for v in rng.integers(0, 256, 2)), int(rng.integers(10, 30)), 0, -1)
    m[118:138, 119:138] = np.where(m[118:138, 119:138] == 0, L.ROAD, m[118:138, 119:138])
    return ragged(m, seed)


MAPS = [straight(), t_junction(), cross(), y_fork(), ragged(t_junction()), parked_cars(cross()),
        ragged_border(straight()), *(_grid_town(s) for s in range(5))]  # fmt: skip


@pytest.mark.parametrize(("motion", "target"), MOTIONS, ids=[m.name for m, _ in MOTIONS])
def test_branch_f1_of_gt_against_gt_moved_meets_its_target(motion: Motion, target: float):
    f1 = branch_f1_under(motion, MAPS, GEOM)
    assert f1.mean() >= target, (motion.name, np.round(f1, 1))


def test_a_moved_map_plans_the_same_path():
    goals = np.tile([128.0, 10.0], (len(MAPS), 1))  # straight ahead, up the ego's street
    shift = plan_shift_m(Motion("rotate 3 deg", deg=3.0), MAPS, goals, GEOM, PlannerConfig())
    assert np.isfinite(shift).mean() >= 0.6 and np.nanmedian(shift) < 2.0, shift  # a Y flips branch: the median holds
