"""The car's box against GT's drivable area, on hand-made maps with a known answer."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stages.compliance import path_compliance
from stages.core import labels as L
from stages.core.footprint import TOLERANCE_M, DepthField, gt_drivable
from stages.core.geometry import CAR_WIDTH_M

M_PER_PX = 0.4


def _road(width_px: int = 12, size: int = 128) -> np.ndarray:
    """A straight road up the image, ``width_px`` wide, between sidewalks."""
    gt = np.full((size, size), L.SIDEWALK, np.uint8)
    c = size // 2
    gt[:, c - width_px // 2 : c + width_px // 2] = L.ROAD  # columns c-6 .. c+5: edges at c-6.5, c+5.5
    return gt


def _straight(x_px: float, y0: float = 120.0, y1: float = 20.0, n: int = 60) -> np.ndarray:
    y = np.linspace(y0, y1, n)
    return np.stack([np.full(n, x_px), y, np.full(n, math.pi / 2)], axis=1)


def test_a_box_inside_the_road_complies_with_depth_zero():
    c = path_compliance(_straight(63.5), _road(), M_PER_PX)
    assert c.compliant and c.depth_m == 0.0 and c.first_violation_m == math.inf and c.unknown_share == 0.0


@pytest.mark.parametrize(("past_m", "compliant"), [(0.0, True), (0.2, True), (0.28, True), (0.36, False),
                                                   (0.5, False), (0.9, False)])  # fmt: skip
def test_grazing_the_first_ring_complies_and_the_next_ring_does_not(past_m, compliant):
    """The road's right edge is the pixel boundary at x = 69.5; the box's right side reaches
    ``past_m`` beyond it. Tolerance 0.3 m < one pixel (0.4 m): the first ring, partly, passes."""
    half_w_px = CAR_WIDTH_M / 2 / M_PER_PX
    x = 69.5 - half_w_px + past_m / M_PER_PX
    c = path_compliance(_straight(x), _road(), M_PER_PX)
    assert c.compliant == compliant, c
    assert c.depth_m == pytest.approx(past_m, abs=0.03)


def test_a_parked_car_on_the_road_is_a_violation_at_its_distance():
    gt = _road(width_px=20)
    gt[60:72, 56:62] = L.CAR  # a 2.4 m wide, 4.8 m long car on the left half of the road
    path = _straight(58.5, y0=120.0, y1=10.0)  # straight through it
    c = path_compliance(path, gt, M_PER_PX, scan=np.where(gt == L.CAR, L.CAR, 0).astype(np.uint8))
    assert not c.compliant and c.depth_m > 1.0
    # The box's front (2.25 m ahead of the pose) is more than 0.3 m into the car's rear (y = 71.5)
    # after (120 - 71.5) * 0.4 - 2.25 + 0.3 = 17.25 m of path; poses are 0.4 m apart.
    assert 17.25 <= c.first_violation_m <= 17.25 + 0.4
    assert c.compliant_within(10.0) and c.compliant_within(17.0) and not c.compliant_within(18.0)
    assert c.violation_seen is True  # the scan saw the car
    unseen = path_compliance(path, gt, M_PER_PX, scan=np.zeros_like(gt))
    assert unseen.violation_seen is False


def test_a_wall_between_two_nodes_is_caught():
    gt = _road(width_px=20)
    gt[70:72, :] = L.BUILDING  # a wall two pixels (0.8 m) thick across the road
    sparse = _straight(63.5, n=3)  # nodes 20 m apart: none falls on the wall
    c = path_compliance(sparse, gt, M_PER_PX)
    assert not c.compliant and TOLERANCE_M < c.depth_m <= 0.4  # its middle is 0.4 m from the road


def test_depth_is_to_the_nearest_pixel_edge_on_either_side_of_a_thin_wall():
    gt = _road(width_px=20)
    gt[70, :] = L.BUILDING  # one pixel (0.4 m) thick: no point of it is more than 0.2 m from road
    field = DepthField.of(gt_drivable(gt))
    d = field.depth_px(np.full(5, 63.5), np.array([69.6, 69.9, 70.0, 70.1, 70.4]))
    assert d.tolist() == pytest.approx([0.1, 0.4, 0.5, 0.4, 0.1])
    # So a box may cross it within the tolerance: a known limit of a depth tolerance (docs).
    assert 0.0 < path_compliance(_straight(63.5, n=3), gt, M_PER_PX).depth_m <= 0.2


def test_unknown_gt_pixels_are_not_past_the_drivable_area_but_are_reported():
    gt = _road()
    gt[:64] = L.UNLABELED  # the far half of the view GT never saw
    c = path_compliance(_straight(63.5), gt, M_PER_PX)
    assert c.compliant and c.unknown_share == pytest.approx(0.44, abs=0.06)


def test_a_turn_that_follows_the_roads_complies_and_one_that_cuts_the_corner_does_not():
    """A junction: a road north (columns 58-69) and an arm east (rows 40-51), buildings between."""
    gt = np.full((128, 128), L.BUILDING, np.uint8)
    gt[:, 58:70] = L.ROAD
    gt[40:52, 58:] = L.ROAD
    up = np.stack([np.full(30, 63.5), np.linspace(120, 45.5, 30), np.full(30, math.pi / 2)], axis=1)
    east = np.stack([np.linspace(63.5, 120, 25), np.full(25, 45.5), np.zeros(25)], axis=1)
    assert path_compliance(np.concatenate([up, east[1:]]), gt, M_PER_PX).compliant
    cut = np.stack([np.linspace(63.5, 110, 40), np.linspace(100, 45.5, 40), np.full(40, math.atan2(54.5, 46.5))], 1)
    c = path_compliance(cut, gt, M_PER_PX)
    assert not c.compliant and c.depth_m > 1.0
    assert DepthField.of(gt_drivable(gt)).depth_px(np.array([64.0, 80.0]), np.array([100.0, 70.0])).tolist() == [
        0.0, pytest.approx(80 - 69.5)]  # fmt: skip


def test_tolerance_is_the_documented_one():
    assert TOLERANCE_M == 0.3 and 0 < TOLERANCE_M < M_PER_PX


def test_a_failed_plan_has_no_pose_to_check():
    c = path_compliance(np.zeros((0, 3)), _road(), M_PER_PX)
    assert c.compliant and c.depth_m == 0.0


def _depth_px_numpy(field: DepthField, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The vectorised formula the compiled kernel replaced (reference for the test below)."""
    h, w = field.drivable.shape
    x, y = np.clip(x, -0.5, w - 0.5), np.clip(y, -0.5, h - 0.5)
    c = np.clip(np.floor(x + 0.5).astype(int), 0, w - 1)
    r = np.clip(np.floor(y + 0.5).astype(int), 0, h - 1)
    best = np.full(np.shape(x), np.inf)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            rr, cc = np.clip(r + dr, 0, h - 1), np.clip(c + dc, 0, w - 1)
            nr, nc = field.nearest_r[rr, cc], field.nearest_c[rr, cc]
            best = np.minimum(best, np.hypot(np.maximum(np.abs(x - nc) - 0.5, 0.0),
                                             np.maximum(np.abs(y - nr) - 0.5, 0.0)))  # fmt: skip
    return np.where(field.drivable[r, c], 0.0, best)


def test_the_compiled_depth_equals_the_vectorised_formula_bit_for_bit():
    rng = np.random.default_rng(4)
    drivable = rng.random((64, 64)) < 0.4
    drivable[20:24, :] = False  # a wall four pixels thick
    field = DepthField.of(drivable)
    x, y = rng.uniform(-8, 72, (50, 240)), rng.uniform(-8, 72, (50, 240))  # inside and outside the image
    got = field.depth_px(x, y)
    assert got.shape == x.shape and (got > 0).any() and (got == 0).any()
    assert np.array_equal(got, _depth_px_numpy(field, x, y))
    assert np.isinf(DepthField.of(np.zeros((8, 8), bool)).depth_px(x, y)).all()
