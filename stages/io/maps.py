"""``occplan.maps`` artifacts: a model's predicted class maps for frames of an ``occplan.frames`` file.

Written by ``occplan inpaint`` (models issue) through :func:`write_maps`; read by the
planning stages. A maps file names its frames file (``frames_file`` attribute and its
hash in ``inputs``), whose poses and goals it shares.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

import h5py
import numpy as np

from stages.core.errors import InputError
from stages.core.geometry import BevGeometry
from stages.io.artifacts import (
    create_artifact,
    create_checked_dataset,
    create_frame_dataset,
    input_record,
    open_checked,
)


@contextlib.contextmanager
def create_maps(
    out: str | Path,
    *,
    frames_file: str | Path,
    model: str,
    geometry: BevGeometry,
    params: dict,
    force: bool = False,
    model_file: str | Path | None = None,
) -> Iterator[h5py.File]:
    """Open a new ``occplan.maps`` artifact (atomic, locked); the caller writes ``pred``, ``frame``
    (and ``road_prob``) and the ``fps`` / ``device`` attributes inside the ``with`` block.

    ``inputs`` records the frames file first (its hash links the maps to their frames),
    then the model file when given.
    """
    inputs = [input_record(frames_file)] + ([input_record(model_file)] if model_file is not None else [])
    with create_artifact(
        out, "occplan.maps", stage="inpaint", params=params, inputs=inputs, geometry=geometry, force=force
    ) as f:
        f.attrs["model"] = model
        f.attrs["frames_file"] = str(frames_file)
        yield f


def write_maps(
    out: str | Path,
    pred: np.ndarray,
    frames: np.ndarray,
    *,
    frames_file: str | Path,
    model: str,
    fps: float,
    device: str,
    geometry: BevGeometry,
    params: dict,
    road_prob: np.ndarray | None = None,
    force: bool = False,
    model_file: str | Path | None = None,
) -> None:
    """Write predicted class maps (N, H, W) uint8 KITTI-360 ids for frame ids (N,) in one go."""
    with create_maps(out, frames_file=frames_file, model=model, geometry=geometry, params=params, force=force,
                     model_file=model_file) as f:  # fmt: skip
        set_inference(f, fps, device)
        ds = create_frame_dataset(f, "pred", len(pred), pred.shape[1:], np.uint8)
        ds[...] = pred
        create_checked_dataset(f, "frame", np.asarray(frames, dtype=np.int32))
        if road_prob is not None:
            rp = create_frame_dataset(f, "road_prob", len(pred), pred.shape[1:], np.float16)
            rp[...] = road_prob.astype(np.float16)


def open_maps(path: str | Path) -> h5py.File:
    """Open and check an ``occplan.maps`` file (every dataset as declared in :mod:`stages.io.schemas`)."""
    return open_checked(path, "occplan.maps")


def create_map_stacks(m: h5py.File, n: int, size: int) -> tuple[h5py.Dataset, h5py.Dataset]:
    """The ``pred`` (uint8 ids) and ``road_prob`` (float16) stacks of N (size x size) maps, to fill."""
    return (create_frame_dataset(m, "pred", n, (size, size), np.uint8),
            create_frame_dataset(m, "road_prob", n, (size, size), np.float16))  # fmt: skip


def write_map_frames(m: h5py.File, frame_ids: np.ndarray) -> None:
    """The frame ids (rows of the frames file) the maps are of."""
    create_checked_dataset(m, "frame", np.asarray(frame_ids, dtype=np.int32))


def set_inference(m: h5py.File, fps: float, device: str) -> None:
    """Record how fast the maps were made (Table 1's FPS) and where, in a maps file being written."""
    m.attrs["fps"] = float(fps)
    m.attrs["device"] = device


def maps_row(maps: h5py.File) -> tuple[str, float]:
    """(row name, inference FPS) of an open maps file (NaN when not measured)."""
    model, fps = maps.attrs.get("model", "model"), maps.attrs.get("fps", float("nan"))
    try:
        fps = float(fps)
    except (TypeError, ValueError):
        raise InputError(Path(maps.filename), f"is damaged: its fps attribute is not a number ({fps!r})") from None
    if not isinstance(model, str):
        raise InputError(Path(maps.filename), "is damaged: its model attribute is not a row name")
    return model, fps


def maps_device(maps: h5py.File) -> str:
    """Where an open maps file's maps were made."""
    return str(maps.attrs.get("device", "cpu"))


def linked_frames_file(maps: h5py.File) -> Path:
    """The frames file a maps file was made from (relative paths are taken from the maps file's folder)."""
    p = Path(str(maps.attrs.get("frames_file", "")))
    if not str(p):
        raise InputError(Path(maps.filename), "names no frames file (attribute 'frames_file')")
    if not p.is_absolute() and not p.exists():
        p = Path(maps.filename).parent / p
    return p
