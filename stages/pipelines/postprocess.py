"""``occplan clean``: a maps file with its predicted specks removed, as a new ``occplan.maps`` file."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from stages.core import labels as L
from stages.core.map_quality import SPECK_M2
from stages.postprocess import CLEANUP_SUFFIX, clean_map


def clean_maps_file(
    maps_file: Path, out: Path, *, min_region_m2: float = SPECK_M2, force: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[int, float]:  # fmt: skip
    """Clean every map of an ``occplan.maps`` file into a new one (row "<model> + cleanup").

    Returns
    -------
    frames : int
    fps : float
        Frames per second of the model and the cleanup together (the row's Table 1 FPS).
    """
    from stages.core.errors import InputError
    from stages.io import artifacts as A
    from stages.io.frames import open_frames
    from stages.io.maps import (
        create_map_stacks,
        create_maps,
        linked_frames_file,
        maps_device,
        maps_row,
        open_maps,
        set_inference,
        write_map_frames,
    )

    if out.exists() and not force:
        raise InputError(out, "already exists; pass --force to replace it")
    if Path(out).resolve() == Path(maps_file).resolve():
        raise InputError(out, "is the maps file being cleaned; write the cleaned maps elsewhere")
    with open_maps(maps_file) as m:
        frames_file = linked_frames_file(m)
        geom = A.geometry_of(m)
        ids = m["frame"][...]
        model, model_fps = maps_row(m)
        with open_frames(frames_file) as f:
            index = {int(v): i for i, v in enumerate(f["frame"][...])}
            missing = [int(v) for v in ids if int(v) not in index]
            if missing:
                raise InputError(maps_file, f"holds frame {missing[0]}, which {frames_file} does not")
            rows = np.array([index[int(v)] for v in ids], dtype=np.int64)
            n, size = len(ids), geom.size_px
            params = {"cleanup": "regions smaller than a car", "min_region_m2": float(min_region_m2),
                      "maps_file": str(maps_file)}  # fmt: skip
            with create_maps(out, frames_file=frames_file, model=model + CLEANUP_SUFFIX, geometry=geom,
                             params=params, force=force, model_file=maps_file) as o:  # fmt: skip
                pred, road = create_map_stacks(o, n, size)
                has_prob = "road_prob" in m
                seconds = 0.0
                for a in range(0, n, 256):
                    b = min(a + 256, n)
                    scans = f["lidar"][np.sort(rows[a:b])]
                    order = np.argsort(np.argsort(rows[a:b]))  # h5py reads ascending rows
                    maps = m["pred"][a:b]
                    probs = m["road_prob"][a:b] if has_prob else np.isin(maps, L.DEFAULT_FREE_IDS).astype(np.float32)
                    for k in range(b - a):
                        t = time.perf_counter()
                        pred[a + k], prob = clean_map(maps[k], scans[order[k]], geom.m_per_px, probs[k], min_region_m2)
                        road[a + k] = prob
                        seconds += time.perf_counter() - t
                    if progress is not None:
                        progress(b, n)
                per_frame = seconds / max(n, 1) + (1.0 / model_fps if model_fps > 0 else 0.0)
                fps = 1.0 / per_frame if per_frame > 0 else float("nan")
                set_inference(o, fps, maps_device(m))
                write_map_frames(o, ids)
    return n, fps
