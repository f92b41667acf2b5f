"""The planner's mask of the scan, on val: even kernels, seen obstacles made road, and the fixes.

Usage: python bench/seen_obstacles_bench.py [--frames F.h5] [--split val] [--n 300]
       [--model M.h5]

The shipped scan mask (``stages.planning.skeleton.drivable_area``, kind ``scan``) closes the
road with an 8 px dilation and a 6 px erosion (3.2 / 2.6 m at 0.4 m/px): even squares, which
OpenCV anchors off-centre, so the mask grows towards the image's right and bottom; and the
closing, the small-hole filling and the ego disc may turn pixels the scan *saw* as car,
sidewalk or building into drivable. Issue 24 asks that seen obstacles stay obstacles in every
layer, with symmetric elements, the constants re-derived on val. This bench plans OL (and,
with ``--model``, the model's argmax map) on ``--n`` evenly spread frames of ``--split`` under
each mask variant and prints, per variant, the yardstick's figures (``occplan score``'s
definitions): compliant plans of all frames, non-compliant plans (whole and first 10 m),
failed plans, branch F1 of the mask's road arms against GT's, and ms per frame.

Variants: the shipped mask; the shipped mask with the scan's seen non-road pixels kept as
obstacles; odd (centred) kernels of several sizes, with and without kept obstacles. The
yardstick (GT's drivable area, GT's arms) never moves: only the planner's mask does.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from _frames import split_sample

from stages.core import labels as L
from stages.core.geometry import BevGeometry
from stages.metrics.registry import (
    RowFrames,
    compliant_per_frame,
    noncompliant_10m_per_frame,
    noncompliant_per_frame,
)
from stages.metrics.safety import FrameSafety, SafetyJudge
from stages.planning.arms import Arms, match_arms, road_arms
from stages.planning.frame import plan_problem, skeletonize_frame, solve
from stages.planning.hybrid_astar import PlannerConfig, profile_config
from stages.planning.skeleton import CLOSING_M, SkeletonConfig, component_at, drivable_area, skeleton_graph


@dataclass(frozen=True)
class MaskVariant:
    """One way to build the planner's mask from a class map."""

    name: str
    closing_m: tuple[float, float] | None  # (dilate, erode) m; None: the layer's shipped sizes
    odd: bool
    keep_seen: bool


def _variants(m_per_px: float) -> list[MaskVariant]:
    """The shipped mask, and odd closings given in pixels of this resolution."""
    out = [MaskVariant("shipped", None, False, False), MaskVariant("shipped, seen obstacles kept", None, False, True)]
    for d_px, e_px in ((5, 5), (7, 7), (9, 9), (9, 7), (11, 9), (13, 11), (15, 13)):
        for keep in (False, True):
            name = f"odd {d_px}/{e_px} px" + (", seen obstacles kept" if keep else "")
            out.append(MaskVariant(name, (d_px * m_per_px, e_px * m_per_px), True, keep))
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
                             obstacles=_seen_obstacles(scans[k]) if v.keep_seen else None)  # fmt: skip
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=Path, default=Path("data/frames_seq00.h5"))
    ap.add_argument("--split", default="val")
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--model", type=Path, default=None, help="also plan this model's argmax maps (layer pred)")
    args = ap.parse_args()
    sample = split_sample(args.frames, args.split, args.n)
    geom, scans, gts, goals = sample.geom, sample.scans, sample.gts, sample.goals
    cfg = profile_config("default", geom.m_per_px)
    gt_arms = [skeletonize_frame(g, "gt", geom).arms for g in gts]
    layers = [("OL", "scan", scans)]
    if args.model is not None:
        from stages.models.inference import inpaint_all
        from stages.pipelines.models import load_trained, resolve_device

        dev = resolve_device("cpu")
        model, tcfg, _, _ = load_trained(args.model, dev)
        arr = np.stack(scans)
        pred = inpaint_all(model, lambda a, b: arr[a:b], len(arr), tcfg.work_px, dev)[0]
        layers.append((args.model.stem, "map", list(pred)))
    print(f"{len(scans)} frames of the {args.split} split of {args.frames} ({geom.size_px} px, {geom.m_per_px} m/px)")
    for label, kind, maps in layers:
        print(f"\n### {label} (shipped closing {CLOSING_M[kind][0]} / {CLOSING_M[kind][1]} m)\n")
        print("| mask | compliant, of all (%) | non-compliant (%) | non-compliant within 10 m (%) | failed (%) "
              "| branch F1 (%) | ms / frame |")  # fmt: skip
        print("|---|---|---|---|---|---|---|")
        for v in _variants(geom.m_per_px):
            r = _run(maps, scans, gts, goals, kind, v, geom, cfg, gt_arms)
            print(f"| {v.name} | {r['compliant_pct']:.1f} | {r['noncompliant_pct']:.1f} | "
                  f"{r['noncompliant_10m_pct']:.1f} | {r['failed_pct']:.1f} | {r['branch_f1_pct']:.1f} | "
                  f"{r['ms']:.0f} |")  # fmt: skip


if __name__ == "__main__":
    main()
