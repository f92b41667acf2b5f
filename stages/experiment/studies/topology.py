"""Skeletons traced with or without the scan's seen obstacles, on val: Fréchet distance to GT's
plan, junction branches, compliance.

The fixed mask rule cuts what the scan saw as non-road out of every mask (a parked car's few
points beside the kerb). Traced on that notched mask the skeleton grows a twig into every notch
and the local goals land on the twigs. ``skeletonize_frame`` traces a model's skeleton on its
mask without the scan's obstacles (``FrameSkeleton.topology``) and plans on the notched one; the
scan's own mask (OL) is traced as it is. This study plans :data:`FRAMES` evenly spread frames of
Ours' val maps of the first training sequence both ways: OL, the model's argmax map and its risk
mode (under its calibration). It reports, per row and way, the mean and median discrete Fréchet
distance (px) between the row's plan and GT's plan of the same frame, junction branches a frame,
failed plans, non-compliant plans (box compliance, 0.3 m) and those non-compliant within their
first 10 m, of the frames; "(ships)" marks the way ``skeletonize_frame`` takes.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from stages.compliance import path_compliance
from stages.core.calibration import RiskCalibration
from stages.experiment.studies import Study, StudyInputs, StudyReport, markdown_table, sample_rows
from stages.io.calibration import read_calibration
from stages.metrics.paths import discrete_frechet, resample_xy
from stages.pipelines.plan import open_layers, select_rows
from stages.planning.frame import FrameSkeleton, layer_kind, plan_frame, plan_frame_risk, skeletonize_frame
from stages.planning.hybrid_astar import PlanResult, profile_config
from stages.planning.risk import RiskConfig
from stages.planning.skeleton import component_at, drivable_area, mask_options, skeleton_graph

#: Val frames planned; the model studied.
FRAMES = 150
MODEL = "ours"

#: One row's planner of frame k, given the way the skeleton is traced: (skeleton, plan).
Row = Callable[[int, bool], tuple[FrameSkeleton, PlanResult]]


def run(inputs: StudyInputs, n: int = FRAMES) -> StudyReport:
    maps_file = inputs.val_maps[MODEL][0]
    with open_layers(maps_file) as src:
        rows = sample_rows(select_rows(src, "val"), n)
        geom = src.geom
        preds = [src.layers["pred"][int(r)] for r in rows]
        scans = [src.scan(int(r)) for r in rows]
        gts = [src.gt(int(r)) for r in rows]
        goals = [src.goal_px[int(r)] for r in rows]
        probs = [src.road_prob[int(r)].astype(np.float32) for r in rows] if src.road_prob is not None else None
    cfg = profile_config("default", geom.m_per_px)
    gt_paths = []
    for k in range(len(rows)):
        fs = skeletonize_frame(gts[k], "gt", geom)
        res = plan_frame(fs.drivable, fs.graph, goals[k], geom, cfg)[1]
        gt_paths.append(res.path if res.success else None)

    def skeleton(class_map: np.ndarray, layer: str, k: int, notched: bool) -> FrameSkeleton:
        fs = skeletonize_frame(class_map, layer, geom, scan=scans[k], with_arms=False)
        if notched:  # traced on the mask the car plans on
            return FrameSkeleton(fs.drivable, skeleton_graph(fs.drivable, m_per_px=geom.m_per_px), fs.arms)
        mask = mask_options("fixed", layer_kind(layer), None)  # the same mask without the scan's obstacles
        area = drivable_area(class_map, m_per_px=geom.m_per_px, kind=layer_kind(layer), ego_px=geom.ego_px, **mask)  # type: ignore[arg-type]
        topology = component_at(area, geom.ego_px[0], geom.ego_px[1], search_px=4.0 / geom.m_per_px)
        return FrameSkeleton(fs.drivable, skeleton_graph(topology, m_per_px=geom.m_per_px), fs.arms, topology)

    def argmax(maps: list[np.ndarray], layer: str) -> Row:
        def run(k: int, notched: bool) -> tuple[FrameSkeleton, PlanResult]:
            fs = skeleton(maps[k], layer, k, notched)
            return fs, plan_frame(fs.drivable, fs.graph, goals[k], geom, cfg)[1]

        return run

    def risky(cal: RiskCalibration) -> Row:
        def run(k: int, notched: bool) -> tuple[FrameSkeleton, PlanResult]:
            assert probs is not None
            fs = skeleton(preds[k], "pred", k, notched)
            rfs, _, res = plan_frame_risk(fs, probs[k], goals[k], geom, cfg, RiskConfig(), cal, scan=scans[k])
            return rfs, res

        return run

    table: dict[str, Row] = {"OL": argmax(scans, "lidar"), "model, argmax": argmax(preds, "pred")}
    if probs is not None:
        table["model, risk"] = risky(read_calibration(inputs.calibrations[MODEL])[0])
    lines = []
    for name, run in table.items():
        for notched in (True, False):
            t = time.perf_counter()
            fr, br, fail, bad, bad10 = [], [], 0, 0, 0
            for k in range(len(rows)):
                fs, res = run(k, notched)
                br.append(fs.graph.branch_count)
                if not res.success:
                    fail += 1
                    continue
                c = path_compliance(res.path, gts[k], geom.m_per_px)
                bad += not c.compliant
                bad10 += not c.compliant_within(10.0)
                gt_path = gt_paths[k]
                if gt_path is not None:
                    fr.append(discrete_frechet(resample_xy(res.path[:, :2]), resample_xy(gt_path[:, :2])))
            ms = 1000 * (time.perf_counter() - t) / len(rows)
            ships = notched == (name == "OL")  # a model's map is traced without the notches, the scan's with
            way = ("the notched mask" if notched else "the mask without the scan's obstacles") + (
                " (ships)" if ships else ""
            )
            frechet = f"{np.mean(fr):.2f} / {np.median(fr):.2f}" if fr else "N/A"
            lines.append([name, way, frechet, f"{np.mean(br):.1f}", str(fail), str(bad), str(bad10), f"{ms:.0f}"])
    head = ["row", "skeleton traced on", "Fréchet mean / median (px)", "branches / frame", "failed", "non-compliant",
            "within 10 m", "ms / frame"]  # fmt: skip
    return StudyReport(f"{len(rows)} val frames of {maps_file.name}.\n\n" + markdown_table(head, lines))


STUDY = Study("topology", "Skeletons traced with or without the scan's seen obstacles: which plans better?", run)
