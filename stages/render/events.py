"""Turn events, difficulty and evaluation goals from the route itself (poses only).

A *turn* is a stretch of the trajectory whose smoothed heading rate exceeds
``rate_deg_per_m`` and whose total heading change is at least ``min_turn_deg``. Its
evaluation *window* is the run of consecutive frames that ends at the last frame before the
car reaches the turn's entry (after that the car is already turning, so the turn can no
longer be planned ahead) and starts at the first frame from which the turn's exit point has
stayed inside the BEV view (the turn enters the GT view).
Frames in a window are *hard*. A frame outside every window is *easy* (straight road) when
the route from it to its goal turns by less than ``easy_max_turn_deg`` and it is not inside a
turn (between a turn's entry and exit); every other frame (inside a turn, after its window,
or approaching a bend that is no event) is *neither*, counted but in neither subset.

The evaluation *goal* of a frame is the car's own future position ``beyond_m`` past the
exit of the turn it approaches, or ``straight_m`` ahead when it approaches none. A goal
outside the BEV window is clipped to the last point of the future trajectory that is still
inside the window (``margin_px`` from the border), so the goal always lies on the route.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages.core.geometry import BevGeometry, invert_rigid, transform_points


@dataclass(frozen=True)
class TurnEvent:
    id: int
    entry_s_m: float
    exit_s_m: float
    heading_change_deg: float  # positive = left turn
    first_frame_index: int  # window, as indices into the frames given
    last_frame_index: int


@dataclass(frozen=True)
class EventConfig:
    rate_deg_per_m: float = 1.2
    min_turn_deg: float = 35.0
    smooth_m: float = 3.0
    beyond_m: float = 40.0
    straight_m: float = 40.0
    margin_px: float = 2.0
    easy_max_turn_deg: float = 20.0


#: ``difficulty`` values of a frame.
EASY, HARD, NEITHER = 0, 1, 2
DIFFICULTY_NAMES = {EASY: "easy", HARD: "hard", NEITHER: "neither"}


def _resampled(xy: np.ndarray, step_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    seg = np.hypot(*np.diff(xy, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    q = np.arange(0.0, s[-1] + 1e-9, step_m)
    pts = np.stack([np.interp(q, s, xy[:, 0]), np.interp(q, s, xy[:, 1])], axis=1)
    return s, q, pts


def find_turns(s_m: np.ndarray, heading_rad: np.ndarray, cfg: EventConfig) -> list[tuple[float, float, float]]:
    """Turns as (entry_s, exit_s, heading_change_rad) from a trajectory's arc length and heading."""
    if len(s_m) < 3 or s_m[-1] - s_m[0] < 1.0:
        return []
    step = 0.5
    q = np.arange(s_m[0], s_m[-1], step)
    h = np.interp(q, s_m, np.unwrap(heading_rad))
    sigma = max(1, int(cfg.smooth_m / step))
    kernel = np.exp(-0.5 * (np.arange(-3 * sigma, 3 * sigma + 1) / sigma) ** 2)
    kernel /= kernel.sum()
    hs = np.convolve(np.pad(h, 3 * sigma, mode="edge"), kernel, mode="valid")
    rate = np.gradient(hs, step)
    on = np.abs(rate) > np.radians(cfg.rate_deg_per_m)
    turns: list[tuple[float, float, float]] = []
    i = 0
    n = len(q)
    while i < n:
        if not on[i]:
            i += 1
            continue
        j = i
        sign = np.sign(rate[i])
        while j + 1 < n and on[j + 1] and np.sign(rate[j + 1]) == sign:
            j += 1
        turns.append((float(q[i]), float(q[j]), float(hs[j] - hs[i])))
        i = j + 1
    # Merge pieces of the same turn separated by a short straighter bit.
    merged: list[tuple[float, float, float]] = []
    for t in turns:
        if merged and t[0] - merged[-1][1] < 5.0 and np.sign(t[2]) == np.sign(merged[-1][2]):
            a = merged.pop()
            merged.append((a[0], t[1], a[2] + t[2]))
        else:
            merged.append(t)
    return [t for t in merged if abs(t[2]) >= np.radians(cfg.min_turn_deg)]


@dataclass
class FrameEvents:
    """Per-frame outputs (N frames) and the events.

    Attributes
    ----------
    turn_id : (N,) int32
        The turn event whose window holds the frame, -1 outside windows.
    difficulty : (N,) uint8
        :data:`HARD` (in a turn window), :data:`EASY` (straight road) or :data:`NEITHER`.
    goal_px : (N, 2) float32
        Goal in each frame's BEV (px, py).
    goal_clipped : (N,) bool
        Whether the goal was clipped to the window.
    goal_turn_deg : (N,) float32
        Heading change of the route from the frame to its goal (deg, left positive).
    route_s_m : (N,) float64
        Distance driven since the first frame (m).
    events : list of TurnEvent
    """

    turn_id: np.ndarray
    difficulty: np.ndarray
    goal_px: np.ndarray
    goal_clipped: np.ndarray
    goal_turn_deg: np.ndarray
    route_s_m: np.ndarray
    events: list[TurnEvent]


def frame_events(world_from_ego: np.ndarray, geom: BevGeometry, cfg: EventConfig = EventConfig()) -> FrameEvents:  # noqa: B008
    """Turn windows and goals for consecutive frames of one drive.

    Parameters
    ----------
    world_from_ego
        (N, 4, 4) level ego poses in driving order.
    geom
        the BEV window (for "in view" and clipping).
    """
    n = len(world_from_ego)
    xy = world_from_ego[:, :2, 3]
    heading = np.arctan2(world_from_ego[:, 1, 0], world_from_ego[:, 0, 0])
    s_frames, q, route = _resampled(xy, 0.5) if n > 1 else (np.zeros(1), np.zeros(1), xy.copy())
    turns = find_turns(s_frames, heading, cfg)
    ego_from_world = invert_rigid(world_from_ego)
    half = geom.half_extent_m - cfg.margin_px * geom.m_per_px

    def in_view(i: int, pts_world: np.ndarray) -> np.ndarray:
        p = transform_points(ego_from_world[i], np.c_[pts_world, np.zeros(len(pts_world))])
        return (np.abs(p[:, 0]) <= half) & (np.abs(p[:, 1]) <= half)

    turn_id = np.full(n, -1, dtype=np.int32)
    events: list[TurnEvent] = []
    target_s = s_frames + cfg.straight_m
    for entry, exit_, dh in turns:
        exit_xy = np.array([[np.interp(exit_, q, route[:, 0]), np.interp(exit_, q, route[:, 1])]])
        before = np.nonzero(s_frames < entry)[0]
        if len(before) == 0:
            continue
        # The window is the contiguous run of frames, ending at the entry, that see the exit.
        last = int(before[-1])
        if not in_view(last, exit_xy)[0]:
            continue
        first = last
        while first - 1 >= 0 and in_view(first - 1, exit_xy)[0]:
            first -= 1
        eid = len(events)
        events.append(TurnEvent(eid, entry, exit_, float(np.degrees(dh)), first, last))
        free = turn_id[first : last + 1] < 0
        turn_id[first : last + 1][free] = eid
        target_s[first : last + 1][free] = exit_ + cfg.beyond_m
    goal_px = np.zeros((n, 2), dtype=np.float32)
    clipped = np.zeros(n, dtype=bool)
    goal_turn = np.zeros(n, dtype=np.float32)
    route_heading = np.interp(q, s_frames, np.unwrap(heading)) if n > 1 else np.unwrap(heading)
    for i in range(n):
        ahead = (q >= s_frames[i]) & (q <= target_s[i])
        pts = route[ahead] if ahead.any() else xy[i : i + 1]
        ok = in_view(i, pts)
        k = len(pts) - 1 if ok.all() else max(int(np.argmin(ok)) - 1, 0)
        clipped[i] = not ok.all() or q[ahead][-1] < target_s[i] - 0.5 if ahead.any() else True
        ego = transform_points(ego_from_world[i], np.r_[pts[k], 0.0][None])[0]
        goal_px[i] = geom.ego_to_px(ego[:2])
        if ahead.any():
            goal_turn[i] = np.degrees(route_heading[ahead][k] - np.interp(s_frames[i], q, route_heading))
    inside_turn = np.zeros(n, dtype=bool)
    for entry, exit_, _ in turns:
        inside_turn |= (s_frames >= entry) & (s_frames <= exit_)
    easy = (np.abs(goal_turn) < cfg.easy_max_turn_deg) & ~inside_turn
    difficulty = np.where(turn_id >= 0, HARD, np.where(easy, EASY, NEITHER)).astype(np.uint8)
    return FrameEvents(turn_id, difficulty, goal_px, clipped, goal_turn, s_frames.astype(np.float64), events)
