"""Road arms on hand-made maps with known arms, and their matching (stages.planning.arms)."""

import math

import cv2
import numpy as np
import pytest

from stages.core import labels as L
from stages.core.geometry import BevGeometry
from stages.metrics.invariance import Motion
from stages.planning.arms import Arms, match_arms
from stages.planning.frame import skeletonize_frame

GEOM = BevGeometry(size_px=256, m_per_px=0.4)
ROAD_PX = 18  # a 7.2 m wide road
C = 128


def _map() -> np.ndarray:
    return np.full((256, 256), L.SIDEWALK, np.uint8)


def _road(m: np.ndarray, a: tuple[int, int], b: tuple[int, int], width: int = ROAD_PX) -> np.ndarray:
    cv2.line(m, a, b, int(L.ROAD), width)
    return m


def straight() -> np.ndarray:
    return _road(_map(), (C, 0), (C, 255))


def t_junction() -> np.ndarray:
    return _road(straight(), (C, 70), (0, 70))  # a side street to the left, 23 m ahead


def cross() -> np.ndarray:
    return _road(straight(), (0, 70), (255, 70))


def y_fork() -> np.ndarray:
    m = _road(_map(), (C, 255), (C, 100))
    _road(m, (C, 100), (40, 0))
    return _road(m, (C, 100), (216, 0))


def ragged(m: np.ndarray, seed: int = 0) -> np.ndarray:
    """Road edges eaten and grown by a pixel or two at random (a scan's ragged kerbs)."""
    rng = np.random.default_rng(seed)
    road = m == L.ROAD
    edge = road ^ cv2.erode(road.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    out = m.copy()
    out[edge & (rng.random(m.shape) < 0.5)] = L.SIDEWALK
    grow = cv2.dilate(road.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) & ~road
    out[grow & (rng.random(m.shape) < 0.3)] = L.ROAD
    return out


def parked_cars(m: np.ndarray) -> np.ndarray:
    """Cars (4.5 x 1.9 m) parked along the right kerb of the straight road: notches in its edge."""
    out = m.copy()
    x = C + ROAD_PX // 2 - 5
    for y in range(10, 250, 20):
        out[y : y + 11, x : x + 5] = L.CAR
    return out


def ragged_border(m: np.ndarray) -> np.ndarray:
    """The straight road leaving the top of the view raggedly (GT knows the last rows only in part)."""
    out = m.copy()
    for k, c in enumerate(range(C - ROAD_PX // 2, C + ROAD_PX // 2 + 1)):
        out[: (k * 7) % 9, c] = L.UNLABELED
    return out


def arms_of(m: np.ndarray) -> Arms:
    return skeletonize_frame(m, "gt", GEOM).arms


def outer(m: np.ndarray) -> Arms:
    """The arms on the outermost ring (45 m)."""
    return arms_of(m).on_ring(45.0)


def _directions(a: Arms) -> list[int]:
    return sorted(int(round(math.degrees(d))) % 360 for d in a.direction_rad)


CASES = {
    "straight": (straight, 2),
    "T": (t_junction, 3),
    "cross": (cross, 4),
    "Y": (y_fork, 3),
    "ragged T": (lambda: ragged(t_junction()), 3),
    "ragged cross": (lambda: ragged(cross(), 1), 4),
    "parked cars": (lambda: parked_cars(straight()), 2),
    "parked cars at a T": (lambda: parked_cars(t_junction()), 3),
    "ragged border": (lambda: ragged_border(straight()), 2),
}


@pytest.mark.parametrize("deg", [0.0, 2.0, -3.0, 17.0])
@pytest.mark.parametrize("name", list(CASES))
def test_hand_made_maps_have_their_arms_turned_or_not(name, deg):
    make, want = CASES[name]
    m = make()
    if deg:
        m = Motion("turn", deg=deg).apply(m, GEOM.ego_px)
        m[m == L.UNLABELED] = L.SIDEWALK  # what the turn brings in from outside is kerb, not unknown
    arms = outer(m)
    assert len(arms) == want, (name, deg, _directions(arms))


def test_arm_directions_are_the_roads_directions():
    assert _directions(outer(straight())) == [90, 270]  # from the ego: ahead and behind
    t = outer(t_junction())
    # The side street 23 m ahead leaves the 45 m ring at atan2(23, -38.7) from the ego.
    assert _directions(t)[::2] == [90, 270] and abs(_directions(t)[1] - 149) <= 2
    np.testing.assert_allclose(np.hypot(*(t.exit_px - GEOM.ego_px).T) * GEOM.m_per_px, 45.0, atol=0.5)
    # Ring by ring: the junction lies beyond the 15 m ring, on the 25 m one (the side street and
    # the road ahead are one run there), inside the others.
    assert [len(arms_of(t_junction()).on_ring(r)) for r in (15.0, 25.0, 35.0, 45.0)] == [2, 2, 3, 3]


def test_a_map_with_an_arm_invented_missing_or_mirrored_scores_clearly_lower():
    gt = arms_of(t_junction())
    assert match_arms(arms_of(t_junction()), gt).f1 == 1.0
    invented = arms_of(cross())  # a fourth arm the GT does not have (on the two outer rings)
    missing = arms_of(straight())  # the side street not seen
    mirrored = arms_of(_road(straight(), (C, 70), (255, 70)))  # the side street on the wrong side
    # Rings of 15, 25, 35, 45 m: GT has 2 + 2 + 3 + 3 = 10 arms.
    assert match_arms(invented, gt).f1 == pytest.approx(2 * 10 / (12 + 10))  # 0.91
    assert match_arms(missing, gt).f1 == pytest.approx(2 * 8 / (8 + 10))  # 0.89
    assert match_arms(mirrored, gt).f1 == pytest.approx(2 * 7 / (10 + 10))  # 0.70: on the 25 m ring too


def test_an_arm_gt_cannot_verify_counts_neither_way():
    gt_map = t_junction()
    gt_map[:, 160:] = L.UNLABELED  # GT does not know the right of the view beyond 13 m
    gt = outer(gt_map)
    predicted = outer(cross()).flag_unknown(gt_map)  # it predicts the crossing's right arm there
    assert predicted.unknown_to_gt.sum() == 1
    assert match_arms(predicted, gt).f1 == 1.0
    wrong = outer(_road(straight(), (C, 70), (255, 70))).flag_unknown(gt_map)  # mirrored: still wrong
    assert match_arms(wrong, gt).f1 == pytest.approx(4 / 5)  # its right arm unverifiable; the left one missing


def test_matching_is_one_to_one():
    a = Arms(np.array([[100.0, 10.0]] * 2), np.radians([90.0, 95.0]), np.full(2, 7.0), np.full(2, 45.0))
    g = Arms(np.array([[100.0, 10.0]]), np.radians([92.0]), np.full(1, 7.0), np.full(1, 45.0))
    r = match_arms(a, g)
    assert (r.matched, r.precision, r.recall) == (1, 0.5, 1.0)
    west = Arms(np.array([[0.0, 100.0]]), np.radians([180.0]), np.full(1, 7.0), np.full(1, 45.0))
    assert match_arms(a, west).matched == 0
    other_ring = Arms(g.exit_px, g.direction_rad, g.width_m, np.full(1, 35.0))
    assert match_arms(a, other_ring).matched == 0  # rings are matched with their own ring
    assert match_arms(Arms.none(), Arms.none()).f1 == 1.0


def test_arms_survive_the_plan_file_round_trip():
    a = arms_of(cross())
    back = Arms.from_rows(a.as_rows())
    np.testing.assert_allclose(back.direction_rad, a.direction_rad, atol=1e-6)
    np.testing.assert_allclose(back.exit_px, a.exit_px, atol=1e-4)
    assert back.ring_m.tolist() == a.ring_m.tolist()


def test_a_map_without_road_has_no_arm():
    assert len(arms_of(np.full((256, 256), L.BUILDING, np.uint8))) == 0
