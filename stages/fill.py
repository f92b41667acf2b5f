"""Non-learned fills of a scan: the floor that tells what learning adds.

``nearest``: every unknown pixel takes the class of the nearest pixel the scan saw, if that
pixel is within ``max_m``; farther pixels stay unknown. Within a few metres this is what
morphological closing of the classes does (it closes the lidar's ring gaps and small
shadows); it cannot invent a side street behind a building, which is what a model must learn.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from scipy.ndimage import distance_transform_edt

from stages import labels as L

#: Default reach of the nearest fill (m); chosen on the val split (docs/models.md).
NEAREST_MAX_M = 3.0


def nearest_fill(scan: np.ndarray, m_per_px: float, max_m: float = NEAREST_MAX_M) -> tuple[np.ndarray, np.ndarray]:
    """Fill a scan's unknown pixels with the class of the nearest seen pixel within ``max_m``.

    Parameters
    ----------
    scan : (H, W) uint8
        KITTI-360 ids, 0 = unknown.
    m_per_px : float
        Metres per pixel.
    max_m : float
        Farthest a class is carried (m).

    Returns
    -------
    filled : (H, W) uint8
        KITTI-360 ids.
    road_prob : (H, W) float32
        1 where the filled map is road, else 0 (a fill has no uncertainty to offer).
    """
    known = scan > 0
    if not known.any():
        return scan.copy(), np.zeros(scan.shape, np.float32)
    dist, (rr, cc) = distance_transform_edt(~known, return_indices=True)
    filled = np.where(dist * m_per_px <= max_m, scan[rr, cc], 0).astype(np.uint8)
    return filled, np.isin(filled, L.DEFAULT_FREE_IDS).astype(np.float32)


FILLS = {"nearest": nearest_fill}


def fill_file(
    frames_file: Path, out: Path, *, method: str = "nearest", split: str = "test", force: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[int, float]:  # fmt: skip
    """Fill the scans of a frames file's ``split``: an ``occplan.maps`` file scored like a
    model's (its row name is :data:`stages.catalog.FILL_DISPLAY` of the method).

    Returns
    -------
    frames : int
    fps : float
        Frames filled per second (the Table 1 FPS of the row).
    """
    from stages.catalog import FILL_DISPLAY
    from stages.errors import InputError
    from stages.io import artifacts as A
    from stages.io.frames import open_frames
    from stages.io.maps import create_map_stacks, create_maps, set_inference, write_map_frames
    from stages.render.split import split_rows

    if out.exists() and not force:
        raise InputError(out, "already exists; pass --force to replace it")
    fill = FILLS[method]
    with open_frames(frames_file) as f:
        geom = A.geometry_of(f)
        rows = split_rows(f["split"][...], split)
        if len(rows) == 0:
            raise InputError(frames_file, f"has no {split} frames")
        n, size = len(rows), geom.size_px
        params = {"fill": method, "split": split, "max_m": NEAREST_MAX_M}
        with create_maps(out, frames_file=frames_file, model=FILL_DISPLAY[method], geometry=geom, params=params,
                         force=force) as m:  # fmt: skip
            pred, road = create_map_stacks(m, n, size)
            seconds = 0.0
            for a in range(0, n, 256):
                scans = f["lidar"][rows[a : a + 256]]
                for k, scan in enumerate(scans):
                    t = time.perf_counter()
                    pred[a + k], road[a + k] = fill(scan, geom.m_per_px)
                    seconds += time.perf_counter() - t
                if progress is not None:
                    progress(min(a + 256, n), n)
            fps = n / seconds if seconds > 0 else float("nan")
            set_inference(m, fps, "cpu (1 thread)")
            write_map_frames(m, f["frame"][...][rows])
    return n, fps
