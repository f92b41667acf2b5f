"""A model's own obstacles in the planner's mask: keep what a prediction paints as a parked car?

Under the planner's rule (``fixed``) a model's map, the ``pred`` layer, keeps the scan's seen
obstacles, but its closing and its filling of holes under 25 m² turn what the *model* paints as
a car, a pole or a kerb into road; GT's layer keeps its own known non-road. Issue 43 asks to try
the pred layer with its own obstacles kept, now that the networks output 256 px maps sharp
enough to paint a parked car, and to adopt it when it lowers Ours' whole-plan non-compliance on
val by at least :data:`ADOPT_POINTS` points without raising its Fréchet distance to GT's plan
by more than :data:`FRECHET_SLACK_PX`.

Each table model's argmax maps of :data:`FRAMES` evenly spread val frames of the first training
sequence are planned both ways with the planner's own functions (``skeletonize_frame``, then
``plan_frame`` to the frame's route goal, the default profile), GT's map as the tables plan it,
and each plan is judged as ``occplan score`` judges it (the registry's definitions). The
non-compliance compared is of *all* frames, 100 minus compliant plans (a failed plan counts
against its variant, so one that blocks the car cannot win by planning less). Paired
differences over frames, 95 % bootstrap intervals; frames of one sequence are correlated, so
read them as lower bounds on the uncertainty.
"""

from __future__ import annotations

import numpy as np

from stages.core.geometry import BevGeometry
from stages.core.stats import estimate, resampled_means
from stages.experiment.studies import Study, StudyInputs, StudyReport, markdown_table, split_sample
from stages.metrics.registry import RowFrames, compliant_per_frame, frechet_per_frame
from stages.metrics.safety import FrameSafety, SafetyJudge
from stages.planning.arms import Arms
from stages.planning.frame import plan_frame, skeletonize_frame
from stages.planning.hybrid_astar import PlannerConfig, profile_config

#: Val frames planned; the model the adoption rule reads.
FRAMES = 300
MODEL = "ours"
#: The issue's rule: adopt when Ours' whole-plan non-compliance falls by at least this many
#: points and its Fréchet distance rises by no more than this many pixels.
ADOPT_POINTS = 2.0
FRECHET_SLACK_PX = 0.5


def _plans(maps: list[np.ndarray], layer: str, scans: list[np.ndarray], goals: np.ndarray, geom: BevGeometry,
           cfg: PlannerConfig, own_obstacles: bool | None) -> tuple[list[np.ndarray], np.ndarray]:  # fmt: skip
    paths, ok = [], np.zeros(len(maps), bool)
    for k, class_map in enumerate(maps):
        fs = skeletonize_frame(class_map, layer, geom, scan=scans[k], with_arms=False, own_obstacles=own_obstacles)
        _, res = plan_frame(fs.drivable, fs.graph, goals[k], geom, cfg)
        ok[k] = res.success
        paths.append(res.path if res.success else np.zeros((0, 3)))
    return paths, ok


def _frames(paths: list[np.ndarray], ok: np.ndarray, gt_paths: list[np.ndarray], gt_ok: np.ndarray,
            gts: list[np.ndarray], scans: list[np.ndarray], geom: BevGeometry) -> RowFrames:  # fmt: skip
    n = len(ok)
    safety = FrameSafety.empty(n)
    for k in np.nonzero(ok)[0]:
        SafetyJudge(gts[k], geom, scans[k]).judge(paths[k], safety, int(k))
    none = [Arms.none()] * n
    return RowFrames(paths, gt_paths, ok, gt_ok, np.zeros(n, int), np.zeros(n, int), none, none, safety,
                     np.zeros(n, np.uint8), np.zeros(n), float("nan"), geom.m_per_px)  # fmt: skip


def _paired(a: np.ndarray, b: np.ndarray) -> tuple[float, float, float, int]:
    """Mean of b - a over frames where both are finite, with its 95 % bootstrap interval."""
    d = np.asarray(b, np.float64) - np.asarray(a, np.float64)
    d = d[np.isfinite(d)]
    if len(d) == 0:
        return float("nan"), float("nan"), float("nan"), 0
    e = estimate(float(d.mean()), resampled_means(d))
    return e.value, float(e.low), float(e.high), len(d)


def _fmt(values: np.ndarray, digits: int) -> str:
    finite = np.asarray(values, np.float64)[np.isfinite(values)]
    return f"{finite.mean():.{digits}f}" if len(finite) else "N/A"


def _fmt_d(value: float, low: float, high: float, digits: int) -> str:
    if not np.isfinite(value):
        return "N/A (no frame where both planned)"
    return f"{value:+.{digits}f} [{low:+.{digits}f}, {high:+.{digits}f}]"


def run(inputs: StudyInputs, n: int = FRAMES) -> StudyReport:
    from stages.models.inference import inpaint_all
    from stages.pipelines.models import load_trained, resolve_device

    sample = split_sample(inputs.first_frames, "val", n)
    geom, scans, gts, goals = sample.geom, sample.scans, sample.gts, sample.goals
    cfg = profile_config("default", geom.m_per_px)
    gt_paths, gt_ok = _plans(gts, "gt", scans, goals, geom, cfg, None)
    dev = resolve_device(inputs.device)
    arr = np.stack(scans)
    head = ["model", "not compliant, rule now (% of all)", "own obstacles kept (%)", "kept - now (points)",
            "Frechet, rule now (px)", "kept - now (px)", "failed now / kept (%)"]  # fmt: skip
    rows, verdict = [], ""
    for name in sorted(inputs.models, key=lambda m: m != MODEL):
        model, tcfg, *_ = load_trained(inputs.models[name], dev)
        pred = list(inpaint_all(model, lambda a, b: arr[a:b], len(arr), tcfg.work_px, dev)[0])
        figures = []
        for keep in (False, True):
            paths, ok = _plans(pred, "pred", scans, goals, geom, cfg, keep)
            r = _frames(paths, ok, gt_paths, gt_ok, gts, scans, geom)
            # Not compliant of *all* frames: a failed plan counts against a variant, so one that
            # blocks the car cannot win by planning less.
            figures.append((100.0 - compliant_per_frame(r), frechet_per_frame(r), 100 * float(np.mean(~ok))))
        (nc0, fr0, f0), (nc1, fr1, f1) = figures
        dn, dn_lo, dn_hi, _ = _paired(nc0, nc1)
        df, df_lo, df_hi, _ = _paired(fr0, fr1)
        rows.append([name, _fmt(nc0, 1), _fmt(nc1, 1), _fmt_d(dn, dn_lo, dn_hi, 1), _fmt(fr0, 2),
                     _fmt_d(df, df_lo, df_hi, 2), f"{f0:.1f} / {f1:.1f}"])  # fmt: skip
        if name == MODEL:
            adopt = bool(dn <= -ADOPT_POINTS and df <= FRECHET_SLACK_PX)  # NaN (nothing to compare): no
            verdict = (f"\n{MODEL}: non-compliant {dn:+.1f} points, Frechet {df:+.2f} px with its own obstacles kept: "
                       f"by the rule (<= -{ADOPT_POINTS:g} points, <= +{FRECHET_SLACK_PX:g} px) "
                       f"{'ADOPT' if adopt else 'do not adopt'}.")  # fmt: skip
    md = [f"{len(scans)} val frames of {inputs.first_frames.name} ({geom.size_px} px, {geom.m_per_px} m/px); "
          f"GT's own plans failed in {100 * float(np.mean(~gt_ok)):.1f} % of them.\n",
          markdown_table(head, rows), verdict]  # fmt: skip
    return StudyReport("\n".join(md) + "\n")


STUDY = Study("own-obstacles", "Should the planner keep what a model's map paints as an obstacle (issue 43)?", run)
