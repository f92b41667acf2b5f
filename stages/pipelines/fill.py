"""``occplan inpaint --fill``: a non-learned fill of a frames file's scans into an ``occplan.maps`` file."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from stages.fill import FILLS, NEAREST_MAX_M


def fill_file(
    frames_file: Path, out: Path, *, method: str = "nearest", split: str = "test", force: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[int, float]:  # fmt: skip
    """Fill the scans of a frames file's ``split``: an ``occplan.maps`` file scored like a
    model's (its row name is :data:`stages.core.catalog.FILL_DISPLAY` of the method).

    Returns
    -------
    frames : int
    fps : float
        Frames filled per second (the Table 1 FPS of the row).
    """
    from stages.core.catalog import FILL_DISPLAY
    from stages.core.errors import InputError
    from stages.core.splits import split_rows
    from stages.io import artifacts as A
    from stages.io.frames import open_frames
    from stages.io.maps import create_map_stacks, create_maps, set_inference, write_map_frames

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
