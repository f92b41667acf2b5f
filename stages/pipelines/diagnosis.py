"""The val diagnosis of a model (or a fill): map quality at the frames' size, as a planner sees it.

:func:`val_diagnosis` predicts evenly spread val frames of each frames file, optionally cleans
them (:mod:`stages.postprocess`), and scores them with :func:`stages.core.map_quality.map_quality`
against the aggregated maps: class IoU on the pixels the scan did not see, speckle per km²,
skeleton branch accuracy and ratio. GT's own speckle is the reference row.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from stages.core.geometry import BevGeometry
from stages.core.labels import to_compact
from stages.core.map_quality import speckle_per_km2
from stages.core.splits import split_rows
from stages.io import artifacts as A
from stages.io.frames import open_frames
from stages.metrics.map_quality import map_branches, map_quality
from stages.models.common import N_KNOWN

#: Val frames scored per frames file (evenly spread over its val split).
VAL_FRAMES_PER_FILE = 200


def val_frames(frames_files: list[Path], per_file: int) -> tuple[np.ndarray, np.ndarray, BevGeometry]:
    """Scans and aggregated maps (KITTI-360 ids) of ``per_file`` val frames of each file."""
    scans, maps, geom = [], [], None
    for path in frames_files:
        with open_frames(path) as f:
            geom = A.geometry_of(f)
            rows = split_rows(f["split"][...], "val")
            rows = rows[np.unique(np.linspace(0, len(rows) - 1, min(per_file, len(rows))).astype(int))]
            scans.append(f["lidar"][rows])
            maps.append(f["gt"][rows])
    assert geom is not None
    return np.concatenate(scans), np.concatenate(maps), geom


def val_diagnosis(
    frames_files: list[Path], out: Path, *, model_file: Path | None = None, fill: str | None = None,
    clean: bool = False, per_file: int = VAL_FRAMES_PER_FILE, device: str = "cpu",
) -> dict[str, float]:  # fmt: skip
    """Map-quality figures of a model's (or a fill's, or with neither GT's own) val maps; written
    to ``out`` (JSON) and returned.

    Parameters
    ----------
    frames_files : list of Path
        occplan.frames files; ``per_file`` val frames of each are scored.
    model_file : Path, optional
        An occplan.model file.
    fill : str, optional
        A non-learned fill of :data:`stages.fill.FILLS` instead of a model.
    clean : bool
        Clean the predictions first (:func:`stages.postprocess.clean_map`).
    """
    from stages.models.inference import predict_maps
    from stages.pipelines.models import load_trained, resolve_device
    from stages.postprocess import clean_map

    scans, gt, geom = val_frames(frames_files, per_file)
    y, x = to_compact(gt), to_compact(scans)
    if model_file is None and fill is None:  # GT's own figures: the reference
        figures = {"frames": float(len(y))}
        figures["road_islands_per_km2"], figures["road_holes_per_km2"] = speckle_per_km2(y, geom.m_per_px)
        figures["arms_per_frame"] = float(np.mean([len(a) for a in map_branches(y, geom, "gt").arms]))
    else:
        if model_file is not None:
            dev = resolve_device(device)
            model, tcfg, _, _ = load_trained(model_file, dev)
            pred = np.concatenate([predict_maps(model, scans[i : i + 8], tcfg.work_px, dev)[0]
                                   for i in range(0, len(scans), 8)])  # fmt: skip
        else:
            from stages.fill import FILLS

            pred = np.stack([FILLS[fill](s, geom.m_per_px)[0] for s in scans])  # type: ignore[index]
        if clean:
            pred = np.stack([clean_map(p, s, geom.m_per_px)[0] for p, s in zip(pred, scans, strict=True)])
        figures = {"frames": float(len(y)), **map_quality(to_compact(pred), x, y, geom, N_KNOWN)}
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".partial")
    tmp.write_text(json.dumps({k: (v if np.isfinite(v) else None) for k, v in figures.items()}, indent=1))
    os.replace(tmp, out)
    return figures
