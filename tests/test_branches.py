"""The branch rule on hand-made road masks: ragged edges, specks, holes and spurs are not
intersections; real junctions, side roads and islands a car can drive around are."""

import numpy as np
import pytest

from stages.core import labels as L
from stages.core.geometry import BevGeometry
from stages.planning.frame import skeletonize_frame

M = 0.4  # m/px
N = 160


def _branches(road: np.ndarray) -> int:
    """Branch count of a road mask drawn as a dense map (road on sidewalk), through the same
    drivable mask and skeleton every layer gets."""
    class_map = np.where(road, L.ROAD, L.SIDEWALK).astype(np.uint8)
    geom = BevGeometry(size_px=road.shape[0], m_per_px=M)
    return skeletonize_frame(class_map, "pred", geom).graph.branch_count


def _straight(width_m=8.0):
    free = np.zeros((N, N), bool)
    half = int(width_m / M / 2)
    free[:, N // 2 - half : N // 2 + half] = True
    return free


def _ragged(free, rng, bump_m=(0.8, 2.4), every_m=3.0):
    """Bumps and bites of ``bump_m`` along every edge of the mask (a predicted map's ragged
    outline): squares centred on edge pixels, every ``every_m`` of edge on average."""
    out = free.copy()
    edge = free & ~(np.roll(free, 1, 0) & np.roll(free, -1, 0) & np.roll(free, 1, 1) & np.roll(free, -1, 1))
    rr, cc = np.nonzero(edge)
    keep = rng.random(len(rr)) < M / every_m
    for r, c in zip(rr[keep], cc[keep], strict=True):
        k = max(1, int(rng.uniform(*bump_m) / M / 2))
        out[max(r - k, 0) : r + k, max(c - k, 0) : c + k] = rng.random() < 0.5
    return out


def _t_junction():
    free = _straight()
    free[60:80, N // 2 :] = True  # an 8 m side road to the right edge
    return free


@pytest.mark.parametrize("seed", range(6))
def test_ragged_edges_of_a_straight_road_are_no_branches(seed):
    free = _ragged(_straight(width_m=12.0), np.random.default_rng(seed), bump_m=(1.2, 3.6))
    assert _branches(free) == 0


@pytest.mark.parametrize("seed", range(6))
def test_ragged_t_junction_keeps_its_two_branches(seed):
    free = _ragged(_t_junction(), np.random.default_rng(100 + seed))
    assert _branches(free) == 2


def test_holes_inside_the_road_are_no_loops():
    free = _straight(width_m=18.0)
    for r in (10, 40, 110, 140):  # non-road blobs of 5.6 m inside the road: no car loops around them
        free[r : r + 14, N // 2 - 7 : N // 2 + 7] = False
    assert _branches(free) == 0


def test_an_island_a_car_can_drive_around_is_a_loop():
    free = np.zeros((256, 256), bool)
    free[:, 108:148] = True  # a 16 m wide carriageway split by an 8 x 20 m island
    free[40:90, 118:138] = False  # (clear of the ego, whose disc counts as road, and of the border)
    assert _branches(free) == 4  # two junctions of degree 3 around the island


def test_a_small_island_is_filled():
    free = np.zeros((N, N), bool)
    free[:, 60:100] = True
    free[30:38, 76:84] = False  # 3.2 m: smaller than a disc of the 5.5 m turning radius
    assert _branches(free) == 0


def test_short_spur_is_pruned_and_a_real_side_road_counts():
    free = _straight()
    free[70:80, N // 2 : N // 2 + 20] = True  # a 4 m x 8 m bay: shorter than the road is wide here
    assert _branches(free) == 0
    free = _straight()
    free[70:90, N // 2 : N // 2 + 60] = True  # a 20 m side street ending in view (a dead end)
    assert _branches(free) == 2


def test_a_mask_that_is_all_road_is_handled():
    # No pixel is off the road: the distance to the edge is unbounded (it once sized the
    # skeleton's padding and exhausted memory).
    from stages.planning.skeleton import skeleton_graph

    g = skeleton_graph(np.ones((96, 96), bool), m_per_px=0.2)
    assert g.branch_count == 0 and g.skeleton.shape == (96, 96)
