"""Reading ``occplan.frames`` artifacts (written by :mod:`stages.pipelines.render`)."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

from stages.core.errors import InputError
from stages.io.artifacts import create_checked_dataset, create_frame_dataset, open_checked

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
    """Open and check an ``occplan.frames`` file (schema, version, every dataset's dtype, shape and
    row count as :data:`stages.io.schemas.SCHEMA_DATASETS` declares them, finite poses)."""
    return open_checked(path, "occplan.frames", _finite_poses)


def _finite_poses(f: h5py.File, path: Path) -> None:
    if not np.all(np.isfinite(f["pose"][...])):
        raise InputError(path, "dataset 'pose' holds non-finite transforms")


def frames_path(seq: int, data_dir: Path = Path("data"), dataset: str = "kitti360") -> Path:
    """Where ``occplan render`` writes a sequence's frames file by default: ``data/frames_seqNN.h5``
    (KITTI-360, or the synthetic town), ``data/frames_skNN.h5`` (SemanticKITTI)."""
    return data_dir / (f"frames_sk{seq:02d}.h5" if dataset == "semantickitti" else f"frames_seq{seq:02d}.h5")


def turn_windows(path: str | Path, split: str | None = None) -> list[tuple[int, int]]:
    """(first, last) frame id of each turn event's window in ``split``, in the file's order."""
    from stages.core.splits import split_rows

    with open_frames(path) as f:
        ids, turn = f["frame"][...], f["turn_id"][...]
        rows = split_rows(f["split"][...], split)
    rows = rows[turn[rows] >= 0]
    order = list(dict.fromkeys(int(t) for t in turn[rows]))
    return [(int(ids[rows][turn[rows] == t].min()), int(ids[rows][turn[rows] == t].max())) for t in order]


def write_frames_header(
    f: h5py.File, *, seq: int, source: str, frames_without_pose: int, frames_without_scan: int,
    turns: dict[str, np.ndarray], columns: dict[str, np.ndarray],
) -> None:  # fmt: skip
    """What a frames file holds besides its images: where it came from, its turn events
    (``turns/*``) and its per-frame columns (pose, frame, split, ...; :mod:`stages.io.schemas`)."""
    f.attrs["seq"] = seq
    f.attrs["source"] = source
    f.attrs["frames_without_pose"] = frames_without_pose
    f.attrs["frames_without_scan"] = frames_without_scan
    g = f.create_group("turns")
    for name, column in turns.items():
        create_checked_dataset(g, name, column)
    for name, column in columns.items():
        create_checked_dataset(f, name, column)


def create_frame_stacks(f: h5py.File, n: int, size: int) -> dict[str, h5py.Dataset]:
    """The per-frame stacks of a frames file, to fill: ``lidar`` and ``gt`` (N, size, size) uint8
    ids, ``scan_points`` (N,) int32 and ``labelled_fraction`` (N,) float32."""
    return {"lidar": create_frame_dataset(f, "lidar", n, (size, size), np.uint8),
            "gt": create_frame_dataset(f, "gt", n, (size, size), np.uint8),
            "scan_points": create_frame_dataset(f, "scan_points", n, (), np.int32),
            "labelled_fraction": create_frame_dataset(f, "labelled_fraction", n, (), np.float32)}  # fmt: skip


def sequence_identity(f: h5py.File) -> dict[str, object]:
    """Which recording a frames file renders: its source (``synthetic``, ``kitti360``,
    ``semantickitti``), sequence number and dataset root, as a model's provenance keeps them
    (``occplan inpaint`` warns on frames of a sequence its model trained on)."""
    try:
        root = json.loads(f.attrs.get("params", "{}")).get("root", "")
    except (ValueError, TypeError, AttributeError):
        root = ""
    return {"source": str(f.attrs.get("source", "")), "seq": int(f.attrs.get("seq", -1)), "root": str(root)}
