"""Post-processing of predicted maps a planner would do anyway: no region smaller than a car.

A GAN's map is speckled: isolated pixels of one class inside another (a road pixel in a
building, a sidewalk speck in the road). No street holds a region smaller than a car, so
:func:`clean_map` gives every predicted region smaller than :data:`SPECK_M2` (of any class)
the class around it. Observed pixels never change, and a region that holds an observed pixel
is kept whatever its size (a lidar-seen pole is real). It applies to every model's maps alike
(``occplan clean``), and the tables report it as its own row, "<model> + cleanup".

The road probability follows the class: a pixel that changes class takes the road
probability of the pixel whose class it took.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
from scipy.ndimage import distance_transform_edt

from stages import labels as L
from stages.metrics.map_quality import SPECK_M2

#: Suffix of a cleaned row's name in the tables.
CLEANUP_SUFFIX = " + cleanup"


def speck_mask(pred: np.ndarray, scan: np.ndarray, m_per_px: float, min_region_m2: float = SPECK_M2) -> np.ndarray:
    """(H, W) bool: pixels of 8-connected one-class regions of ``pred`` smaller than
    ``min_region_m2`` that hold no pixel the scan saw.

    Parameters
    ----------
    pred, scan : (H, W) uint8
        Predicted class map and the scan it was predicted from (any class ids, 0 = unknown).
    m_per_px : float
        Metres per pixel.
    min_region_m2 : float
        Smallest region kept (m²).
    """
    max_px = min_region_m2 / (m_per_px * m_per_px)
    seen = scan > 0
    specks = np.zeros(pred.shape, bool)
    for c in np.unique(pred):
        n, lab, stats, _ = cv2.connectedComponentsWithStats((pred == c).astype(np.uint8), connectivity=8)
        small = stats[:, cv2.CC_STAT_AREA] < max_px
        small[0] = False  # label 0 is everything not of class c
        if not small.any():
            continue
        observed = np.zeros(n, bool)
        observed[np.unique(lab[seen])] = True
        specks |= (small & ~observed)[lab]
    return specks


def clean_map(
    pred: np.ndarray, scan: np.ndarray, m_per_px: float, road_prob: np.ndarray | None = None,
    min_region_m2: float = SPECK_M2,
) -> tuple[np.ndarray, np.ndarray | None]:  # fmt: skip
    """``pred`` (H, W) uint8 with every speck (:func:`speck_mask`) given the class of the nearest
    pixel outside any speck; ``road_prob`` (H, W), when given, follows the same pixels.

    Returns
    -------
    cleaned : (H, W) uint8
    road_prob : (H, W) float32 or None
    """
    specks = speck_mask(pred, scan, m_per_px, min_region_m2)
    if not specks.any() or specks.all():
        return pred.copy(), None if road_prob is None else road_prob.astype(np.float32)
    _, (rr, cc) = distance_transform_edt(specks, return_indices=True)
    cleaned = pred[rr, cc]
    prob = None if road_prob is None else road_prob.astype(np.float32)[rr, cc]
    return cleaned.astype(np.uint8), prob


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
    from stages.errors import InputError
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
