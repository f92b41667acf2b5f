"""``occplan.skeleton`` and ``occplan.plans`` artifacts: written and read here, nowhere else.

Both hold the frame ids and per-frame metadata of the frames they were made from
(:func:`write_frame_meta`), the provenance that links them to their frames file (``layers``,
``source_file``, ``source_schema``, ``frames_sha256``, ``model``, ``fps``) and one group per
layer (``lidar``, ``gt``, ``pred``). Datasets are declared in :mod:`stages.io.schemas`.
"""

from __future__ import annotations

import contextlib
import json
import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from stages.core.codes import STATUSES
from stages.core.errors import InputError
from stages.core.geometry import BevGeometry
from stages.io import artifacts as A
from stages.io.frames import FRAME_META
from stages.io.schemas import layer_names

#: A per-frame image stack (N, H, W) of an open artifact, read row by row.
FrameStack = h5py.Dataset


@dataclass(frozen=True)
class Provenance:
    """What links a skeleton or plan file to the map it was made from."""

    layers: list[str]
    source_file: str
    source_schema: str
    frames_sha256: str
    model: str = ""
    fps: float = float("nan")


@contextlib.contextmanager
def create_layered(
    out: str | Path, schema: str, *, stage: str, params: Mapping[str, Any], inputs: list[dict[str, str]],
    geometry: BevGeometry, force: bool, frame: np.ndarray, meta: Mapping[str, np.ndarray], provenance: Provenance,
    extra_attrs: Mapping[str, Any] | None = None,
) -> Iterator[h5py.File]:  # fmt: skip
    """A new skeleton or plan file (atomic, locked) with its frame metadata and provenance
    written; the caller adds one group per layer (:func:`write_plan_layer`, :class:`SkeletonLayer`)."""
    with A.create_artifact(out, schema, stage=stage, params=params, inputs=inputs, geometry=geometry,
                           force=force) as f:  # fmt: skip
        write_frame_meta(f, frame=frame, meta=meta, provenance=provenance)
        for k, v in (extra_attrs or {}).items():
            f.attrs[k] = v
        yield f


def write_frame_meta(
    f: h5py.File, *, frame: np.ndarray, meta: Mapping[str, np.ndarray], provenance: Provenance
) -> None:
    """The frame ids, :data:`~stages.io.frames.FRAME_META` and provenance that skeleton and plan
    files share (docs/artifacts.md)."""
    f.attrs["layers"] = json.dumps(provenance.layers)
    f.attrs["source_file"] = provenance.source_file
    f.attrs["source_schema"] = provenance.source_schema
    f.attrs["frames_sha256"] = provenance.frames_sha256
    f.attrs["model"] = provenance.model
    f.attrs["fps"] = provenance.fps
    A.create_checked_dataset(f, "frame", np.asarray(frame, dtype=np.int32))
    for name, dtype in FRAME_META.items():
        A.create_checked_dataset(f, name, np.asarray(meta[name], dtype=dtype))


def write_plan_layer(
    f: h5py.File, layer: str, *, paths: list[np.ndarray], status: np.ndarray, cost_m: np.ndarray,
    expansions: np.ndarray, ms: np.ndarray, local_goal: np.ndarray, branch_count: np.ndarray, arms: list[np.ndarray],
) -> None:  # fmt: skip
    """One layer's group of an ``occplan.plans`` file (docs/artifacts.md); ``arms`` are
    :meth:`stages.planning.arms.Arms.as_rows` of each frame."""
    g = f.create_group(layer)
    A.write_ragged(g, "path", [np.asarray(p, dtype=np.float32).reshape(-1, 3) for p in paths])
    A.write_ragged(g, "arms", [np.asarray(a, dtype=np.float32).reshape(-1, 5) for a in arms])
    columns = {
        "status": status.astype(np.uint8), "success": (status == 0).astype(np.uint8),
        "cost_m": cost_m.astype(np.float32), "expansions": expansions.astype(np.int32), "ms": ms.astype(np.float32),
        "local_goal": local_goal.astype(np.float32), "branch_count": branch_count.astype(np.int32),
    }  # fmt: skip
    for name, data in columns.items():
        A.create_checked_dataset(g, name, data)


class SkeletonLayer:
    """One layer's group of an ``occplan.skeleton`` file, filled frame by frame."""

    def __init__(self, f: h5py.File, layer: str, n: int, size: int) -> None:
        self.g = f.create_group(layer)
        self.drivable = A.create_frame_dataset(self.g, "drivable", n, (size, size), np.uint8)
        self.skeleton = A.create_frame_dataset(self.g, "skeleton", n, (size, size), np.uint8)
        self.waypoints: list[np.ndarray] = []
        self.kinds: list[np.ndarray] = []
        self.edges: list[np.ndarray] = []
        self.arms: list[np.ndarray] = []
        self.branch = np.zeros(n, np.int32)
        self.road_px = np.zeros(n, np.int32)

    def add(self, k: int, drivable: np.ndarray, skeleton: np.ndarray, waypoints: np.ndarray, kinds: np.ndarray,
            edges: np.ndarray, branch_count: int, arms: np.ndarray) -> None:  # fmt: skip
        """Frame ``k``: its masks (H, W) bool, its waypoint graph and its arms' rows (A, 5)."""
        self.drivable[k] = drivable
        self.skeleton[k] = skeleton
        self.waypoints.append(waypoints.reshape(-1, 2).astype(np.float32))
        self.kinds.append(kinds.astype(np.uint8))
        self.edges.append(edges.reshape(-1, 3).astype(np.float32))
        self.arms.append(arms.reshape(-1, 5).astype(np.float32))
        self.branch[k] = branch_count
        self.road_px[k] = int(drivable.sum())

    def close(self) -> None:
        """Write the ragged graph datasets and the per-frame counts."""
        A.write_ragged(self.g, "waypoints", self.waypoints)
        A.write_ragged(self.g, "kinds", self.kinds)
        A.write_ragged(self.g, "edges", self.edges)
        A.write_ragged(self.g, "arms", self.arms)
        A.create_checked_dataset(self.g, "branch_count", self.branch)
        A.create_checked_dataset(self.g, "road_px", self.road_px)


def open_plans(path: str | Path) -> h5py.File:
    """Open and check an ``occplan.plans`` file (every dataset as :mod:`stages.io.schemas` declares)."""
    return A.open_checked(path, "occplan.plans")


def open_skeleton(path: str | Path) -> h5py.File:
    """Open and check an ``occplan.skeleton`` file."""
    return A.open_checked(path, "occplan.skeleton")


def provenance_of(f: h5py.File, path: Path) -> Provenance:
    """The provenance attributes of an open skeleton or plan file (``fps`` must be a number)."""
    fps = f.attrs.get("fps", math.nan)
    if not isinstance(fps, (int, float, np.integer, np.floating)) or isinstance(fps, bool):
        raise InputError(path, f"has an fps attribute that is not a number ({fps!r})")
    return Provenance(layer_names(f, path), str(f.attrs.get("source_file", "")), str(f.attrs.get("source_schema", "")),
                      str(f.attrs.get("frames_sha256", "")), str(f.attrs.get("model", "")), float(fps))  # fmt: skip


def recorded_inputs(f: h5py.File) -> list[dict[str, str]]:
    """The ``inputs`` provenance record of an open artifact (``[]`` when it is unreadable)."""
    try:
        inputs = json.loads(f.attrs.get("inputs", "[]"))
    except (ValueError, TypeError):
        return []
    return inputs if isinstance(inputs, list) else []


@dataclass
class LayerPlans:
    """One layer's plans, a row per frame: paths ``(K, 3)`` px, px, rad; status; local goal;
    branches; arms ``(A, 5)`` (:meth:`stages.planning.arms.Arms.from_rows`)."""

    path: list[np.ndarray]
    status: np.ndarray
    success: np.ndarray
    local_goal: np.ndarray
    branch_count: np.ndarray
    arms: list[np.ndarray]


@dataclass
class PlansFile:
    """What scoring and drawing read from one ``occplan.plans`` file."""

    path: Path
    provenance: Provenance
    frame: np.ndarray
    meta: dict[str, np.ndarray]
    geometry: BevGeometry
    layers: dict[str, LayerPlans] = field(default_factory=dict)
    mask_rule: str = "legacy"  # the planner's mask rule (files before it was recorded: legacy)


def check_plan_values(path: Path, layer: str, plans: LayerPlans, size_px: int, n_statuses: int) -> None:
    """InputError naming the file and the dataset when a layer's values are not plans of an image
    of ``size_px``: paths finite and inside the image (a pixel of slack at the border),
    statuses known, success exactly where the status is ``ok``, local goals inside the image
    (or NaN: none), branch counts within what an image's skeleton can hold."""
    lo, hi = -1.0, size_px
    lengths = np.array([len(p) for p in plans.path], np.int64)
    if lengths.sum():
        poses = np.concatenate([np.asarray(p, np.float64).reshape(-1, 3) for p in plans.path])
        bad = ~(np.isfinite(poses).all(axis=1) & ((poses[:, :2] >= lo) & (poses[:, :2] <= hi)).all(axis=1))
        if bad.any():
            k = int(np.searchsorted(np.cumsum(lengths), int(np.argmax(bad)), side="right"))
            raise InputError(path, f"has a {layer}/path (row {k}) that is not finite or leaves the {size_px} px image")
    status = np.asarray(plans.status)
    if status.size and int(status.max()) >= n_statuses:
        raise InputError(path, f"has a {layer}/status outside its status_names ({int(status.max())})")
    if not np.array_equal(np.asarray(plans.success, bool), status == 0):
        raise InputError(path, f"has a {layer}/success that disagrees with its {layer}/status")
    goal = np.asarray(plans.local_goal, np.float64).reshape(-1, 2)
    known = goal[np.isfinite(goal).all(axis=1)]
    if np.any(np.isinf(goal)) or np.any((known < lo) | (known > hi)):
        raise InputError(path, f"has a {layer}/local_goal outside the {size_px} px image")
    bc = np.asarray(plans.branch_count)
    if bc.size and (int(bc.min()) < 0 or int(bc.max()) > size_px * size_px):
        raise InputError(path, f"has a {layer}/branch_count no skeleton of the image can have ({int(bc.max())})")


def read_plans(path: str | Path) -> PlansFile:
    """Every layer's plans and the frame metadata of a plan file, checked (one line naming it
    when it is unusable)."""
    path = Path(path)
    with open_plans(path) as f:
        prov = provenance_of(f, path)
        if not prov.frames_sha256:
            raise InputError(path, "does not record which frames file it was planned from; plan it again")
        out = PlansFile(path, prov, f["frame"][...], {k: f[k][...] for k in FRAME_META}, A.geometry_of(f),
                        mask_rule=str(f.attrs.get("mask_rule", "legacy")))  # fmt: skip
        try:
            n_statuses = len(json.loads(str(f.attrs.get("status_names", "[]")))) or len(STATUSES)
        except ValueError:
            raise InputError(path, "is damaged: its status_names attribute is not JSON") from None
        for layer in prov.layers:
            g = f[layer]
            out.layers[layer] = LayerPlans(A.read_ragged(g, "path"), g["status"][...], g["success"][...].astype(bool),
                                           g["local_goal"][...], g["branch_count"][...].astype(np.int64),
                                           A.read_ragged(g, "arms"))  # fmt: skip
            check_plan_values(path, layer, out.layers[layer], out.geometry.size_px, n_statuses)
    return out


def plan_frames(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(frame ids, turn ids) of a plan file."""
    with open_plans(path) as f:
        return f["frame"][...], f["turn_id"][...]
