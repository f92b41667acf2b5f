"""Figures drawn from artifacts: the paper's Figures 1 and 3 for one frame of some plan files.

:mod:`stages.viz` draws arrays; this module reads the plan files (and the map files they
were planned on) through the checked readers and hands :mod:`stages.viz` the panels. It is
what ``occplan show --plan`` and ``occplan reproduce`` both draw with.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from stages.core.calibration import CalibrationCheck, Reliability
from stages.core.codes import STATUSES
from stages.core.errors import InputError
from stages.core.geometry import BevGeometry
from stages.io import artifacts as A
from stages.io.plans import read_plans
from stages.pipelines.plan import open_layers
from stages.planning.frame import skeletonize_frame, start_pose
from stages.viz import PlanPanel, figure1, plan_figure

#: Column order of Figure 3: OL, GT, then models in the order given.
_LAYER_ORDER = {"lidar": 0, "gt": 1}


def plan_panels(plan_path: str | Path, frame_id: int) -> tuple[list[PlanPanel] | None, BevGeometry]:
    """One :class:`~stages.viz.PlanPanel` per layer of a plan file for one frame.

    Returns
    -------
    panels : list of PlanPanel, or None
        None when the plan file has no plan for ``frame_id``.
    geom : BevGeometry
        The plan file's BEV geometry.
    """
    p = read_plans(plan_path)
    geom = p.geometry
    rows = np.nonzero(p.frame == frame_id)[0]
    if len(rows) == 0:
        return None, geom
    k = int(rows[0])
    layers = p.provenance.layers
    source = Path(p.provenance.source_file)
    model = p.provenance.model or "IM"
    rule = p.mask_rule
    planned = {name: (lp.path[k], lp.local_goal[k], STATUSES[int(lp.status[k])]) for name, lp in p.layers.items()}
    goal_px = p.meta["goal_px"][k]
    panels = []
    with open_layers(source) as src:
        hit = np.nonzero(src.frame == frame_id)[0]
        if len(hit) == 0:
            raise InputError(source, f"has no frame {frame_id}, which {Path(plan_path).name} planned")
        r = int(hit[0])
        for name in layers:
            fs = skeletonize_frame(src.layers[name][r], name, src.geom, scan=src.scan(r), rule=rule)
            path, local, status = planned[name]
            label = {"lidar": "OL", "gt": "GT"}.get(name, model)
            panels.append(
                PlanPanel(
                    label, name, src.layers[name][r], fs.drivable, fs.graph.skeleton, fs.graph.waypoints, path,
                    start_pose(src.geom), None if np.isnan(local).any() else local, goal_px, status,
                )
            )  # fmt: skip
    return panels, geom


def plan_picture(plan_files: list[Path], frame_id: int, title: str, scale: int = 2, figure: int = 3) -> np.ndarray:
    """Figure 3 (a column per layer of every plan file: OL, GT, then the models in the order
    given) or Figure 1 (lidar BEV, the first model's map, its skeleton, its path; the GT stands
    in when no model is given), as an (H, W, 3) uint8 RGB image.

    Raises
    ------
    InputError
        A plan file has no plan for the frame, or Figure 1 lacks the OL layer.
    """
    panels: list[PlanPanel] = []
    geom = None
    for pf in plan_files:
        got, geom = plan_panels(pf, frame_id)
        if got is None:
            raise InputError(pf, f"has no plan for frame {frame_id}")
        panels += got
    panels.sort(key=lambda p: _LAYER_ORDER.get(p.layer, 2))  # stable: models keep their order
    assert geom is not None
    if figure == 3:
        return plan_figure(panels, geom, title, scale)
    models = [p for p in panels if p.layer == "pred"] or [p for p in panels if p.layer == "gt"]
    lidar = [p for p in panels if p.layer == "lidar"]
    if not lidar or not models:
        raise InputError(plan_files[0], "Figure 1 needs the frames' plan file (OL) and a model's (or the GT) plan")
    return figure1(lidar[0], models[0], geom, title, scale)


def frame_picture(
    frames_file: Path, *, frame: int | None = None, index: int | None = None, turn: int | None = None,
    scale: int = 2, plan_files: list[Path] | None = None, figure: int = 3,
) -> np.ndarray:  # fmt: skip
    """``occplan show``: one frame of a frames file, picked by frame id, row ``index`` or the
    middle of turn ``turn``'s window (default: the first row), as (H, W, 3) uint8 RGB: OL | GT,
    or with ``plan_files`` the paper's Figure 3 (or 1).

    Raises
    ------
    InputError
        The frame, row or turn is not in the file.
    """
    from stages.core.splits import SPLIT_NAMES
    from stages.io.frames import open_frames
    from stages.render.events import DIFFICULTY_NAMES
    from stages.viz import frame_pair_figure

    with open_frames(frames_file) as f:
        ids = f["frame"][...]
        turns = f["turn_id"][...]
        if turn is not None:
            rows = np.nonzero(turns == turn)[0]
            if len(rows) == 0:
                n = int(turns.max()) + 1
                raise InputError(frames_file, f"has no turn {turn} ({n} turn events, ids 0..{n - 1})")
            i = int(rows[len(rows) // 2])
        elif frame is not None:
            hits = np.nonzero(ids == frame)[0]
            if len(hits) == 0:
                raise InputError(
                    frames_file, f"has no frame {frame} (frames {ids.min()}..{ids.max()}, {len(ids)} in all)"
                )
            i = int(hits[0])
        else:
            i = 0 if index is None else index
            if not 0 <= i < len(ids):
                raise InputError(frames_file, f"has {len(ids)} rows; --index must be in 0..{len(ids) - 1}")
        split = SPLIT_NAMES.get(int(f["split"][i]), "?")
        t = int(turns[i])
        kind = DIFFICULTY_NAMES.get(int(f["difficulty"][i]), "?")
        title = f"{frames_file.name}  frame {int(ids[i])}  split {split}  " + (f"turn {t} ({kind})" if t >= 0 else kind)
        if not plan_files:
            return frame_pair_figure(f["lidar"][i], f["gt"][i], A.geometry_of(f), f["goal_px"][i], title, scale)
    return plan_picture(plan_files, int(ids[i]), title, scale, figure)


def reliability_figure(checks: dict[str, CalibrationCheck]) -> np.ndarray:
    """Reliability diagrams (RGB uint8), one row per model of ``checks``: per unseen pixel
    (observed % road against predicted %) and per car box (observed % off road against
    predicted %), each raw and calibrated, with the diagonal of a perfect calibration."""
    from stages.viz import grid, line_plot

    def curve(rel: Reliability) -> tuple[np.ndarray, np.ndarray]:
        full = rel.count > 0
        return 100 * rel.mean_prob[full], 100 * rel.frequency[full]

    ideal = (np.array([0.0, 100.0]), np.array([0.0, 100.0]))
    panels = []
    for name, c in checks.items():
        for what, raw, cal in (("pixel: % road", c.pixel_raw, c.pixel_calibrated),
                               ("car box: % off road", c.box_raw, c.box_calibrated)):  # fmt: skip
            series = {"ideal": ideal, "raw": curve(raw), "calibrated": curve(cal)}
            title = f"{name}, per {what} (ECE {raw.ece:.3f} -> {cal.ece:.3f})"
            panels.append(line_plot(series, title, "predicted %", "observed %", size=(520, 340)))
    return grid(panels, 2)
