"""Reading ``occplan.frames`` artifacts (written by :mod:`stages.render.pipeline`)."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from stages.errors import InputError
from stages.io.artifacts import open_artifact

#: Datasets every reader of ``occplan.frames`` may rely on: name -> (dtype, ndim).
FRAMES_DATASETS: dict[str, tuple[type, int]] = {
    "lidar": (np.uint8, 3),
    "gt": (np.uint8, 3),
    "pose": (np.float64, 3),
    "frame": (np.int32, 1),
    "split": (np.uint8, 1),
    "turn_id": (np.int32, 1),
    "difficulty": (np.uint8, 1),
    "goal_px": (np.float32, 2),
    "goal_turn_deg": (np.float32, 1),
    "route_s_m": (np.float64, 1),
}


#: Per-frame metadata that travels from a frames file into the skeleton and plan files made
#: from it (name -> dtype): what scoring needs besides the paths.
FRAME_META: dict[str, type] = {
    "goal_px": np.float32,
    "split": np.uint8,
    "turn_id": np.int32,
    "difficulty": np.uint8,
    "goal_turn_deg": np.float32,
    "route_s_m": np.float64,
}


def open_frames(path: str | Path) -> h5py.File:
    """Open and check an ``occplan.frames`` file (schema, version, datasets, shapes, finite poses)."""
    f = open_artifact(path, "occplan.frames", datasets=FRAMES_DATASETS)
    try:
        n = f["frame"].shape[0]
        size = int(f.attrs.get("size_px", -1))
        for name in FRAMES_DATASETS:
            if f[name].shape[0] != n:
                raise InputError(path, f"dataset {name!r} has {f[name].shape[0]} frames, 'frame' has {n}")
        for name in ("lidar", "gt"):
            if f[name].shape[1:] != (size, size):
                raise InputError(
                    path, f"dataset {name!r} has images of {f[name].shape[1:]}, the file says size_px {size}"
                )
        if f["pose"].shape[1:] != (4, 4) or not np.all(np.isfinite(f["pose"][...])):
            raise InputError(path, "dataset 'pose' is not (N, 4, 4) finite transforms")
    except BaseException:
        f.close()
        raise
    return f


def frames_path(seq: int, data_dir: Path = Path("data")) -> Path:
    """Where ``occplan render`` writes a sequence's frames file by default: ``data/frames_seqNN.h5``."""
    return data_dir / f"frames_seq{seq:02d}.h5"


def turn_windows(path: str | Path, split: str | None = None) -> list[tuple[int, int]]:
    """(first, last) frame id of each turn event's window in ``split``, in the file's order."""
    from stages.render.split import split_rows

    with open_frames(path) as f:
        ids, turn = f["frame"][...], f["turn_id"][...]
        rows = split_rows(f["split"][...], split)
    rows = rows[turn[rows] >= 0]
    order = list(dict.fromkeys(int(t) for t in turn[rows]))
    return [(int(ids[rows][turn[rows] == t].min()), int(ids[rows][turn[rows] == t].max())) for t in order]
