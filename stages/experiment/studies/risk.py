"""Risk-aware planning on val: what the mask fix and the risk-aware planner each buy.

Takes :data:`FRAMES` evenly spread frames of the first training sequence's val split,
predicts them with Ours, and splits them in two interleaved halves: the risk calibration
(:mod:`stages.planning.calibrate`) is fitted on the first, every row is planned and scored on
the second, so no row is scored on the frames its calibration saw. Rows: OL and the model's
argmax map under the legacy and the fixed mask, the risk mode on OL (its risk is 0 or 1), and
the model in the risk mode without and with the calibration. Per row: compliant plans of all
frames, non-compliant plans (whole, first 10 m), failed plans (the registry's definitions, as
``occplan score``'s), branch F1 of the row's arms against GT's, and ms per frame, with 95 %
intervals over frames. Also the calibration: temperature and ECE per band of distance to the
scan, on the fitting half and on the scoring half, and the reliability diagrams of the scoring
half, per pixel and per box, before and after.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from stages.core.calibration import DISTANCE_BANDS_M, PixelOutcomes, RiskCalibration, pixel_outcomes, reliability
from stages.core.geometry import BevGeometry
from stages.experiment.studies import Study, StudyInputs, StudyReport, markdown_table, mean_interval, split_sample
from stages.metrics.registry import RowFrames, compliant_per_frame, noncompliant_10m_per_frame, noncompliant_per_frame
from stages.metrics.safety import FrameSafety, SafetyJudge
from stages.planning.arms import match_arms
from stages.planning.calibrate import CalibrationFrame, box_samples, fit_calibration
from stages.planning.frame import FrameSkeleton, plan_frame, plan_frame_risk, skeletonize_frame
from stages.planning.hybrid_astar import PlannerConfig, profile_config
from stages.planning.risk import RiskConfig

#: Val frames taken (half fit the calibration, half are scored).
FRAMES = 300
#: The model studied.
MODEL = "ours"

Planner = Callable[[int], tuple[FrameSkeleton, object]]


def run(inputs: StudyInputs, n: int = FRAMES) -> StudyReport:
    from stages.models.inference import inpaint_all
    from stages.pipelines.models import load_trained, resolve_device

    frames_file = inputs.first_frames
    sample = split_sample(frames_file, "val", n)
    geom, scans, gts, goals = sample.geom, sample.scans, sample.gts, sample.goals
    dev = resolve_device(inputs.device)
    model, tcfg, _, _ = load_trained(inputs.models[MODEL], dev)
    arr = np.stack(scans)
    preds, roads = inpaint_all(model, lambda a, b: arr[a:b], len(arr), tcfg.work_px, dev)
    roads = roads.astype(np.float32)
    fit = list(range(0, len(scans), 2))
    score = list(range(1, len(scans), 2))
    cfg = profile_config("default", geom.m_per_px)
    risk = RiskConfig()
    fixed = {k: skeletonize_frame(preds[k], "pred", geom, scan=scans[k]) for k in range(len(scans))}
    cal, report = fit_calibration([CalibrationFrame(roads[k], scans[k], gts[k], fixed[k].drivable) for k in fit],
                                  geom, cfg, fitted_on="val (the study's half)")  # fmt: skip
    md = [f"{len(scans)} val frames of {frames_file.name} ({geom.size_px} px, {geom.m_per_px} m/px), model "
          f"{inputs.models[MODEL].name}: calibration fitted on {len(fit)}, rows scored on {len(score)}.\n"]  # fmt: skip
    held = PixelOutcomes.concatenate([pixel_outcomes(roads[k], scans[k], gts[k], geom.m_per_px) for k in score])
    bands = []
    for b, (lo, hi) in enumerate(zip(DISTANCE_BANDS_M[:-1], DISTANCE_BANDS_M[1:], strict=True)):
        band = held.band(lo, hi)
        raw = reliability(band.prob, band.is_road).ece
        after = reliability(cal.road_prob(band.prob, band.distance_m), band.is_road).ece
        bands.append([f"{lo:g}-{hi:g} m", f"{cal.band_temperatures[b]:.2f}", f"{report.band_ece_before[b]:.3f}",
                      f"{report.band_ece_after[b]:.3f}", f"{raw:.3f}", f"{after:.3f}"])  # fmt: skip
    md.append(markdown_table(["distance to the scan", "T", "ECE raw (fit half)", "ECE calibrated (fit half)",
                              "ECE raw (scored half)", "ECE calibrated (scored half)"], bands))  # fmt: skip
    md.append(
        f"Boxes (fit half): {report.boxes}, {report.box_off_road_pct:.1f} % off road; pooled risk read as box risk:"
        f" ECE {report.box_ece_before:.3f}, calibrated {report.box_ece_after:.3f}; "
        f"t({risk.executed_pose_risk():g}) = {cal.pooled_threshold(risk.executed_pose_risk()):.3f}, "
        f"t({risk.guide_risk:g}) = {cal.pooled_threshold(risk.guide_risk):.3f}."
    )
    frames = [CalibrationFrame(roads[k], scans[k], gts[k], fixed[k].drivable) for k in score]
    risk_held, off_held = _held_boxes(cal, frames, geom, cfg)
    md.append(f"Boxes (scored half): {len(risk_held)}, {100 * off_held.mean():.1f} % off road; pooled risk read as "
              f"box risk: ECE {reliability(risk_held, off_held).ece:.3f}, calibrated "
              f"{reliability(cal.box_risk(risk_held), off_held).ece:.3f}.\n")  # fmt: skip

    gt_arms = {k: skeletonize_frame(gts[k], "gt", geom).arms for k in score}

    def argmax(maps: np.ndarray | list[np.ndarray], layer: str, rule: str) -> Planner:
        def plan(k: int) -> tuple[FrameSkeleton, object]:
            fs = skeletonize_frame(maps[k], layer, geom, scan=scans[k], rule=rule)
            return fs, plan_frame(fs.drivable, fs.graph, goals[k], geom, cfg)[1]

        return plan

    def risky(maps: np.ndarray | list[np.ndarray], layer: str, c: RiskCalibration | None) -> Planner:
        def plan(k: int) -> tuple[FrameSkeleton, object]:
            fs = skeletonize_frame(maps[k], layer, geom, scan=scans[k])
            prob = roads[k] if layer == "pred" else None
            rfs, _, res = plan_frame_risk(fs, prob, goals[k], geom, cfg, risk, c, scan=scans[k])
            return rfs, res

        return plan

    rows = {
        "OL, legacy mask": argmax(scans, "lidar", "legacy"),
        "OL, fixed mask": argmax(scans, "lidar", "fixed"),
        "OL, risk": risky(scans, "lidar", None),
        "model, legacy mask": argmax(preds, "pred", "legacy"),
        "model, fixed mask": argmax(preds, "pred", "fixed"),
        "model, risk, uncalibrated": risky(preds, "pred", None),
        "model, risk, calibrated": risky(preds, "pred", cal),
    }
    table = []
    for name, plan in rows.items():
        m = len(score)
        safety = FrameSafety.empty(m)
        ok = np.zeros(m, bool)
        f1 = np.zeros(m)
        t0 = time.perf_counter()
        for i, k in enumerate(score):
            fs, res = plan(k)
            ok[i] = res.success  # type: ignore[attr-defined]
            f1[i] = match_arms(fs.arms.flag_unknown(gts[k]), gt_arms[k]).f1
            if res.success:  # type: ignore[attr-defined]
                SafetyJudge(gts[k], geom, scans[k]).judge(res.path, safety, i)  # type: ignore[attr-defined]
        ms = 1000 * (time.perf_counter() - t0) / m
        r = RowFrames.outcomes_only(ok, safety, geom.m_per_px)
        cells = [mean_interval(v) for v in (compliant_per_frame(r), noncompliant_per_frame(r),
                                            noncompliant_10m_per_frame(r), 100.0 * ~ok, 100.0 * f1)]  # fmt: skip
        table.append([name, *cells, f"{ms:.0f}"])
    md.append(markdown_table(["row", "compliant, of all (%)", "non-compliant (%)", "non-compliant within 10 m (%)",
                              "failed (%)", "branch F1 (%)", "ms / frame"], table))  # fmt: skip
    return StudyReport("\n".join(md), {"reliability": _figure(held, cal, risk_held, off_held)})


def _held_boxes(cal: RiskCalibration, frames: list[CalibrationFrame], geom: BevGeometry,
                cfg: PlannerConfig) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Pooled risk and outcome of boxes on the scored half (pixels calibrated, as the fit's)."""
    rng = np.random.default_rng(1)
    pixels_only = RiskCalibration(cal.band_temperatures, fitted_on=cal.fitted_on)
    boxes = [box_samples(f, geom, cfg, pixels_only, rng) for f in frames]
    return np.concatenate([b[0] for b in boxes]), np.concatenate([b[1] for b in boxes])


def _figure(held: PixelOutcomes, cal: RiskCalibration, risk: np.ndarray, off: np.ndarray) -> np.ndarray:
    """Reliability diagrams of the scored half: per pixel (raw, calibrated) and per box (the
    pooled risk read as a box risk, and the calibrated box risk)."""
    from stages.viz import grid, line_plot

    def curve(p: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rel = reliability(p, y)
        full = rel.count > 0
        return 100 * rel.mean_prob[full], 100 * rel.frequency[full]

    ideal = (np.array([0.0, 100.0]), np.array([0.0, 100.0]))
    pixel = {"ideal": ideal, "raw": curve(held.prob, held.is_road),
             "calibrated": curve(cal.road_prob(held.prob, held.distance_m), held.is_road)}  # fmt: skip
    box = {"ideal": ideal, "pooled": curve(risk, off), "calibrated": curve(cal.box_risk(risk), off)}
    panels = [line_plot(pixel, "per pixel (unseen, GT-known): % road", "predicted %", "observed %", size=(520, 340)),
              line_plot(box, "per car box: % off road", "predicted %", "observed %", size=(520, 340))]  # fmt: skip
    return grid(panels, 2)


STUDY = Study("risk", "What do the mask fix and the risk-aware planner each buy, on val?", run)
