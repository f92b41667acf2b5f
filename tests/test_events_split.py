import math

import numpy as np

from stages.core.geometry import BevGeometry
from stages.core.splits import BUFFER, TEST, TRAIN, VAL
from stages.render.events import EventConfig, find_turns, frame_events
from stages.render.split import SplitConfig, assign_splits

GEOM = BevGeometry(size_px=256, m_per_px=0.4)


def _poses(xy, heading):
    t = np.zeros((len(xy), 4, 4))
    t[:, 0, 0] = np.cos(heading)
    t[:, 0, 1] = -np.sin(heading)
    t[:, 1, 0] = np.sin(heading)
    t[:, 1, 1] = np.cos(heading)
    t[:, 2, 2] = 1
    t[:, 3, 3] = 1
    t[:, :2, 3] = xy
    return t


def _l_turn(radius=8.0, left=True, step=1.0):
    """East 100 m, a quarter circle, then 60 m north (left) or south (right)."""
    pts, hd = [], []
    for s in np.arange(0, 100, step):
        pts.append((s, 0.0))
        hd.append(0.0)
    sign = 1.0 if left else -1.0
    for a in np.arange(0, math.pi / 2, step / radius):
        pts.append((100 + radius * math.sin(a), sign * radius * (1 - math.cos(a))))
        hd.append(sign * a)
    for s in np.arange(0, 60, step):
        pts.append((100 + radius, sign * (radius + s)))
        hd.append(sign * math.pi / 2)
    return np.array(pts), np.array(hd)


def test_left_turn_is_found_with_its_window_and_goal():
    xy, hd = _l_turn(left=True)
    ev = frame_events(_poses(xy, hd), GEOM)
    assert len(ev.events) == 1
    e = ev.events[0]
    assert 80 < e.heading_change_deg < 100
    assert 90 < e.entry_s_m < 102 and 105 < e.exit_s_m < 118
    # The window opens when the turn's exit is inside the 102.4 m view and closes at the entry.
    frames = np.nonzero(ev.turn_id == 0)[0]
    assert frames[0] == e.first_frame_index and frames[-1] == e.last_frame_index
    assert 45 <= frames[0] <= 60 and 90 <= frames[-1] <= 101
    assert (ev.difficulty[frames] == 1).all() and ev.difficulty[: frames[0]].sum() == 0
    # In the window, the goal lies past the turn: to the left of the road ahead (smaller px).
    g = ev.goal_px[frames[-1]]
    assert g[0] < 128 - 10 and g[1] < 128
    assert GEOM.inside(ev.goal_px, margin_px=1.9).all()


def test_right_turn_has_negative_heading_change():
    xy, hd = _l_turn(left=False)
    ev = frame_events(_poses(xy, hd), GEOM)
    assert len(ev.events) == 1 and ev.events[0].heading_change_deg < -80
    g = ev.goal_px[ev.events[0].last_frame_index]
    assert g[0] > 128 + 10


def test_straight_road_goal_is_40m_ahead():
    xy = np.stack([np.arange(0, 200.0), np.zeros(200)], axis=1)
    ev = frame_events(_poses(xy, np.zeros(200)), GEOM)
    assert ev.events == [] and (ev.turn_id == -1).all()
    assert np.allclose(ev.goal_px[10], (128, 128 - 40 / 0.4), atol=1.5)
    assert not ev.goal_clipped[10] and ev.goal_clipped[-1]  # the end of the drive clips it


def test_gentle_curve_is_not_a_turn():
    s = np.arange(0, 200.0)
    hd = np.radians(20.0) * s / 200.0
    np.stack([np.cumsum(np.cos(hd)), np.cumsum(np.sin(hd))], axis=1)
    assert find_turns(s, hd, EventConfig()) == []


def test_goal_far_away_is_clipped_to_the_view():
    xy = np.stack([np.arange(0, 300.0), np.zeros(300)], axis=1)
    small = BevGeometry(size_px=64, m_per_px=0.4)  # 25.6 m window: 40 m ahead is outside
    ev = frame_events(_poses(xy, np.zeros(300)), small)
    assert ev.goal_clipped[0] and small.inside(ev.goal_px[0])
    assert ev.goal_px[0][1] < 4.0


def test_splits_keep_locations_apart():
    s = np.arange(0, 3000.0, 1.0)
    xy = np.stack([s, 30 * np.sin(s / 200.0)], axis=1)
    split = assign_splits(xy, SplitConfig(seed=3))
    counts = {k: (split == k).mean() for k in (TRAIN, VAL, TEST, BUFFER)}
    assert 0.65 < counts[TRAIN] < 0.85 and 0.05 < counts[VAL] < 0.15 and 0.05 < counts[TEST] < 0.15
    train, test = xy[split == TRAIN], xy[split == TEST]
    d = np.min(np.hypot(*(train[:, None, :] - test[None, ::10, :]).T), axis=None)
    assert d >= 10.0 - 1e-9


def test_revisited_place_keeps_its_first_split():
    # A loop driven twice: the second lap must not put a place in another split.
    a = np.linspace(0, 4 * math.pi, 2400, endpoint=False)
    xy = np.stack([150 * np.cos(a), 150 * np.sin(a)], axis=1)
    split = assign_splits(xy, SplitConfig(seed=1))
    first, second = split[:1200], split[1200:]
    both = (first != BUFFER) & (second != BUFFER)
    assert both.mean() > 0.5 and (first[both] == second[both]).all()


def test_short_drive_still_has_every_split():
    xy = np.stack([np.arange(0, 95.0), np.zeros(95)], axis=1)
    split = assign_splits(xy, SplitConfig())
    assert {TRAIN, VAL, TEST} <= set(split.tolist())


def test_a_tiny_drive_is_not_mistaken_for_a_revisit():
    # 35 m of driving: places 10 m apart along the route are neighbours, not revisits.
    s = np.arange(0, 35.0)
    xy = np.stack([s, 2 * np.sin(s / 6.0)], axis=1)
    split = assign_splits(xy, SplitConfig())
    assert {TRAIN, VAL, TEST} <= set(split.tolist())
