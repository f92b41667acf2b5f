"""The road boundary error: 0 for GT itself, k pixels for a road k pixels too wide, worse for GT
turned by a few degrees, and never better for a map that draws no boundary at all."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from stages.core.map_quality import road_boundary, road_boundary_error_m

M_PER_PX = 0.4


def _street(size: int = 96, top: int = 40, bottom: int = 56) -> np.ndarray:
    """(size, size) compact classes: a horizontal road (1) between sidewalk (2) rows."""
    m = np.full((size, size), 2, np.uint8)
    m[top : bottom + 1] = 1
    return m


def test_the_boundary_is_road_beside_known_non_road_only():
    m = _street()
    known = np.ones(m.shape, bool)
    rows = np.unique(np.nonzero(road_boundary(m, known))[0])
    assert rows.tolist() == [40, 56]
    known[:, 48:] = False
    known[35:60, 47] = False  # the column next to the unknown half: road beside unknown is no boundary
    b = road_boundary(m, known)
    assert b[:, 47:].sum() == 0 and b[:, :47].sum() == 2 * 47


def test_gt_against_itself_is_zero_and_a_road_too_wide_is_its_excess():
    gt = _street()[None]
    assert road_boundary_error_m(gt, gt, M_PER_PX) == [(0.0, 2 * 2 * 96)]
    wide = _street(top=37, bottom=59)[None]
    ((err, n),) = road_boundary_error_m(wide, gt, M_PER_PX)
    assert err == pytest.approx(3 * M_PER_PX) and n == 4 * 96


def test_gt_turned_by_a_few_degrees_scores_worse_the_more_it_turns():
    gt = _street(size=128, top=56, bottom=72)[None]
    errors = []
    for deg in (0.0, 1.0, 3.0, 6.0):
        rot = cv2.getRotationMatrix2D((64.0, 64.0), deg, 1.0)
        turned = cv2.warpAffine(gt[0], rot, (128, 128), flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)
        errors.append(road_boundary_error_m(turned[None], gt, M_PER_PX)[0][0])
    assert errors[0] == 0.0 and errors[1] < errors[2] < errors[3]
    assert errors[2] > 0.5 * M_PER_PX  # 3 degrees move the edge 64 px out by ~3.4 px


def test_a_map_without_a_boundary_scores_no_better_than_a_bad_one():
    gt = _street()[None]
    no_road = np.full_like(gt, 2)
    far = _street(top=4, bottom=20)[None]  # road in the wrong place entirely
    ((err_none, n_none),) = road_boundary_error_m(no_road, gt, M_PER_PX)
    ((err_far, _),) = road_boundary_error_m(far, gt, M_PER_PX)
    assert n_none == 2 * 96 and err_none == pytest.approx(math.hypot(96, 96) * M_PER_PX)
    assert err_none > err_far > 0


def test_bands_split_the_boundary_by_the_given_distance_and_an_empty_band_is_nan():
    gt = _street()[None]
    wide = _street(top=37, bottom=59)[None]
    dist = np.broadcast_to(np.arange(96, dtype=float)[None, None, :] * M_PER_PX, gt.shape)  # metres by column
    bands = ((0.0, 10.0), (10.0, 100.0), (100.0, math.inf))
    near, far, empty = road_boundary_error_m(wide, gt, M_PER_PX, dist, bands)
    assert near[0] == pytest.approx(3 * M_PER_PX) == far[0]
    assert near[1] + far[1] == 4 * 96 and near[1] == 4 * 26  # columns 0..25 are within 10 m
    assert math.isnan(empty[0]) and empty[1] == 0
    unknown = gt.copy()
    unknown[:] = 0
    assert math.isnan(road_boundary_error_m(wide, unknown, M_PER_PX)[0][0])
    with pytest.raises(ValueError, match="one shape"):
        road_boundary_error_m(wide[:, :50], gt, M_PER_PX)
