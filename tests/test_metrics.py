import functools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stages.metrics.paths import (
    average_angle_difference,
    discrete_frechet,
    heading_change_deg,
    makes_the_turn,
    path_length,
    resample,
)
from stages.metrics.score import aggregate, frames_ahead, score_frame
from stages.metrics.tables import table_cells, to_latex, to_markdown


def brute_frechet(p, q):
    @functools.cache
    def c(i, j):
        d = math.dist(p[i], q[j])
        if i == 0 and j == 0:
            return d
        if i == 0:
            return max(c(0, j - 1), d)
        if j == 0:
            return max(c(i - 1, 0), d)
        return max(min(c(i - 1, j), c(i - 1, j - 1), c(i, j - 1)), d)

    return c(len(p) - 1, len(q) - 1)


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 12), st.integers(1, 12), st.integers(0, 10_000))
def test_frechet_matches_brute_force(n, m, seed):
    rng = np.random.default_rng(seed)
    p, q = rng.uniform(-10, 10, (n, 2)), rng.uniform(-10, 10, (m, 2))
    expected = brute_frechet(tuple(map(tuple, p)), tuple(map(tuple, q)))
    assert discrete_frechet(p, q) == pytest.approx(expected, abs=1e-12)


def test_frechet_known_values_and_long_curves():
    a = np.array([[0, 0], [1, 0], [2, 0]], float)
    b = np.array([[0, 1], [1, 1], [2, 1]], float)
    assert discrete_frechet(a, b) == pytest.approx(1.0)
    assert discrete_frechet(a, a[::-1]) == pytest.approx(2.0)  # direction matters
    long = np.stack([np.arange(5000.0), np.zeros(5000)], axis=1)
    assert discrete_frechet(long, long + [0, 3]) == pytest.approx(3.0)  # no recursion limit
    with pytest.raises(ValueError):
        discrete_frechet(np.zeros((0, 2)), a)


def test_aad_hand_computed():
    gt = np.array([[0, 0, 0.0], [10, 0, math.radians(90)]])
    path = np.array([[1, 0, math.radians(10)], [9, 0, math.radians(60)], [10, 1, math.radians(-170)]])
    # nearest GT nodes: 0, 1, 1 -> |10|, |60 - 90| = 30, |-170 - 90| wrapped = 100
    assert average_angle_difference(path, gt) == pytest.approx((10 + 30 + 100) / 3)


def test_lengths_resampling_and_turns():
    p = np.array([[0, 0, 0], [3, 4, 0]], float)
    assert path_length(p) == 5.0 and path_length(p[:1]) == 0.0
    r = resample(p, 1.0)
    assert len(r) == 6 and np.allclose(r[-1], p[-1]) and np.allclose(np.diff(r[:, 0]), 0.6)
    arc = np.array([[0, 0, 0], [1, 1, math.pi / 4], [2, 2, math.pi / 2]])
    assert heading_change_deg(arc) == pytest.approx(90.0)
    assert makes_the_turn(50.0, 90.0) is True
    assert makes_the_turn(40.0, 90.0) is False  # less than half
    assert makes_the_turn(-80.0, 90.0) is False  # other direction
    assert makes_the_turn(10.0, 5.0) is None  # the GT path does not turn


def test_failed_plan_is_the_start_pose_alone():
    gt = np.stack([np.full(11, 50.0), np.linspace(100, 0, 11), np.full(11, math.pi / 2)], axis=1)
    start = np.array([50.0, 100.0, math.pi / 2])
    s = score_frame(np.zeros((0, 3)), gt, start, n_layer=0, n_gt=2)
    assert s.length_pct == 0.0 and s.frechet_px == pytest.approx(100.0) and s.aad_deg == 0.0 and s.branch_pct == 0.0
    same = score_frame(gt, gt, start, 3, 3)
    assert same.frechet_px == 0.0 and same.aad_deg == 0.0 and same.length_pct == 100.0 and same.branch_pct == 100.0


def test_frames_ahead_on_a_known_turn():
    # One left turn event over 6 frames: the GT path turns in frames 2..5 (90 deg);
    # the layer's path makes it in frames 4 and 5 only -> 2 frames ahead, GT bound 4.
    turn_id = np.array([-1, 0, 0, 0, 0, 0, 0])
    gt_change = np.array([0, 10, 20, 90, 90, 90, 90.0])
    layer_change = np.array([0, 0, 0, 10, 30, 60, 85.0])
    ok = np.ones(7, bool)
    ahead, bound, n = frames_ahead(turn_id, layer_change, gt_change, ok)
    assert (ahead, bound, n) == (2.0, 4.0, 1)
    assert frames_ahead(np.full(3, -1), np.zeros(3), np.zeros(3), np.ones(3, bool))[2] == 0


def test_aggregate_branch_raw_and_capped():
    per = {
        "gt_ok": np.ones(3, bool), "success": np.array([1, 1, 0], bool),
        "frechet_px": np.array([1.0, 2.0, 3.0]), "aad_deg": np.zeros(3), "length_pct": np.array([50.0, 100.0, 0.0]),
        "branch_pct": np.array([150.0, 50.0, np.nan]),
    }  # fmt: skip
    a = aggregate(per, np.arange(3))
    assert a["branch_pct"] == 100.0 and a["branch_capped_pct"] == 75.0
    assert a["frechet_px"] == 2.0 and a["failure_pct"] == pytest.approx(100 / 3)


def test_tables_bold_the_best_but_never_gt():
    rows = {
        "OL": {"frechet_px": 20.0, "aad_deg": 10.0},
        "Ours": {"frechet_px": 8.0, "aad_deg": 12.0},
        "GT": {"frechet_px": 0.0, "aad_deg": 0.0},
    }
    header, cells = table_cells(rows, ["frechet_px", "aad_deg"], False)
    md = to_markdown(header, cells)
    assert "| Ours | **8.00** | 12.00 |" in md and "| OL | 20.00 | **10.00** |" in md and "**0.00**" not in md
    tex = to_latex(header, cells, "Table 1: 100% test", "tab:t1")
    assert r"\toprule" in tex and r"\textbf{8.00}" in tex and r"100\%" in tex


def test_frechet_many_matches_one_at_a_time():
    from stages.metrics.paths import frechet_many

    rng = np.random.default_rng(4)
    ps = [rng.uniform(0, 50, (int(rng.integers(1, 40)), 2)) for _ in range(30)]
    qs = [rng.uniform(0, 50, (int(rng.integers(1, 40)), 2)) for _ in range(30)]
    assert np.allclose(frechet_many(ps, qs), [discrete_frechet(p, q) for p, q in zip(ps, qs, strict=True)])
    assert len(frechet_many([], [])) == 0


def test_ratio_columns_bold_the_value_nearest_100():
    rows = {"A": {"length_pct": 130.0}, "B": {"length_pct": 90.0}, "GT": {"length_pct": 100.0}}
    header, cells = table_cells(rows, ["length_pct"], False)
    assert cells[1][1] == ("90.00", True) and cells[0][1] == ("130.00", False)
