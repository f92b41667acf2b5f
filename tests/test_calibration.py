"""Calibration of road probabilities: reliability, ECE, temperature, pooled box risk."""

from __future__ import annotations

import numpy as np
import pytest

from stages.core import labels as L
from stages.core.calibration import (
    apply_temperature,
    brier,
    distance_to_scan_m,
    fit_temperature,
    pixel_outcomes,
    pooled_risk,
    reliability,
)


def _calibrated(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    p = rng.uniform(0, 1, n)
    return p, rng.uniform(0, 1, n) < p


def test_a_calibrated_predictor_has_a_small_ece_and_an_overconfident_one_a_large_ece():
    p, y = _calibrated(200_000)
    good = reliability(p, y)
    assert good.ece < 0.01 and good.total == 200_000
    np.testing.assert_allclose(good.frequency, good.mean_prob, atol=0.02)
    # The same ranking pushed to 0 / 1 (what an L1 to one-hot targets does to a softmax).
    hard = reliability(np.round(p), y)
    assert hard.ece > 0.2
    # A constant at the base rate is calibrated but knows nothing: ECE cannot tell, Brier can.
    flat = np.full_like(p, y.mean())
    assert reliability(flat, y).ece < 0.01
    assert brier(flat, y) > brier(p, y) + 0.05


def test_temperature_scaling_undoes_overconfidence():
    rng = np.random.default_rng(1)
    z = rng.normal(0, 2, 100_000)
    y = rng.uniform(0, 1, len(z)) < 1 / (1 + np.exp(-z))
    over = 1 / (1 + np.exp(-3 * z))
    t = fit_temperature(over, y)
    assert t == pytest.approx(3.0, rel=0.05)
    assert reliability(apply_temperature(over, t), y).ece < reliability(over, y).ece / 3
    with pytest.raises(ValueError, match="no samples"):
        fit_temperature(np.zeros(0), np.zeros(0, bool))


def test_reliability_rejects_mismatched_inputs():
    with pytest.raises(ValueError, match="differ in size"):
        reliability(np.zeros(3), np.zeros(4, bool))
    empty = reliability(np.zeros(0), np.zeros(0, bool))
    assert empty.total == 0 and np.isnan(empty.ece)


def test_distance_to_the_scan_and_the_pixels_that_count():
    scan = np.zeros((9, 9), np.uint8)
    scan[4, 4] = L.ROAD
    d = distance_to_scan_m(scan, 0.4)
    assert d[4, 4] == 0 and d[4, 9 - 1] == pytest.approx(4 * 0.4) and d[0, 0] == pytest.approx(np.hypot(4, 4) * 0.4)
    assert np.isinf(distance_to_scan_m(np.zeros((3, 3), np.uint8), 0.4)).all()
    gt = np.full((9, 9), L.ROAD, np.uint8)
    gt[:, 0] = L.UNLABELED  # GT does not know the first column
    gt[:, 8] = L.BUILDING
    out = pixel_outcomes(np.full((9, 9), 0.7), scan, gt, 0.4)
    assert len(out.prob) == 81 - 1 - 9  # neither the seen pixel nor GT's unknown column
    assert out.is_road.sum() == 81 - 1 - 9 - 9
    near = out.band(0.0, 2.0)
    assert len(near.prob) < len(out.prob) and (near.distance_m < 2.0).all()


def test_pooling_rules_bracket_the_union():
    q = np.array([[0.1, 0.1, 0.1], [0.0, 0.0, 0.9], [0.0, 0.0, 0.0]])
    r = pooled_risk(q)
    assert (r["max"] <= r["independent"] + 1e-12).all() and (r["independent"] <= r["boole"] + 1e-12).all()
    np.testing.assert_allclose(r["independent"], [1 - 0.9**3, 0.9, 0.0])
    np.testing.assert_allclose(r["boole"], [0.3, 0.9, 0.0])


def _strip_town(size: int = 96) -> tuple[np.ndarray, np.ndarray]:
    """GT: a 10 m road (25 px) across a building block; the scan saw one pixel only."""
    gt = np.full((size, size), L.BUILDING, np.uint8)
    gt[35:60, :] = L.ROAD
    scan = np.zeros_like(gt)
    scan[0, 0] = L.BUILDING
    return gt, scan


def test_box_samples_of_a_perfect_map_never_call_a_riskless_box_off_road():
    from stages.core.calibration import RiskCalibration
    from stages.core.geometry import BevGeometry
    from stages.planning.calibrate import CalibrationFrame, box_samples
    from stages.planning.hybrid_astar import PlannerConfig

    gt, scan = _strip_town()
    road = gt == L.ROAD
    geom = BevGeometry(size_px=gt.shape[0], m_per_px=0.4)
    frame = CalibrationFrame(road.astype(np.float64), scan, gt, road)
    risk, off = box_samples(frame, geom, PlannerConfig(), RiskCalibration(), np.random.default_rng(0), n=400)
    assert len(off) >= 300 and 0.05 < off.mean() < 0.95  # both outcomes occur
    # The discs cover the box: a pose whose discs see only road cannot leave the road.
    assert risk.min() == 0.0 and not off[risk == 0.0].any()
    # Every off-road box has a disc over a non-road pixel.
    assert (risk[off] == 1.0).all()
    # No candidate pose (the model calls nothing road): no box, not an error.
    none = CalibrationFrame(np.zeros(gt.shape), scan, gt, np.zeros(gt.shape, bool))
    assert len(box_samples(none, geom, PlannerConfig(), RiskCalibration(), np.random.default_rng(0))[1]) == 0
