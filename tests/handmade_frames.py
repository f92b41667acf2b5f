"""Frames files written by hand (through the real artifact writer), for tests that need a
sequence with a known answer."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from stages.core import labels as L
from stages.core.geometry import BevGeometry
from stages.io import artifacts as A
from stages.io.frames import FRAME_META


def write_frames(
    path: Path, *, lidar: np.ndarray, gt: np.ndarray, poses: np.ndarray, goal_px: np.ndarray, turn_id: np.ndarray,
    goal_turn_deg: np.ndarray, route_s_m: np.ndarray, turns_entry_s_m: dict[int, float], geom: BevGeometry,
    split: np.ndarray | None = None,
) -> Path:  # fmt: skip
    """An ``occplan.frames`` file from per-frame arrays (N frames, ids 0..N-1)."""
    n = len(lidar)
    difficulty = np.where(turn_id >= 0, 1, 0)
    meta = {"goal_px": goal_px, "split": np.full(n, 2) if split is None else split, "turn_id": turn_id,
            "difficulty": difficulty, "goal_turn_deg": goal_turn_deg, "route_s_m": route_s_m}  # fmt: skip
    with A.create_artifact(path, "occplan.frames", stage="test", params={}, geometry=geom, force=True) as f:
        for name, images in (("lidar", lidar), ("gt", gt)):
            A.create_frame_dataset(f, name, n, images.shape[1:], np.uint8)[...] = images
        A.create_checked_dataset(f, "pose", np.asarray(poses, np.float64))
        A.create_checked_dataset(f, "frame", np.arange(n, dtype=np.int32))
        for k, dtype in FRAME_META.items():
            A.create_checked_dataset(f, k, np.asarray(meta[k]).astype(dtype))
        ids = sorted(turns_entry_s_m)
        turns = f.create_group("turns")
        A.create_checked_dataset(turns, "id", np.array(ids, np.int32))
        A.create_checked_dataset(turns, "entry_s_m", np.array([turns_entry_s_m[i] for i in ids], np.float32))
        for name in ("first_frame", "last_frame"):
            A.create_checked_dataset(turns, name, np.zeros(len(ids), np.int32))
        for name in ("heading_change_deg", "exit_s_m"):
            A.create_checked_dataset(turns, name, np.zeros(len(ids), np.float32))
    return path


# ----------------------------------------------------------------- the side-street drive

GEOM = BevGeometry(size_px=128, m_per_px=0.5)  # 64 m square
N = 30  # frames, 1 m apart, driving north
SIDE_Y = 40.0  # the side street to the left crosses at world y = 40 m
VISIBLE_FROM = 16  # the scan shows the side street from this frame on (20-28 m ahead, inside the view)


def _world(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """A road north (|x| <= 4 m) with a side street to the west (|y - 40| <= 4 m, x <= 0),
    sidewalk along both, buildings in the blocks."""
    road = (np.abs(x) <= 4) | ((np.abs(y - SIDE_Y) <= 4) & (x <= 0))
    walk = (np.abs(x) <= 6.5) | ((np.abs(y - SIDE_Y) <= 6.5) & (x <= 0))
    return np.where(road, L.ROAD, np.where(walk, L.SIDEWALK, L.BUILDING)).astype(np.uint8)


def _frame(s: float, x0: float = 0.0, heading_deg: float = 90.0) -> tuple[np.ndarray, np.ndarray]:
    """World coordinates of every pixel of the frame whose car stands at (x0, s), heading
    ``heading_deg`` (90 = north, 180 = west)."""
    py, px = np.mgrid[0 : GEOM.size_px, 0 : GEOM.size_px] + 0.5
    ego = GEOM.px_to_ego(np.stack([px, py], axis=-1))  # x forward, y left
    c, sn = math.cos(math.radians(heading_deg)), math.sin(math.radians(heading_deg))
    return x0 + c * ego[..., 0] - sn * ego[..., 1], s + sn * ego[..., 0] + c * ego[..., 1]


def _turn_route() -> np.ndarray:
    """(K, 3) x, y, heading (deg) of the route after the test frames: on north, left into the
    side street on a 6 m radius, then west (val frames: only their poses matter, as the car's
    future route that a plan must end near to count as committed)."""
    north = [(0.0, y, 90.0) for y in np.arange(N, SIDE_Y - 6.0)]
    arc = [(-6.0 + 6.0 * math.cos(a), SIDE_Y - 6.0 + 6.0 * math.sin(a), 90.0 + math.degrees(a))
           for a in np.linspace(0.0, math.pi / 2, 10)[1:]]  # fmt: skip
    west = [(x, SIDE_Y, 180.0) for x in np.arange(-7.0, -40.0, -1.0)]
    return np.array(north + arc + west)


def side_street_frames(path: Path, left_kerb_hidden_until: int = 0) -> Path:
    """The side-street drive: 30 test frames driving north towards a side street on the left
    that the scan shows from frame :data:`VISIBLE_FROM` on (a turn window of 24 frames, entry at
    y = 32 m), then the route on into the side street as val frames (their poses are the test
    frames' future route). Before frame ``left_kerb_hidden_until`` the scan does not see the
    left sidewalk of the main road either (parked vans in the way): only the road's edge bounds
    the unknown there."""
    route = np.concatenate([np.column_stack([np.zeros(N), np.arange(N, dtype=np.float64), np.full(N, 90.0)]),
                            _turn_route()])  # fmt: skip
    n = len(route)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(route[:, :2], axis=0).T))])
    gt, lidar, goals = [], [], []
    for k, (x0, y0, heading) in enumerate(route):
        x, y = _frame(y0, x0, heading)
        world = _world(x, y)
        gt.append(world)
        scan = world.copy()
        scan[(np.abs(x) > 6.5) & ((k < VISIBLE_FROM) | (np.abs(y - SIDE_Y) > 6.5))] = 0  # unseen blocks
        if k < VISIBLE_FROM:
            scan[(x < -6.5)] = 0  # the side street is hidden behind the corner building
        if k < left_kerb_hidden_until:
            scan[(x < -4.0) & (y < SIDE_Y - 4.0)] = 0
        lidar.append(scan)
        goals.append(GEOM.ego_to_px(np.array([SIDE_Y - y0, 30.0])))  # 30 m down the side street, clipped
    goals = np.array(goals)
    goals = np.clip(goals, 1.0, GEOM.size_px - 2.0)  # inside the image, as render clips its goals
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 0, 3], poses[:, 1, 3] = route[:, 0], route[:, 1]
    for k, heading in enumerate(np.radians(route[:, 2])):
        poses[k, :2, :2] = [[math.cos(heading), -math.sin(heading)], [math.sin(heading), math.cos(heading)]]
    window = (np.arange(n) < N) & (s < SIDE_Y - 8.0)  # the turn window ends before the entry (at y = 32 m)
    split = np.where(np.arange(n) < N, 2, 1)  # the drives are of the test frames; the rest is the route on
    write_frames(path, lidar=np.array(lidar), gt=np.array(gt), poses=poses, goal_px=goals,
                 turn_id=np.where(window, 0, -1), goal_turn_deg=np.where(window, 90.0, 0.0), route_s_m=s,
                 turns_entry_s_m={0: SIDE_Y - 8.0}, geom=GEOM, split=split)  # fmt: skip
    return path
