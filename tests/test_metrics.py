import functools
import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stages import labels as L
from stages.geometry import BevGeometry, resample_path
from stages.metrics.paths import average_angle_difference, discrete_frechet, heading_change_deg, path_length
from stages.metrics.registry import BY_KEY, METRICS, RowFrames, in_table, reference_markdown
from stages.metrics.safety import CAR_HALF_WIDTH_M, footprint_hits, gt_nondrivable, unsafe_share
from stages.metrics.score import (
    Clusters,
    frame_clusters,
    metric_cell,
    paired_differences,
    per_frame_values,
    replicate_weights,
    table_cells,
)
from stages.metrics.tables import table_text, to_latex, to_markdown
from stages.render.events import EASY, HARD, NEITHER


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
    r = resample_path(p, 1.0)
    assert len(r) == 6 and np.allclose(r[-1], p[-1]) and np.allclose(np.diff(r[:, 0]), 0.6)
    arc = np.array([[0, 0, 0], [1, 1, math.pi / 4], [2, 2, math.pi / 2]])
    assert heading_change_deg(arc) == pytest.approx(90.0)


def test_frechet_many_matches_one_at_a_time():
    from stages.metrics.paths import frechet_many

    rng = np.random.default_rng(4)
    ps = [rng.uniform(0, 50, (int(rng.integers(1, 40)), 2)) for _ in range(30)]
    qs = [rng.uniform(0, 50, (int(rng.integers(1, 40)), 2)) for _ in range(30)]
    assert np.allclose(frechet_many(ps, qs), [discrete_frechet(p, q) for p, q in zip(ps, qs, strict=True)])
    assert len(frechet_many([], [])) == 0


# ------------------------------------------------------------------ hand-made rows

UP = math.pi / 2


def _line(x0, y0, x1, y1, n=40):
    th = math.atan2(-(y1 - y0), x1 - x0)  # screen: py grows down, theta CCW on screen
    return np.stack([np.linspace(x0, x1, n), np.linspace(y0, y1, n), np.full(n, th)], axis=1)


def _left_turn():
    """Up 40 px, then left 40 px (a GT path turning 90 deg left)."""
    a = _line(64, 120, 64, 80)
    b = _line(64, 80, 24, 80)
    return np.concatenate([a, b[1:]])


def _rows(paths: dict[str, list[np.ndarray | None]], branches=None, subset=None, turn=None, unsafe=None):
    """RowFrames of each row over the same frames; None = a failed plan. GT is ``paths["GT"]``."""
    gt = [p if p is not None else np.zeros((0, 3)) for p in paths["GT"]]
    n = len(gt)
    out = {}
    for name, ps in paths.items():
        ok = np.array([p is not None for p in ps])
        out[name] = RowFrames(
            [p if p is not None else np.zeros((0, 3)) for p in ps], gt, ok, np.array([p is not None for p in paths["GT"]]),
            np.asarray((branches or {}).get(name, np.zeros(n)), int), np.asarray((branches or {}).get("GT", np.zeros(n)), int),
            np.asarray((unsafe or {}).get(name, np.where(ok, 0.0, np.nan)), float),
            np.asarray(subset if subset is not None else np.full(n, HARD), np.uint8),
            np.asarray(turn if turn is not None else np.full(n, 90.0), float), float("nan"),
        )  # fmt: skip
    return out


def _cells(rows, which="all", clusters=None):
    values = per_frame_values(rows)
    n = len(rows["GT"])
    subset = rows["GT"].subset
    clusters = clusters or Clusters(np.zeros(n, np.int64), np.array([True]))
    w = replicate_weights(clusters, n_boot=200)
    return table_cells(values, [m for m in METRICS if m.aggregate != "constant"], subset, which, clusters, w)


def test_a_failed_plan_never_wins_a_column():
    gt = _left_turn()
    wrong_way = np.concatenate([_line(64, 120, 64, 80), _line(64, 80, 124, 80)[1:]])  # turns right: bad success
    rows = _rows({"Fails": [None], "Bad": [wrong_way], "GT": [gt]}, branches={"Fails": [0], "Bad": [0], "GT": [2]},
                 unsafe={"Fails": [np.nan], "Bad": [0.3]})  # fmt: skip
    cells = _cells(rows)
    for m in METRICS:
        if m.best is None or m.aggregate == "constant":
            continue
        fails, bad = cells["Fails"][m.key].value, cells["Bad"][m.key].value
        if math.isnan(fails):
            continue  # not scored: it cannot win
        assert not (fails < bad if m.best == "min" else fails > bad), (m.key, fails, bad)
    assert cells["Fails"]["failed_pct"].value == 100.0 and cells["Bad"]["failed_pct"].value == 0.0
    assert math.isnan(cells["Fails"]["frechet_px"].value) and math.isnan(cells["Fails"]["aad_deg"].value)
    assert cells["Fails"]["length_acc_pct"].value == 0.0  # a path that stays at the start
    assert math.isnan(cells["Fails"]["unsafe_plans_pct"].value)  # a car that does not move is not "safe"


def test_branch_accuracy_is_bounded_and_punishes_invention():
    gt = _left_turn()
    rows = _rows({"Over": [gt] * 3, "Under": [gt] * 3, "Exact": [gt] * 3, "GT": [gt] * 3},
                 branches={"Over": [6, 4, 1], "Under": [1, 1, 0], "Exact": [3, 2, 0], "GT": [3, 2, 0]})  # fmt: skip
    cells = _cells(rows)
    acc, ratio = lambda r: cells[r]["branch_acc_pct"].value, lambda r: cells[r]["branch_ratio_pct"].value
    assert acc("Exact") == 100.0 and acc("Over") < 100.0 and acc("Under") < 100.0
    assert acc("Over") == pytest.approx(100 * (0.5 + 0.5 + 0.0) / 3)  # 3/6, 2/4, and 1 branch where GT has 0
    assert ratio("Over") == pytest.approx(100 * (2 + 2) / 2) and ratio("Over") > 100  # the paper's ratio exceeds 100
    per = per_frame_values(rows)["Under"]
    assert np.allclose(per["branch_acc_pct"][:2], per["branch_ratio_pct"][:2])  # equal where N <= N_gt ...
    assert acc("Under") == pytest.approx(100 * (1 / 3 + 1 / 2 + 1) / 3)  # ... and 0 vs 0 agrees
    _header, text = table_text([cells], [BY_KEY["branch_acc_pct"], BY_KEY["branch_ratio_pct"]])
    bold = {row[0][0]: (row[1][1], row[2][1]) for row in text}
    assert bold["Exact"] == (True, False) and not any(b[1] for b in bold.values())  # raw ratio never bold


def test_frames_ahead_ranks_rows_and_gt_is_scored_like_any_row():
    gt, straight = _left_turn(), _line(64, 120, 64, 40)
    # One turn event of 6 frames; GT plans the turn in 5 of them (its own plan fails once).
    rows = _rows({"Early": [gt] * 6, "Late": [straight] * 4 + [gt] * 2, "GT": [None] + [gt] * 5})
    cells = _cells(rows, which="hard")
    assert cells["GT"]["ahead_frames"].value == 5.0
    assert cells["Early"]["ahead_frames"].value == 5.0  # the frame without a GT plan is not scored
    assert cells["Late"]["ahead_frames"].value == 2.0
    assert cells["Late"]["ahead_of_gt_pct"].value == pytest.approx(40.0)
    assert cells["Early"]["ahead_of_gt_pct"].value == pytest.approx(100.0)


def test_easy_frames_ahead_need_the_road_ahead_not_a_stub():
    road = _line(64, 120, 64, 20)
    stub, turn_off = _line(64, 120, 64, 100), _left_turn()
    subset = np.full(6, EASY)
    rows = _rows({"Stub": [stub] * 6, "Off": [turn_off] * 6, "Good": [road] * 6, "GT": [road] * 6}, subset=subset,
                 turn=np.zeros(6))  # fmt: skip
    clusters = Clusters(np.zeros(6, np.int64), np.array([False]))
    cells = _cells(rows, which="easy", clusters=clusters)
    assert cells["Good"]["ahead_frames"].value == 6.0
    assert cells["Stub"]["ahead_frames"].value == 0.0 and cells["Off"]["ahead_frames"].value == 0.0


def test_table1_frames_ahead_is_hard_plus_easy_as_in_the_paper():
    road, turn = _line(64, 120, 64, 20), _left_turn()
    subset = np.array([HARD] * 4 + [EASY] * 6)
    paths = [turn] * 4 + [road] * 6
    rows = _rows({"A": paths, "GT": paths}, subset=subset, turn=np.r_[np.full(4, 90.0), np.zeros(6)])
    clusters = Clusters(np.r_[np.zeros(4), np.ones(6)].astype(np.int64), np.array([True, False]))
    assert _cells(rows, "all", clusters)["A"]["ahead_frames"].value == 4.0 + 6.0


def test_neither_frames_are_in_no_subset():
    road = _line(64, 120, 64, 20)
    rows = _rows({"A": [road] * 3, "GT": [road] * 3}, subset=np.array([NEITHER, EASY, HARD]))
    values = per_frame_values(rows)
    clusters = Clusters(np.zeros(3, np.int64), np.array([True]))
    w = replicate_weights(clusters, n_boot=50)
    m = BY_KEY["frechet_px"]
    assert metric_cell(m, values["A"][m.key], values["GT"][m.key], rows["A"].subset, "hard", clusters, w).n == 1
    assert metric_cell(m, values["A"][m.key], values["GT"][m.key], rows["A"].subset, "all", clusters, w).n == 3
    assert np.isnan(values["A"]["ahead_frames"][0])


# ------------------------------------------------------------------ safety


def _block_map():
    """GT of an L-turn ahead of the ego (image centre, heading up): road up, then left at rows
    20-40; a building fills the inner corner of the turn."""
    gt = np.full((128, 128), L.SIDEWALK, np.uint8)
    gt[20:128, 54:74] = L.ROAD  # up
    gt[20:40, 0:74] = L.ROAD  # left
    gt[44:128, 0:50] = L.BUILDING  # the inner corner of the turn
    gt[0:16, 100:128] = 0  # unknown to GT: never counted
    return gt


def test_a_map_that_invents_road_loses_on_safety():
    from stages.planning.frame import plan_frame, skeletonize_frame
    from stages.planning.hybrid_astar import PlannerConfig

    geom = BevGeometry(size_px=128, m_per_px=0.4)
    gt = _block_map()
    hits = footprint_hits(gt_nondrivable(gt, geom), CAR_HALF_WIDTH_M / geom.m_per_px)
    goal = np.array([2.0, 30.0])
    invented = gt.copy()  # a model that invents a road across the corner's building (a shortcut)
    cv2.line(invented, (64, 64), (0, 34), int(L.ROAD), 18)
    shares = {}
    for name, m in (("GT", gt), ("invented", invented)):
        fs = skeletonize_frame(m, "gt", geom)
        _, res = plan_frame(fs.drivable, fs.graph, goal, geom, PlannerConfig())
        assert res.success, name
        shares[name] = unsafe_share(res.path, hits)
    assert shares["GT"] == 0.0  # the planner's own rule: a path planned on GT is safe against GT
    assert shares["invented"] > 0.1  # it cuts across the corner's building
    assert np.isnan(unsafe_share(np.zeros((0, 3)), hits))


# ------------------------------------------------------------------ intervals


def test_clusters_keep_events_and_chunks_together():
    group = np.zeros(8, int)
    turn = np.array([-1, -1, 0, 0, 0, -1, -1, -1])
    subset = np.array([EASY, EASY, HARD, HARD, HARD, NEITHER, EASY, EASY])
    s = np.array([0, 5, 30, 31, 32, 33, 50, 55.0])
    c = frame_clusters(group, turn, subset, s)
    assert c.n == 4 and c.is_event.sum() == 1
    assert len(set(c.code[2:5])) == 1 and c.code[0] == c.code[1] and c.code[6] == c.code[7]
    w = replicate_weights(c, n_boot=100)
    assert np.allclose(w[:, c.is_event].sum(axis=1), 1) and np.allclose(w[:, ~c.is_event].sum(axis=1), 3)


def test_intervals_cover_the_value_and_paired_differences_see_real_gaps():
    rng = np.random.default_rng(0)
    n = 120
    gt = [_line(64, 120, 64, 20)] * n
    near = [p + np.r_[rng.normal(0, 1.0), 0, 0] for p in gt]
    far = [p + np.r_[rng.normal(8, 1.0), 0, 0] for p in gt]
    # Near2 is another model as good as Near (its own noise, the same distribution): no real gap.
    near2 = [p + np.r_[rng.normal(0, 1.0), 0, 0] for p in gt]
    rows = _rows({"Near": near, "Near2": near2, "Far": far, "GT": gt}, subset=np.full(n, EASY), turn=np.zeros(n))
    clusters = Clusters(np.arange(n) // 10, np.zeros(12, bool))
    cells = _cells(rows, "all", clusters)
    for r in ("Near", "Far"):
        c = cells[r]["frechet_px"]
        assert c.low <= c.value <= c.high and c.high - c.low > 0
    d = paired_differences(cells, "Near")
    assert d["Far"]["frechet_px"].outside_interval and d["Far"]["frechet_px"].value > 5
    same = d["Near2"]["frechet_px"]
    assert abs(same.value) < 0.3 and not same.outside_interval and same.low < 0 < same.high


# ------------------------------------------------------------------ tables and registry


def test_tables_bold_the_best_but_never_gt_and_show_intervals():
    gt, off = _left_turn(), _left_turn() + np.r_[3.0, 0, 0]
    rows = _rows({"OL": [off], "Ours": [gt], "GT": [gt]})
    cells = _cells(rows)
    header, text = table_text([cells], [BY_KEY["frechet_px"]])
    md = to_markdown(header, text)
    assert "| Ours | **0.00" in md and "| GT | 0.00" in md and "±" in md
    tex = to_latex(header, text, "Table 1: 100% test", "tab:t1")
    assert r"\toprule" in tex and r"$\pm$" in tex and r"100\%" in tex


def test_docs_list_every_metric_of_the_registry():
    from pathlib import Path

    docs = (Path(__file__).parents[1] / "docs" / "metrics.md").read_text()
    assert reference_markdown() in docs, "regenerate the table in docs/metrics.md from reference_markdown()"
    assert [m.key for m in in_table("table1")][:2] == ["frechet_px", "aad_deg"]
