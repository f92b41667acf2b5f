"""Every artifact's datasets, declared once: name, dtype, per-row shape, and which rows they count.

A reader opens an artifact through :func:`stages.io.artifacts.open_artifact` (seal, schema,
version) and then :func:`check_datasets`, which refuses, in one sentence naming the file and
the dataset, any file whose datasets disagree with the declaration: missing, another dtype,
another shape, a row short. The seal says a file is what its writer wrote; this says the writer
wrote what this occplan reads (a re-sealed edit, or a file of another tool, passes the seal).

Shapes: a per-row shape of ints, ``"S"`` for the file's ``size_px`` and ``"*"`` for any length.
Rows: ``"frame"`` datasets have one row per entry of the file's ``frame`` dataset; a ragged
dataset (``NAME/values`` + ``NAME/offsets``) has one item per frame. ``per_layer`` datasets
live in each group named by the file's ``layers`` attribute (skeleton and plan files).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from stages.core.errors import InputError


@dataclass(frozen=True)
class Dataset:
    """One dataset of an artifact (see the module docstring)."""

    name: str
    dtype: str
    shape: tuple[int | str, ...] = ()
    rows: bool = True
    ragged: bool = False
    per_layer: bool = False
    optional: bool = False


def _meta(*extra: Dataset) -> tuple[Dataset, ...]:
    """The frame ids and per-frame metadata every frames, skeleton and plan file holds."""
    return (
        Dataset("frame", "int32"), Dataset("split", "uint8"), Dataset("turn_id", "int32"),
        Dataset("difficulty", "uint8"), Dataset("goal_px", "float32", (2,)), Dataset("goal_turn_deg", "float32"),
        Dataset("route_s_m", "float64"), *extra,
    )  # fmt: skip


#: The datasets of each schema (docs/artifacts.md lists them with their meaning).
SCHEMA_DATASETS: dict[str, tuple[Dataset, ...]] = {
    "occplan.frames": _meta(
        Dataset("lidar", "uint8", ("S", "S")), Dataset("gt", "uint8", ("S", "S")), Dataset("pose", "float64", (4, 4)),
        Dataset("goal_clipped", "uint8", optional=True), Dataset("scan_points", "int32", optional=True),
        Dataset("labelled_fraction", "float32", optional=True),
        Dataset("turns/id", "int32", rows=False), Dataset("turns/first_frame", "int32", rows=False),
        Dataset("turns/last_frame", "int32", rows=False), Dataset("turns/heading_change_deg", "float32", rows=False),
        Dataset("turns/entry_s_m", "float32", rows=False), Dataset("turns/exit_s_m", "float32", rows=False),
    ),
    "occplan.maps": (
        Dataset("frame", "int32"), Dataset("pred", "uint8", ("S", "S")),
        Dataset("road_prob", "float16", ("S", "S"), optional=True),
    ),
    "occplan.skeleton": _meta(
        Dataset("drivable", "uint8", ("S", "S"), per_layer=True),
        Dataset("skeleton", "uint8", ("S", "S"), per_layer=True),
        Dataset("waypoints", "float32", (2,), ragged=True, per_layer=True),
        Dataset("kinds", "uint8", ragged=True, per_layer=True),
        Dataset("edges", "float32", (3,), ragged=True, per_layer=True),
        Dataset("branch_count", "int32", per_layer=True), Dataset("road_px", "int32", per_layer=True),
        Dataset("arms", "float32", (5,), ragged=True, per_layer=True),
    ),
    "occplan.plans": _meta(
        Dataset("path", "float32", (3,), ragged=True, per_layer=True), Dataset("status", "uint8", per_layer=True),
        Dataset("success", "uint8", per_layer=True), Dataset("cost_m", "float32", per_layer=True),
        Dataset("expansions", "int32", per_layer=True), Dataset("ms", "float32", per_layer=True),
        Dataset("local_goal", "float32", (2,), per_layer=True), Dataset("branch_count", "int32", per_layer=True),
        Dataset("arms", "float32", (5,), ragged=True, per_layer=True),
    ),
    "occplan.drive": (
        Dataset("frame", "int32"), Dataset("turn_id", "int32"), Dataset("difficulty", "uint8"),
        Dataset("goal_turn_deg", "float32"), Dataset("route_s_m", "float64"),
        Dataset("path", "float32", (3,), ragged=True), Dataset("status", "uint8"), Dataset("reused", "uint8"),
        Dataset("local_goal", "float32", (2,)), Dataset("unsafe_share", "float32"), Dataset("takes_turn", "int8"),
        *(Dataset(k, "float32") for k in ("depth_m", "first_violation_m", "unknown_share", "violation_seen",
                                          "end_to_route_m")),
        Dataset("stability_m", "float32"), Dataset("heading_change_deg", "float32"),
        *(Dataset(f"ms_{s}", "float32") for s in ("inpaint", "skeleton", "plan", "total")),
    ),
    # Rows are episodes (the "episode" dataset: each one's seed); ragged datasets hold one item per episode.
    "occplan.sim": (
        Dataset("episode", "int64"), Dataset("outcome", "uint8"), Dataset("route_completion", "float32"),
        Dataset("route_length_m", "float32"), Dataset("time_s", "float32"), Dataset("distance_m", "float32"),
        Dataset("noncompliant_m", "float32"), Dataset("collision_label", "uint8"), Dataset("driving_score", "float32"),
        Dataset("trail", "float64", (5,), ragged=True), Dataset("step_ms", "float32", (7,), ragged=True),
        Dataset("step_status", "uint8", ragged=True), Dataset("step_reused", "uint8", ragged=True),
        Dataset("step_safe", "uint8", ragged=True), Dataset("step_depth_m", "float32", ragged=True),
        Dataset("step_first_violation_m", "float32", ragged=True), Dataset("turns", "float32", (3,), ragged=True),
    ),
    "occplan.scores": (
        Dataset("frame", "int32"), Dataset("group", "int64"), Dataset("turn_id", "int32"), Dataset("subset", "uint8"),
        Dataset("cluster", "int64"),
    ),
    # A model's weights are checked against the network they load into (stages.pipelines.models).
    "occplan.model": (),
    "occplan.calibration": (
        Dataset("band_temperature", "float64", rows=False), Dataset("band_pixels", "int64", rows=False),
        Dataset("band_ece_before", "float64", rows=False), Dataset("band_ece_after", "float64", rows=False),
        Dataset("box_x", "float64", rows=False), Dataset("box_y", "float64", rows=False),
    ),
    "occplan.reliability": (
        Dataset("band_pixels", "int64", rows=False), Dataset("band_ece_raw", "float64", rows=False),
        Dataset("band_ece_calibrated", "float64", rows=False),
        *(Dataset(f"{d}_{k}", t, rows=False) for d in ("pixel_raw", "pixel_calibrated", "box_raw", "box_calibrated")
          for k, t in (("mean_prob", "float64"), ("frequency", "float64"), ("count", "int64"))),
    ),
}  # fmt: skip


#: The dataset whose length is a file's row count, where it is not ``frame``.
ROW_DATASET = {"occplan.sim": "episode"}


def layer_names(f: Any, path: Path) -> list[str]:
    """The ``layers`` attribute of a skeleton or plan file: a JSON list of group names."""
    try:
        layers = json.loads(f.attrs["layers"])
    except (ValueError, TypeError):
        raise InputError(path, "is damaged: its layers attribute is not valid JSON") from None
    if not isinstance(layers, list) or not all(isinstance(x, str) for x in layers):
        raise InputError(path, "is damaged: its layers attribute is not a list of layer names")
    for layer in layers:
        if layer not in f:
            raise InputError(path, f"names the layer {layer!r} but has no group of that name")
    return layers


def _shape_text(shape: tuple[int | str, ...], size: int) -> tuple[int | None, ...]:
    return tuple(size if s == "S" else (None if s == "*" else int(s)) for s in shape)


def _fits(got: tuple[int, ...], want: tuple[int | None, ...]) -> bool:
    return len(got) == len(want) and all(w is None or g == w for g, w in zip(got, want, strict=True))


def check_datasets(f: Any, path: Path, schema: str) -> int:
    """Refuse a file whose datasets disagree with :data:`SCHEMA_DATASETS`; returns its row count.

    Raises
    ------
    InputError
        One sentence naming the file and the first dataset that disagrees.
    """
    specs = SCHEMA_DATASETS[schema]
    size = int(f.attrs.get("size_px", -1))
    row_key = ROW_DATASET.get(schema, "frame")
    rows = int(f[row_key].shape[0]) if row_key in f else 0
    noun = f"{row_key}s"
    layers = layer_names(f, path) if any(d.per_layer for d in specs) else [""]
    for d in specs:
        for layer in layers if d.per_layer else [""]:
            name = f"{layer}/{d.name}" if layer else d.name
            _check_one(f, path, name, d, size, rows, noun)
    return rows


def _check_one(f: Any, path: Path, name: str, d: Dataset, size: int, rows: int, noun: str = "frames") -> None:
    if d.ragged:
        for part, dtype, shape in (("values", d.dtype, d.shape), ("offsets", "int64", ())):
            _check_array(f, path, f"{name}/{part}", dtype, shape, size, None, d.optional)
        if f"{name}/offsets" in f and f[f"{name}/offsets"].shape[0] != rows + 1:
            raise InputError(path, f"dataset {name!r} holds {f[f'{name}/offsets'].shape[0] - 1} items, the file "
                             f"has {rows} {noun}")  # fmt: skip
        return
    _check_array(f, path, name, d.dtype, d.shape, size, rows if d.rows else None, d.optional, noun)


def _check_array(f: Any, path: Path, name: str, dtype: str, shape: tuple[int | str, ...], size: int,
                 rows: int | None, optional: bool, noun: str = "frames") -> None:  # fmt: skip
    if name not in f:
        if optional:
            return
        raise InputError(path, f"has no dataset {name!r}")
    ds = f[name]
    if not hasattr(ds, "dtype"):
        raise InputError(path, f"{name!r} is a group, not a dataset")
    # A ragged value array may be empty (no item has any element): then its dtype and rank are moot.
    if name.endswith("/values") and ds.shape[:1] == (0,):
        return
    if np.dtype(ds.dtype) != np.dtype(dtype):
        raise InputError(path, f"dataset {name!r} has dtype {ds.dtype}, expected {np.dtype(dtype)}")
    tail = _shape_text(shape, size)
    if not _fits(tuple(ds.shape[1:]), tail) or ds.ndim != 1 + len(tail):
        want = ("N", *("*" if t is None else t for t in tail))
        raise InputError(path, f"dataset {name!r} has shape {tuple(ds.shape)}, expected ({', '.join(map(str, want))})")
    if rows is not None and ds.shape[0] != rows:
        raise InputError(path, f"dataset {name!r} has {ds.shape[0]} rows, the file has {rows} {noun}")
