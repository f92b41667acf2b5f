"""Scan memory (stages.render.memory) on hand-made scans with a known answer: it fills the blind
ring with what was seen, carries it by the odometry, forgets after its window, and never paints
road over a seen obstacle."""

from __future__ import annotations

import numpy as np

from stages.core import labels as L
from stages.core.geometry import BevGeometry
from stages.render.memory import ScanMemory, carry_bev

GEOM = BevGeometry(size_px=64, m_per_px=0.4)


def _pose(forward_m: float) -> np.ndarray:
    """The level ego frame moved ``forward_m`` along world +x (heading +x)."""
    t = np.eye(4)
    t[0, 3] = forward_m
    return t


def _blind(scan: np.ndarray, radius_m: float = 2.5) -> np.ndarray:
    """The scan with the lidar's blind disc around the ego unknown."""
    out = scan.copy()
    cx, cy = GEOM.ego_px
    yy, xx = np.mgrid[0 : GEOM.size_px, 0 : GEOM.size_px]
    out[np.hypot(xx - cx, yy - cy) * GEOM.m_per_px <= radius_m] = L.UNLABELED
    return out


def test_carrying_by_whole_pixels_shifts_the_image() -> None:
    bev = np.zeros((64, 64), np.uint8)
    bev[20, 30] = L.CAR
    age = np.zeros((64, 64), np.float32)
    # The car moved 2 px (0.8 m) forward: what was 2 px ahead (row 20) is now 0 px... 2 rows nearer.
    carried, carried_age = carry_bev(bev, age, _pose(0.8), GEOM)
    assert carried[22, 30] == L.CAR and carried.sum() == L.CAR
    assert np.isinf(carried_age[0:2]).all()  # the new rows ahead were never seen


def test_the_blind_ring_is_filled_with_what_was_seen() -> None:
    road = np.full((64, 64), L.ROAD, np.uint8)
    memory = ScanMemory(GEOM, window_s=1.0)
    first = memory.update(_blind(road), _pose(0.0), 0.0)
    assert (first == L.UNLABELED).sum() > 100  # the first scan's own blind disc: nothing to fill it
    second = memory.update(_blind(road), _pose(6.0), 0.5)  # 6 m on: the ring was seen from behind
    cx, cy = (int(v) for v in GEOM.ego_px)
    assert (second[cy - 5 : cy + 6, cx - 5 : cx + 6] == L.ROAD).all()
    # Without memory the ring stays unknown.
    assert (_blind(road)[cy - 5 : cy + 6, cx - 5 : cx + 6] == L.UNLABELED).any()


def test_memory_forgets_after_its_window() -> None:
    road = np.full((64, 64), L.ROAD, np.uint8)
    memory = ScanMemory(GEOM, window_s=1.0)
    memory.update(road, _pose(0.0), 0.0)
    nothing = np.zeros((64, 64), np.uint8)
    assert (memory.update(nothing, _pose(0.0), 0.6) == L.ROAD).all()  # 0.6 s old: kept
    assert (memory.update(nothing, _pose(0.0), 1.2) == L.UNLABELED).all()  # 1.2 s old: gone


def test_a_seen_obstacle_is_never_painted_over_with_road() -> None:
    scan = np.full((64, 64), L.ROAD, np.uint8)
    scan[10:14, 40:44] = L.CAR
    memory = ScanMemory(GEOM, window_s=1.0)
    memory.update(scan, _pose(0.0), 0.0)
    # The next scan sees road there (a shadow, a mislabelled point): the car stays.
    later = memory.update(np.full((64, 64), L.ROAD, np.uint8), _pose(0.0), 0.1)
    assert (later[10:14, 40:44] == L.CAR).all()
    # A car seen now over remembered road is a car, and the rest of the road stays road.
    now = np.full((64, 64), L.ROAD, np.uint8)
    now[30, 5] = L.CAR
    fused = memory.update(now, _pose(0.0), 0.2)
    assert fused[30, 5] == L.CAR and (fused == L.CAR).sum() == 16 + 1


def test_render_with_scan_memory_fills_each_scan_from_the_ones_before(tiny_root, tiny_frames, tmp_path) -> None:
    """``render --scan-memory-s 1`` writes the scans a log replay with memory sees: more of each
    frame known than its own scan (after the first), never fewer, and the option recorded."""
    import json

    import h5py

    from stages.pipelines.render import render_sequence
    from tests.conftest import TINY_GEOM

    out = tmp_path / "frames_memory.h5"
    render_sequence(tiny_root, 0, out, geom=TINY_GEOM, workers=1, source="synthetic", scan_memory_s=1.0)
    with h5py.File(tiny_frames) as plain, h5py.File(out) as mem:
        a, b = plain["lidar"][()], mem["lidar"][()]
        assert json.loads(mem.attrs["params"])["scan_memory_s"] == 1.0
        assert np.array_equal(a[0], b[0])  # nothing before the first frame
        known_a, known_b = (a[1:] > 0).sum(axis=(1, 2)), (b[1:] > 0).sum(axis=(1, 2))
        assert np.all(known_b >= known_a) and known_b.sum() > 1.2 * known_a.sum()
        # What the scan itself saw is kept, except where memory keeps a seen obstacle.
        seen = a > 0
        same = (a == b) | L.IS_OBSTACLE[b]
        assert same[seen].all()
        assert np.array_equal(plain["gt"][()], mem["gt"][()])  # the target is untouched
