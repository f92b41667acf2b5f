"""The risk-aware planner (stages.planning.risk): its admissible sets, its calibration, its wall."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner, Result

from occplan_cli.app import app
from stages.compliance import path_compliance
from stages.core import labels as L
from stages.core.calibration import RiskCalibration
from stages.core.geometry import BevGeometry
from stages.io.artifacts import artifact_geometry
from stages.io.calibration import read_calibration
from stages.io.maps import write_maps
from stages.planning.frame import plan_frame, plan_frame_risk, skeletonize_frame
from stages.planning.hybrid_astar import PlannerConfig, safe_mask
from stages.planning.risk import RiskConfig, pixel_risk, pooled_disc_risk, risk_field

GEOM = BevGeometry(size_px=128, m_per_px=0.4)
CFG = PlannerConfig()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_on_a_zero_one_risk_the_admissible_set_is_exactly_the_argmax_safe_set(seed: int) -> None:
    rng = np.random.default_rng(seed)
    drivable = rng.random((96, 96)) > 0.08  # speckled: many edges, border pixels included
    drivable[40:60, 10:30] = False
    r_px = CFG.clearance_m / GEOM.m_per_px
    field = risk_field(pixel_risk(drivable), radius_px=r_px, m_per_px=GEOM.m_per_px)
    want = safe_mask(drivable, r_px)
    assert np.array_equal(field.safe_far, want)
    assert np.array_equal(field.safe_near, want)  # a 0/1 risk: the tight bound admits the same poses
    assert np.array_equal(field.drivable, drivable)
    assert field.cost.min() >= 1.0


def test_pooled_risk_is_the_worst_pixel_under_the_disc() -> None:
    q = np.zeros((21, 21), np.float32)
    q[10, 13] = 0.7  # 3 px right of the centre
    assert pooled_disc_risk(q, 2.75)[10, 10] == 0.0  # 3 px is outside a 2.75 px disc
    assert pooled_disc_risk(q, 3.5)[10, 10] == pytest.approx(0.7)


def test_the_executed_part_is_bounded_by_boole_over_boxes_end_to_end() -> None:
    cfg = RiskConfig(executed_m=10.0, executed_risk=0.05)
    assert cfg.executed_boxes(4.5) == 4  # 14.5 m of swept box: 4 boxes of 4.5 m
    assert cfg.executed_pose_risk(4.5) == pytest.approx(0.0125)


def test_a_box_calibration_moves_the_threshold_it_is_inverted_at() -> None:
    ident = RiskCalibration()
    assert ident.pooled_threshold(0.3) == pytest.approx(0.3, abs=1e-3)
    doubled = RiskCalibration(box_x=(0.0, 0.5, 1.0), box_y=(0.0, 1.0, 1.0), fitted_on="val")
    assert doubled.pooled_threshold(0.3) == pytest.approx(0.15, abs=1e-3)
    always = RiskCalibration(box_x=(0.0, 1.0), box_y=(0.2, 1.0), fitted_on="val")
    assert always.pooled_threshold(0.1) == -1.0  # nothing is sure enough
    back = RiskCalibration.from_json(doubled.to_json())
    assert back == doubled


def test_band_temperatures_soften_far_pixels_only() -> None:
    cal = RiskCalibration(band_temperatures=(1.0, 1.0, 1.0, 1.0, 4.0), fitted_on="val")
    p = np.full((1, 2), 0.99)
    out = cal.road_prob(p, np.array([[1.0, 30.0]]))
    assert out[0, 0] == pytest.approx(0.99, abs=1e-6)
    assert 0.5 < out[0, 1] < 0.8


def _corner_with_a_painted_wall() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The ego's road ends 8 m ahead in a T whose right arm the route takes; the model paints
    road (p = 0.55) over the unseen building inside the corner, a shortcut to the arm. Returns
    scan, GT, predicted class map, road_prob."""
    n = GEOM.size_px
    gt = np.full((n, n), L.BUILDING, np.uint8)
    gt[44:128, 54:74] = L.ROAD  # the road the car is on, 8 m wide
    gt[22:44, 54:128] = L.ROAD  # the right arm, 8.8 m wide, leaving the view
    scan = np.zeros_like(gt)
    seen = np.zeros((n, n), bool)
    seen[44:128, 54:74] = True  # the scan saw its own road ...
    seen[22:44, 54:100] = True  # ... the junction and the first 10 m of the arm
    scan[seen] = gt[seen]
    pred = gt.copy()
    prob = np.where(gt == L.ROAD, 0.93, 0.02).astype(np.float32)
    wall = np.zeros((n, n), bool)
    wall[44:84, 74:116] = True  # the building inside the corner, unseen (16 x 17 m)
    pred[wall] = L.ROAD
    prob[wall] = 0.55
    prob[seen] = np.where(scan[seen] == L.ROAD, 1.0, 0.0)
    return scan, gt, pred, prob


def test_the_risk_aware_plan_keeps_out_of_a_wall_the_argmax_plan_drives_into() -> None:
    scan, gt, pred, prob = _corner_with_a_painted_wall()
    goal = np.array([127.0, 33.0])  # the route's goal: the right arm where it leaves the view
    fs = skeletonize_frame(pred, "pred", GEOM, scan=scan)
    _, argmax = plan_frame(fs.drivable, fs.graph, goal, GEOM, CFG)
    assert argmax.success
    _, _, risk = plan_frame_risk(fs, prob, goal, GEOM, CFG, RiskConfig(), scan=scan)
    assert risk.success, risk.status
    into_wall = path_compliance(argmax.path, gt, GEOM.m_per_px)
    kept_out = path_compliance(risk.path, gt, GEOM.m_per_px)
    assert not into_wall.compliant and into_wall.depth_m > 1.0, into_wall
    assert kept_out.compliant, kept_out


# ----------------------------------------------------------------- the CLI: calibrate, plan --mode risk

runner = CliRunner()


def _cli(*args: str) -> Result:
    return runner.invoke(app, list(args), env={"COLUMNS": "200"})


def test_calibrate_then_plan_in_the_risk_mode(fill_maps: tuple[Path, Path], tmp_path: Path) -> None:
    frames, maps = fill_maps
    cal = tmp_path / "cal.h5"
    res = _cli("calibrate", "--maps", str(maps), "--out", str(cal), "--split", "all", "--max-frames", "12")
    assert res.exit_code == 0, res.output
    assert "ECE before" in res.output and f"wrote {cal}" in " ".join(res.output.split())
    calibration, model = read_calibration(cal)
    assert model == "Nearest fill" and len(calibration.band_temperatures) == 5 and not calibration.is_identity
    out = tmp_path / "risk.plan.h5"
    res = _cli("plan", "--map", str(maps), "--mode", "risk", "--calibration", str(cal), "--out", str(out))
    assert res.exit_code == 0, res.output
    with h5py.File(out) as f:
        assert f.attrs["mode"] == "risk" and f.attrs["mask_rule"] == "fixed"
        # The plans name the calibration they were made with (its fitted model and numbers).
        assert json.loads(json.loads(f.attrs["params"])["calibration"]) == json.loads(calibration.to_json())
    # The scan's own layers plan in the risk mode too (their risk is 0 or 1).
    res = _cli("plan", "--map", str(frames), "--mode", "risk", "--out", str(tmp_path / "own.plan.h5"))
    assert res.exit_code == 0, res.output


def test_a_skeleton_of_another_mask_rule_is_not_used(fill_maps: tuple[Path, Path], tmp_path: Path) -> None:
    frames, _ = fill_maps
    local = tmp_path / "frames.h5"
    shutil.copy(frames, local)
    assert _cli("skeletonize", "--map", str(local), "--mask", "legacy").exit_code == 0
    res = _cli("plan", "--map", str(local))  # the legacy skeleton beside it is not the fixed rule's
    assert res.exit_code == 0 and "skeletons from" not in res.output, res.output
    res = _cli("plan", "--map", str(local), "--skeleton", str(tmp_path / "frames.skeleton.h5"), "--force")
    assert res.exit_code == 2 and "mask rule 'legacy'" in res.output, res.output
    res = _cli("plan", "--map", str(local), "--mask", "legacy", "--force")
    assert res.exit_code == 0 and "skeletons from" in res.output, res.output


def test_calibrate_and_the_risk_mode_refuse_bad_input_in_one_line(fill_maps: tuple[Path, Path], tmp_path: Path) -> None:
    frames, maps = fill_maps
    cases = [
        (("calibrate", "--maps", str(maps), "--out", str(tmp_path / "c.h5"), "--split", "test"), "calibrate on val"),
        (("calibrate", "--maps", str(frames), "--out", str(tmp_path / "c.h5")), "is not an occplan.maps file"),
        (("plan", "--map", str(maps), "--calibration", str(maps), "--out", str(tmp_path / "p.h5")),
         "--calibration is read by --mode risk only"),
        (("plan", "--map", str(maps), "--mode", "risk", "--calibration", str(frames), "--out", str(tmp_path / "p.h5")),
         "has schema 'occplan.frames', expected 'occplan.calibration'"),
        (("plan", "--map", str(maps), "--mode", "risk", "--skeleton", str(maps), "--out", str(tmp_path / "p.h5")),
         "--skeleton is read by --mode argmax only"),
    ]  # fmt: skip
    bare = tmp_path / "bare.h5"
    with h5py.File(maps) as f:
        pred, ids = f["pred"][...], f["frame"][...]
    write_maps(bare, pred, ids, frames_file=frames, model="bare", fps=1.0, device="cpu", geometry=artifact_geometry(maps),
               params={})  # fmt: skip
    cases.append((("plan", "--map", str(bare), "--mode", "risk", "--out", str(tmp_path / "p.h5")), "has no road_prob"))
    for args, needle in cases:
        res = _cli(*args)
        assert res.exit_code == 2, (args, res.output)
        assert needle in res.output and "Traceback" not in res.output, (args, res.output)
    assert not (tmp_path / "c.h5").exists() and not (tmp_path / "p.h5").exists()


def _half_road_frames(prob: float, n: int = 4) -> list:
    """Frames whose unseen half is road on half its 8 px blocks, at random, and whose road
    probability there is ``prob`` everywhere: ``prob`` 0.5 is calibrated, 0.95 overconfident."""
    from stages.planning.calibrate import CalibrationFrame

    rng = np.random.default_rng(3)
    frames = []
    for _ in range(n):
        blocks = rng.random((16, 16)) < 0.5
        gt = np.where(np.kron(blocks, np.ones((8, 8), bool)), L.ROAD, L.SIDEWALK).astype(np.uint8)
        scan = np.zeros_like(gt)
        scan[64:] = gt[64:]  # the scan saw the lower half (the ego's side)
        road_prob = np.where(scan == L.ROAD, 1.0, np.where(scan == L.UNLABELED, prob, 0.0)).astype(np.float32)
        frames.append(CalibrationFrame(road_prob, scan, gt, np.ones(gt.shape, bool)))
    return frames


def test_the_reliability_check_says_worse_for_an_overconfident_model_and_calibration_mends_it() -> None:
    from stages.planning.calibrate import check_calibration, fit_calibration

    honest = check_calibration(_half_road_frames(0.5), GEOM, CFG, RiskCalibration())
    sure = check_calibration(_half_road_frames(0.95), GEOM, CFG, RiskCalibration())
    assert honest.pixel_raw.ece < 0.05 and sure.pixel_raw.ece > 0.35  # the check can say worse
    assert sure.pixel_calibrated.ece == sure.pixel_raw.ece  # the identity calibrates nothing
    cal, _ = fit_calibration(_half_road_frames(0.95, n=6), GEOM, CFG, fitted_on="val")
    mended = check_calibration(_half_road_frames(0.95), GEOM, CFG, cal)
    assert mended.pixel_raw.ece == sure.pixel_raw.ece and mended.pixel_calibrated.ece < 0.05
    assert mended.boxes == sure.boxes > 0  # the same poses under both readings
    assert mended.box_calibrated.ece < mended.box_raw.ece


def test_reliability_on_the_command_line(fill_maps: tuple[Path, Path], tmp_path: Path) -> None:
    from stages.io.calibration import read_reliability

    frames, maps = fill_maps
    cal = tmp_path / "cal.h5"
    assert (
        _cli("calibrate", "--maps", str(maps), "--out", str(cal), "--split", "all", "--max-frames", "8").exit_code == 0
    )
    out, png = tmp_path / "rel.h5", tmp_path / "rel.png"
    res = _cli("reliability", "--maps", str(maps), "--calibration", str(cal), "--split", "all", "--max-frames", "8",
               "--out", str(out), "--figure", str(png))  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "ECE raw" in res.output and "all unseen" in res.output and png.stat().st_size > 1000
    check, summary = read_reliability(out)
    assert summary["model"] == "Nearest fill" and summary["calibrated_on"] and len(check.band_pixels) == 5
    assert check.pixel_raw.total == sum(check.band_pixels)
    res = _cli("reliability", "--maps", str(maps), "--out", str(out), "--split", "all")
    assert res.exit_code == 2 and "already exists" in res.output, res.output
    for args, needle in (
        (("--maps", str(frames)), "is not an occplan.maps file"),
        (("--maps", str(maps), "--calibration", str(maps)), "expected 'occplan.calibration'"),
    ):
        res = _cli("reliability", *args, "--split", "all", "--out", str(tmp_path / "bad.h5"))
        assert res.exit_code == 2 and needle in res.output and "Traceback" not in res.output, res.output
    assert not (tmp_path / "bad.h5").exists()
