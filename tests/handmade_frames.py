"""Frames files written by hand (through the real artifact writer), for tests that need a
sequence with a known answer."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from stages.geometry import BevGeometry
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
