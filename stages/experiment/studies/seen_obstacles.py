"""The planner's mask of the scan, on val: even kernels, seen obstacles made road, and the fixes.

The shipped scan mask (``stages.planning.skeleton.drivable_area``, kind ``scan``) closes the
road with an 8 px dilation and a 6 px erosion (3.2 / 2.6 m at 0.4 m/px): even squares, which
OpenCV anchors off-centre, so the mask grows towards the image's right and bottom; and the
closing, the small-hole filling and the ego disc may turn pixels the scan *saw* as car,
sidewalk or building into drivable. Issue 24 asks that seen obstacles stay obstacles in every
layer, with symmetric elements, the constants re-derived on val. This study plans OL and Ours'
argmax map on :data:`FRAMES` evenly spread val frames of the first training sequence under
each mask variant and reports, per variant, the yardstick's figures (``occplan score``'s
definitions): compliant plans of all frames, non-compliant plans (whole and first 10 m),
failed plans, branch F1 of the mask's road arms against GT's, and ms per frame.

Variants: the shipped mask; the shipped mask with the scan's seen non-road pixels kept as
obstacles; odd (centred) kernels of several sizes, with and without kept obstacles; for the
model's map also the planner's rule now (issue 24's fix) with and without the map's own known
non-road kept as obstacles (issue 43: a parked car the model paints stays an obstacle). The
yardstick (GT's drivable area, GT's arms) never moves: only the planner's mask does.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from stages.core import labels as L
from stages.core.geometry import BevGeometry
from stages.experiment.studies import Study, StudyInputs, StudyReport, markdown_table, split_sample
from stages.metrics.registry import RowFrames, compliant_per_frame, noncompliant_10m_per_frame, noncompliant_per_frame
from stages.metrics.safety import FrameSafety, SafetyJudge
from stages.planning.arms import Arms, match_arms, road_arms
from stages.planning.frame import plan_problem, skeletonize_frame, solve
from stages.planning.hybrid_astar import PlannerConfig, profile_config
from stages.planning.skeleton import CLOSING_M, SkeletonConfig, component_at, drivable_area, skeleton_graph

#: Val frames planned; the model whose argmax maps are planned beside the scan.
FRAMES = 300
MODEL = "ours"


@dataclass(frozen=True)
class MaskVariant:
    """One way to build the planner's mask from a class map."""

    name: str
    closing_m: tuple[float, float] | None  # (dilate, erode) m; None: the layer's shipped sizes
    odd: bool
    keep_seen: bool
    keep_own: bool = False  # the class map's own known non-road stays non-drivable (GT's rule)


def _variants(m_per_px: float, kind: str) -> list[MaskVariant]:
    """The mask before issue 24 ("shipped"), odd closings given in pixels of this resolution,
    and for a map the planner's rule now (odd kernels of its closing, seen obstacles kept) with
    and without the map's own obstacles kept: a parked car the model paints stays an obstacle
    (issue 43's question)."""
    out = [MaskVariant("shipped", None, False, False), MaskVariant("shipped, seen obstacles kept", None, False, True)]
    for d_px, e_px in ((5, 5), (7, 7), (9, 9), (9, 7), (11, 9), (13, 11), (15, 13)):
        for keep in (False, True):
            name = f"odd {d_px}/{e_px} px" + (", seen obstacles kept" if keep else "")
            out.append(MaskVariant(name, (d_px * m_per_px, e_px * m_per_px), True, keep))
    if kind == "map":
        out.append(MaskVariant("the planner's rule (odd, seen obstacles kept)", None, True, True))
        out.append(MaskVariant("the planner's rule, the map's own obstacles kept", None, True, True, keep_own=True))
    return out


def _seen_obstacles(scan: np.ndarray) -> np.ndarray:
    return (scan != L.UNLABELED) & ~np.isin(scan, L.DEFAULT_FREE_IDS)


def _run(maps: list[np.ndarray], scans: list[np.ndarray], gts: list[np.ndarray], goals: np.ndarray, kind: str,
         v: MaskVariant, geom: BevGeometry, cfg: PlannerConfig, gt_arms: list[Arms]) -> dict[str, float]:  # fmt: skip
    n = len(maps)
    safety = FrameSafety.empty(n)
    ok = np.zeros(n, bool)
    f1 = np.zeros(n)
    t0 = time.perf_counter()
    for k in range(n):
        area = drivable_area(maps[k], m_per_px=geom.m_per_px, kind=kind, ego_px=geom.ego_px,
                             closing_m=v.closing_m if v.closing_m is not None else CLOSING_M[kind], odd_kernels=v.odd,
                             obstacles=_seen_obstacles(scans[k]) if v.keep_seen else None,
                             keep_obstacles=v.keep_own)  # fmt: skip
        drivable = component_at(area, geom.ego_px[0], geom.ego_px[1], search_px=4.0 / geom.m_per_px)
        graph = skeleton_graph(drivable, m_per_px=geom.m_per_px, cfg=SkeletonConfig())
        arms = road_arms(drivable, geom.ego_px, geom.m_per_px).flag_unknown(gts[k])
        f1[k] = match_arms(arms, gt_arms[k]).f1
        res = solve(plan_problem(drivable, graph, goals[k], geom, cfg), geom, cfg)
        ok[k] = res.success
        if res.success:
            SafetyJudge(gts[k], geom, scans[k]).judge(res.path, safety, k)
    ms = 1000 * (time.perf_counter() - t0) / n
    r = RowFrames.outcomes_only(ok, safety, geom.m_per_px)  # the registry's definitions, as score's
    return {
        "compliant_pct": float(np.nanmean(compliant_per_frame(r))),
        "noncompliant_pct": float(np.nanmean(noncompliant_per_frame(r))),
        "noncompliant_10m_pct": float(np.nanmean(noncompliant_10m_per_frame(r))),
        "failed_pct": 100 * float(np.mean(~ok)),
        "branch_f1_pct": 100 * float(f1.mean()),
        "ms": ms,
    }


def run(inputs: StudyInputs, n: int = FRAMES) -> StudyReport:
    from stages.models.inference import inpaint_all
    from stages.pipelines.models import load_trained, resolve_device

    frames_file = inputs.first_frames
    sample = split_sample(frames_file, "val", n)
    geom, scans, gts, goals = sample.geom, sample.scans, sample.gts, sample.goals
    cfg = profile_config("default", geom.m_per_px)
    gt_arms = [skeletonize_frame(g, "gt", geom).arms for g in gts]
    dev = resolve_device(inputs.device)
    model, tcfg, _, _ = load_trained(inputs.models[MODEL], dev)
    arr = np.stack(scans)
    pred = inpaint_all(model, lambda a, b: arr[a:b], len(arr), tcfg.work_px, dev)[0]
    layers = [("OL", "scan", scans), (inputs.models[MODEL].stem, "map", list(pred))]
    md = [f"{len(scans)} frames of the val split of {frames_file.name} ({geom.size_px} px, {geom.m_per_px} m/px)."]
    head = ["mask", "compliant, of all (%)", "non-compliant (%)", "non-compliant within 10 m (%)", "failed (%)",
            "branch F1 (%)", "ms / frame"]  # fmt: skip
    for label, kind, maps in layers:
        md.append(f"\n### {label} (shipped closing {CLOSING_M[kind][0]} / {CLOSING_M[kind][1]} m)\n")
        rows = []
        for v in _variants(geom.m_per_px, kind):
            r = _run(maps, scans, gts, goals, kind, v, geom, cfg, gt_arms)
            keys = ("compliant_pct", "noncompliant_pct", "noncompliant_10m_pct", "failed_pct", "branch_f1_pct")
            rows.append([v.name, *(f"{r[k]:.1f}" for k in keys), f"{r['ms']:.0f}"])
        md.append(markdown_table(head, rows))
    return StudyReport("\n".join(md))


STUDY = Study("seen-obstacles", "The planner's mask of the scan: do odd kernels and kept seen obstacles plan better?",
              run)  # fmt: skip
