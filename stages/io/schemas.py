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

from stages.core import labels as L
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
    per_row: bool = False  # in each group rows/ROW of a scores file (ROW from its `rows` attribute)
    values: str = ""  # a rule of VALUE_RULES the values must keep ("" = any value of the dtype)


def _meta(*extra: Dataset) -> tuple[Dataset, ...]:
    """The frame ids and per-frame metadata every frames, skeleton and plan file holds."""
    return (
        Dataset("frame", "int32", values="increasing"), Dataset("split", "uint8"), Dataset("turn_id", "int32"),
        Dataset("difficulty", "uint8"), Dataset("goal_px", "float32", (2,), values="in_image"),
        Dataset("goal_turn_deg", "float32"), Dataset("route_s_m", "float64"), *extra,
    )  # fmt: skip


#: The datasets of each schema (docs/artifacts.md lists them with their meaning).
SCHEMA_DATASETS: dict[str, tuple[Dataset, ...]] = {
    "occplan.frames": _meta(
        Dataset("lidar", "uint8", ("S", "S"), values="class_id"), Dataset("gt", "uint8", ("S", "S"), values="class_id"),
        Dataset("pose", "float64", (4, 4)),
        Dataset("goal_clipped", "uint8", optional=True), Dataset("scan_points", "int32", optional=True),
        Dataset("labelled_fraction", "float32", optional=True),
        Dataset("turns/id", "int32", rows=False), Dataset("turns/first_frame", "int32", rows=False),
        Dataset("turns/last_frame", "int32", rows=False), Dataset("turns/heading_change_deg", "float32", rows=False),
        Dataset("turns/entry_s_m", "float32", rows=False), Dataset("turns/exit_s_m", "float32", rows=False),
    ),
    "occplan.maps": (
        Dataset("frame", "int32", values="increasing"), Dataset("pred", "uint8", ("S", "S"), values="class_id"),
        Dataset("road_prob", "float16", ("S", "S"), optional=True, values="probability"),
    ),
    "occplan.skeleton": _meta(
        Dataset("drivable", "uint8", ("S", "S"), per_layer=True, values="binary"),
        Dataset("skeleton", "uint8", ("S", "S"), per_layer=True, values="binary"),
        Dataset("waypoints", "float32", (2,), ragged=True, per_layer=True, values="in_image"),
        Dataset("kinds", "uint8", ragged=True, per_layer=True),
        Dataset("edges", "float32", (3,), ragged=True, per_layer=True, values="finite"),
        Dataset("branch_count", "int32", per_layer=True, values="pixel_count"),
        Dataset("road_px", "int32", per_layer=True, values="pixel_count"),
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
        Dataset("step_first_violation_m", "float32", ragged=True), Dataset("turns", "float32", (4,), ragged=True),
        Dataset("nuplan_score", "float32"), Dataset("comfortable", "uint8"), Dataset("max_offroad_m", "float32"),
        Dataset("offroad_events", "int32"), Dataset("progress_m", "float32"), Dataset("expert_progress_m", "float32"),
        Dataset("straight_speed_m_s", "float32"),
        Dataset("step_ttc_s", "float32", ragged=True),
    ),
    "occplan.scores": (
        Dataset("frame", "int32"), Dataset("group", "int64"), Dataset("turn_id", "int32"), Dataset("subset", "uint8"),
        Dataset("cluster", "int64"),
        # In rows/ROW/ for each ROW of the `rows` attribute: whether the row planned each frame,
        # whether its plan file had it, and ("*": every other dataset there) each metric's
        # per-frame values, NaN where the metric has none for a frame.
        Dataset("ok", "uint8", per_row=True, values="binary"),
        Dataset("present", "uint8", per_row=True, values="binary"),
        Dataset("*", "float64", per_row=True, values="finite_or_nan"),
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


#: What a dataset's values may be, beyond its dtype and shape: rule -> (check, what it asks).
#: A check takes the values read and the image size and returns the offending value or None.
#: Small datasets are checked when the file is opened; image stacks (a shape of ``"S"``) on
#: every read of them (:func:`read_rules`), so a reader of a few frames decompresses no more.
_KNOWN_ID = np.zeros(256, bool)
_KNOWN_ID[[lab.id for lab in L.LABELS]] = True


def _first(values: np.ndarray, bad: np.ndarray) -> Any:
    return values[bad].flat[0].item() if bad.any() else None


def _in_image(a: np.ndarray, size: int) -> Any:
    a = np.asarray(a, np.float64)
    return _first(a, ~(np.isfinite(a) & (a >= -1.0) & (a <= size)))  # a pixel of slack at the border


def _class_ids(a: np.ndarray) -> Any:
    # Every image read passes here: the label table's ids run 0..44 without a gap, so the max
    # decides (12 us a 256 px frame, against 220 us for the table lookup of every pixel).
    if a.dtype == np.uint8 and _KNOWN_ID[: int(a.max()) + 1].all():
        return None
    return _first(a, ~_KNOWN_ID[a])


def _probabilities(a: np.ndarray) -> Any:
    if a.dtype == np.float16:
        # On the bits: float16 comparisons are slow in numpy. A value in [0, 1] has bits <= 1.0's
        # (0x3C00) or is -0.0 (0x8000); NaN, inf, negatives and values above 1 have more.
        bits = a.view(np.uint16)
        if not ((bits > 0x3C00) & (bits != 0x8000)).any():
            return None
    return _first(a, ~((a >= 0) & (a <= 1)))


def _increasing(a: np.ndarray, size: int) -> Any:
    a = np.asarray(a)
    step = np.diff(a.astype(np.int64))
    return _first(a[1:], step <= 0) if a.size > 1 else None


VALUE_RULES: dict[str, tuple[Any, str]] = {
    "increasing": (_increasing, "holds the frame id {v} twice or out of order (frame ids are unique and increasing)"),
    "in_image": (_in_image, "holds {v}, not a finite position inside the {size} px image"),
    "finite": (lambda a, size: _first(a, ~np.isfinite(a)), "holds {v}, not a finite number"),
    "finite_or_nan": (lambda a, size: _first(a, np.isinf(a)), "holds {v}, neither a finite number nor NaN (none)"),
    "pixel_count": (lambda a, size: _first(a, (a < 0) | (a > size * size)),
                    "holds {v}, not a count of the {size} px image's pixels"),
    "class_id": (lambda a, size: _class_ids(a), "holds the class id {v}, which the label table lacks"),
    "probability": (lambda a, size: _probabilities(a), "holds {v}, not a probability in [0, 1]"),
    "binary": (lambda a, size: _first(a, a > 1), "holds {v}, not 0 or 1"),
}  # fmt: skip


def value_problem(rule: str, values: np.ndarray, size: int) -> str | None:
    """Why ``values`` break ``rule`` (naming the first offending value), or None."""
    check, says = VALUE_RULES[rule]
    a = np.asarray(values)
    if a.size == 0:
        return None
    bad = check(a, size)
    return None if bad is None else says.format(v=bad, size=size)


def _on_read(d: Dataset) -> bool:
    """Image stacks are checked as they are read, not when the file is opened."""
    return "S" in d.shape


def read_rules(schema: str) -> dict[str, str]:
    """Dataset base name -> the rule checked on every read of it, for a schema's image stacks."""
    return {d.name.rsplit("/", 1)[-1]: d.values for d in SCHEMA_DATASETS[schema] if d.values and _on_read(d)}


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
        if d.per_row:
            continue
        for layer in layers if d.per_layer else [""]:
            name = f"{layer}/{d.name}" if layer else d.name
            _check_one(f, path, name, d, size, rows, noun)
    per_row = [d for d in specs if d.per_row]
    if per_row:
        _check_rows(f, path, per_row, size, rows, noun)
    return rows


def _check_rows(f: Any, path: Path, specs: list[Dataset], size: int, rows: int, noun: str) -> None:
    """The groups ``rows/ROW`` of a scores file: the named datasets, and ``*`` for every other."""
    try:
        names = json.loads(f.attrs["rows"])
    except (ValueError, TypeError):
        raise InputError(path, "is damaged: its rows attribute is not valid JSON") from None
    if not isinstance(names, list) or not all(isinstance(x, str) for x in names):
        raise InputError(path, "is damaged: its rows attribute is not a list of row names")
    named = {d.name for d in specs if d.name != "*"}
    other = next((d for d in specs if d.name == "*"), None)
    for row in names:
        group = f"rows/{row}"
        if group not in f:
            raise InputError(path, f"names the row {row!r} but has no group {group!r}")
        for d in specs:
            if d.name != "*":
                _check_one(f, path, f"{group}/{d.name}", d, size, rows, noun)
        if other is not None:
            for key in f[group]:
                if key not in named:
                    _check_one(f, path, f"{group}/{key}", other, size, rows, noun)


def _check_one(f: Any, path: Path, name: str, d: Dataset, size: int, rows: int, noun: str = "frames") -> None:
    if d.ragged:
        for part, dtype, shape in (("values", d.dtype, d.shape), ("offsets", "int64", ())):
            _check_array(f, path, f"{name}/{part}", dtype, shape, size, None, d.optional)
        if f"{name}/offsets" in f and f[f"{name}/offsets"].shape[0] != rows + 1:
            raise InputError(path, f"dataset {name!r} holds {f[f'{name}/offsets'].shape[0] - 1} items, the file "
                             f"has {rows} {noun}")  # fmt: skip
        _check_values(f, path, f"{name}/values", d, size)
        return
    _check_array(f, path, name, d.dtype, d.shape, size, rows if d.rows else None, d.optional, noun)
    _check_values(f, path, name, d, size)


def _check_values(f: Any, path: Path, name: str, d: Dataset, size: int) -> None:
    if not d.values or _on_read(d) or name not in f:
        return
    problem = value_problem(d.values, f[name][...], size)
    if problem is not None:
        raise InputError(path, f"dataset {name!r} {problem}")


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
