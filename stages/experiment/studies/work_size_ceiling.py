"""What a perfect model at a work size could score: the val maps' own GT, pooled to ``work_px``
the way training pools its targets and brought back to the frames' size, scored with the val
diagnosis's map-quality figures (arm-matched branch F1 among them) and planned on.

The training sequences' val frames, at each work size of :data:`WORK_PX`; :data:`PLANS` of them
planned.

Two ways back to the frames' grid: ``nearest`` (blocks of ``factor`` pixels, how ``inpaint``
expanded a prediction before issue 24) and ``smooth`` (the one-hot class scores upsampled
bilinearly before the argmax, how :meth:`~stages.models.base.InpaintModel.predict` does it
now). Each map is also planned on as a model's map is (layer ``pred``, the fixed mask with the
frame's scan) to each frame's goal, and each plan's car box checked against GT's drivable
area (the yardstick's box compliance, 0.3 m tolerance): a planner on a perfect map at this work
size cannot be safer than this, whatever the model learns. GT scored against itself (work px =
the frames' size) is printed first as a check that the yardstick gives 1.0 / 100 % to a
perfect map.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from stages.compliance import path_compliance
from stages.core.footprint import DepthField, gt_drivable
from stages.core.geometry import BevGeometry
from stages.core.labels import from_compact, to_compact
from stages.core.splits import split_rows
from stages.experiment.studies import Study, StudyInputs, StudyReport, markdown_table, sample_rows
from stages.io.frames import open_frames
from stages.metrics.map_quality import map_quality
from stages.models.common import N_KNOWN
from stages.models.data import expand_classes, pool_classes
from stages.pipelines.diagnosis import VAL_FRAMES_PER_FILE, val_frames
from stages.planning.frame import plan_frame, skeletonize_frame
from stages.planning.hybrid_astar import profile_config

#: Work sizes round-tripped through (px); frames planned on (evenly spread; 0: no plans).
WORK_PX = (256, 128, 64)
PLANS = 200

COLUMNS = ("road_iou", "miou", "road_islands_per_km2", "road_holes_per_km2", "branch_f1_pct", "branch_ratio_pct")
#: The executed part of a plan (the yardstick's "within 10 m").
EXECUTED_M = 10.0


def smooth_expand(pooled: np.ndarray, factor: int, n_classes: int) -> np.ndarray:
    """(N, h, w) compact maps back to (N, h * factor, w * factor): one-hot scores upsampled
    bilinearly, then the argmax (an unknown pooled block stays unknown at its nearest pixels)."""
    if factor == 1:
        return pooled
    out = np.empty((len(pooled), pooled.shape[1] * factor, pooled.shape[2] * factor), np.uint8)
    for a in range(0, len(pooled), 32):
        t = torch.from_numpy(pooled[a : a + 32].astype(np.int64))
        onehot = F.one_hot(t, n_classes).permute(0, 3, 1, 2).float()
        up = F.interpolate(onehot, scale_factor=factor, mode="bilinear", align_corners=False)
        out[a : a + 32] = up.argmax(1).numpy().astype(np.uint8)
    return out


def val_goals(frames_files: list[Path], per_file: int) -> np.ndarray:
    """(N, 2) local-goal pixels of the frames :func:`val_frames` picks, in its order."""
    goals = []
    for path in frames_files:
        with open_frames(path) as f:
            rows = sample_rows(split_rows(f["split"][...], "val"), per_file)
            goals.append(f["goal_px"][rows])
    return np.concatenate(goals)


def plan_figures(maps_ids: np.ndarray, scans: np.ndarray, gt: np.ndarray, goals: np.ndarray,
                 geom: BevGeometry, picks: np.ndarray) -> dict[str, float]:  # fmt: skip
    """Plans on ``maps_ids`` (KITTI-360 ids) of frames ``picks``: failed, non-compliant and
    non-compliant within the executed 10 m, as % of the frames planned."""
    cfg = profile_config("default", geom.m_per_px)
    failed = bad = bad_near = 0
    for k in picks:
        fs = skeletonize_frame(maps_ids[k], "pred", geom, scan=scans[k], with_arms=False)
        _, res = plan_frame(fs.drivable, fs.graph, goals[k], geom, cfg)
        if not res.success:
            failed += 1
            continue
        c = path_compliance(res.path, gt[k], geom.m_per_px, field=DepthField.of(gt_drivable(gt[k])))
        bad += not c.compliant
        bad_near += not c.compliant_within(EXECUTED_M)
    n = max(len(picks), 1)
    return {
        "failed_pct": 100 * failed / n,
        "noncompliant_pct": 100 * bad / n,
        "noncompliant_10m_pct": 100 * bad_near / n,
    }


def run(inputs: StudyInputs, work_px: tuple[int, ...] = WORK_PX, plans: int = PLANS,
        per_file: int = VAL_FRAMES_PER_FILE) -> StudyReport:  # fmt: skip
    files = [f for _, f in sorted(inputs.frames.items())]
    scans, gt, geom = val_frames(files, per_file)
    goals = val_goals(files, per_file)
    x, y = to_compact(scans), to_compact(gt)
    picks = sample_rows(np.arange(len(y)), plans) if plans else np.zeros(0, np.int64)
    md = [f"{len(y)} val frames, {geom.size_px} px at {geom.m_per_px} m/px; {len(picks)} planned.\n"]
    plan_cols = ("failed_pct", "noncompliant_pct", "noncompliant_10m_pct") if len(picks) else ()
    n_classes = int(max(y.max(), x.max())) + 1
    table = []
    for size in (s for s in work_px if s <= geom.size_px):  # a work size above the frames' is no ceiling
        factor = geom.size_px // size
        pooled = pool_classes(y, factor)
        for back in ("nearest", "smooth") if factor > 1 else ("identity",):
            t = time.perf_counter()
            ceiling = smooth_expand(pooled, factor, n_classes) if back == "smooth" else expand_classes(pooled, factor)
            fig = map_quality(ceiling, x, y, geom, N_KNOWN)
            if len(picks):
                fig |= plan_figures(from_compact(ceiling), scans, gt, goals, geom, picks)
            cells = [f"{fig[k]:.3f}" if k.endswith("iou") else f"{fig[k]:.1f}" for k in COLUMNS + plan_cols]
            table.append([str(size), back, *cells, f"{time.perf_counter() - t:.1f}"])
    md.append(markdown_table(["work px", "back", *COLUMNS, *plan_cols, "seconds"], table))
    return StudyReport("\n".join(md))


STUDY = Study("work-size-ceiling", "What could a perfect model at each work size score?", run)
