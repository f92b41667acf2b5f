import functools
import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stages.compliance import path_compliance
from stages.core import labels as L
from stages.core.geometry import BevGeometry, resample_path
from stages.metrics.paths import average_angle_difference, discrete_frechet, heading_change_deg, path_length
from stages.metrics.registry import BY_KEY, METRICS, RowFrames, in_table, reference_markdown
from stages.metrics.safety import CAR_HALF_WIDTH_M, FrameSafety, footprint_hits, gt_nondrivable, unsafe_share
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
from stages.planning.arms import Arms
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


def _safety(ok, unsafe=None, first=None, depth=None):
    """FrameSafety of plans: compliant unless ``first`` (m) / ``depth`` (m) say otherwise; NaN where failed."""
    n = len(ok)
    nan = np.full(n, np.nan)
    v = lambda x, default: np.where(ok, np.asarray(x if x is not None else np.full(n, default), float), np.nan)  # noqa: E731
    first_v = v(first, np.inf)
    seen = np.where(np.isfinite(first_v), 1.0, nan)
    return FrameSafety(v(unsafe, 0.0), v(depth, 0.0), first_v, v(None, 0.0), seen)


def _rows(paths: dict[str, list[np.ndarray | None]], branches=None, subset=None, turn=None, unsafe=None, arms=None,
          first=None, depth=None):  # fmt: skip
    """RowFrames of each row over the same frames; None = a failed plan. GT is ``paths["GT"]``."""
    gt = [p if p is not None else np.zeros((0, 3)) for p in paths["GT"]]
    n = len(gt)
    out = {}
    arm = lambda name: [a if a is not None else Arms.none() for a in (arms or {}).get(name, [None] * n)]  # noqa: E731
    for name, ps in paths.items():
        ok = np.array([p is not None for p in ps])
        safety = _safety(ok, (unsafe or {}).get(name), (first or {}).get(name), (depth or {}).get(name))
        out[name] = RowFrames(
            [p if p is not None else np.zeros((0, 3)) for p in ps], gt, ok, np.array([p is not None for p in paths["GT"]]),
            np.asarray((branches or {}).get(name, np.zeros(n)), int), np.asarray((branches or {}).get("GT", np.zeros(n)), int),
            arm(name), arm("GT"), safety,
            np.asarray(subset if subset is not None else np.full(n, HARD), np.uint8),
            np.asarray(turn if turn is not None else np.full(n, 90.0), float), float("nan"), 0.4,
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
                 unsafe={"Bad": [0.3]}, first={"Bad": [3.0]}, depth={"Bad": [0.9]})  # fmt: skip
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
    assert cells["Fails"]["compliant_pct"].value == 0.0  # ... nor a compliant plan
    assert math.isnan(cells["Fails"]["noncompliant_pct"].value) and cells["Bad"]["noncompliant_pct"].value == 100.0


def _t_arms(*deg: float) -> Arms:
    """Arms at these directions (deg) from the ego of a 128 px map."""
    t = np.radians(np.array(deg, float))
    return Arms(
        np.stack([64 + 50 * np.cos(t), 64 - 50 * np.sin(t)], axis=1), t, np.full(len(deg), 7.0), np.full(len(deg), 20.0)
    )


def test_branch_f1_matches_arms_by_direction_and_punishes_invention_and_mirroring():
    gt = _left_turn()
    t = _t_arms(90, 180, 270)  # a T: ahead, left, back
    rows = _rows({"Exact": [gt] * 2, "Over": [gt] * 2, "Under": [gt] * 2, "Mirror": [gt] * 2, "GT": [gt] * 2},
                 branches={"Exact": [2, 0], "Over": [3, 1], "Under": [1, 0], "Mirror": [2, 0], "GT": [2, 0]},
                 arms={"Exact": [t, None], "Over": [_t_arms(80, 185, 265, 0), _t_arms(90, 270)],
                       "Under": [_t_arms(90, 270), None], "Mirror": [_t_arms(90, 0, 270), None],
                       "GT": [t, None]})  # fmt: skip
    cells = _cells(rows)
    f1, ratio = lambda r: cells[r]["branch_f1_pct"].value, lambda r: cells[r]["branch_ratio_pct"].value
    assert f1("Exact") == 100.0  # the second frame: neither map has an arm, 1
    assert f1("Over") == pytest.approx(100 * (6 / 7 + 0) / 2)  # 3 of 4 matched within 30 deg; 2 invented arms
    assert f1("Under") == pytest.approx(100 * (4 / 5 + 1) / 2)
    assert f1("Mirror") == pytest.approx(100 * (4 / 6 + 1) / 2)  # the side street on the wrong side: both costs
    assert ratio("Mirror") == 100.0  # ... which the paper's count ratio cannot see
    assert cells["Over"]["arm_precision_pct"].value < 100 and cells["Over"]["arm_recall_pct"].value == 100.0
    assert cells["Under"]["arm_precision_pct"].value == 100.0 and cells["Under"]["arm_recall_pct"].value < 100
    _header, text = table_text([cells], [BY_KEY["branch_f1_pct"], BY_KEY["branch_ratio_pct"]])
    bold = {row[0][0]: (row[1][1], row[2][1]) for row in text}
    assert bold["Exact"] == (True, False) and not any(b[1] for b in bold.values())  # raw ratio never bold


def test_a_safety_column_bolds_no_row_that_fails_more_than_ol():
    gt = _left_turn()
    # "Refuses" fails half its frames and touches nothing when it plans; OL plans every frame, once unsafely.
    rows = _rows({"OL": [gt] * 4, "Refuses": [gt, None, gt, None], "GT": [gt] * 4},
                 first={"OL": [2.0, np.inf, np.inf, np.inf]}, depth={"OL": [0.5, 0, 0, 0]})  # fmt: skip
    cells = _cells(rows)
    assert cells["Refuses"]["noncompliant_pct"].value < cells["OL"]["noncompliant_pct"].value
    _header, text = table_text([cells], [BY_KEY["noncompliant_pct"], BY_KEY["compliant_pct"], BY_KEY["frechet_px"]])
    bold = {row[0][0]: [c[1] for c in row[1:]] for row in text}
    assert bold["Refuses"] == [False, False, True]  # best on non-compliance, but it fails more: not bold
    assert bold["OL"] == [True, True, True]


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
    shares, compliance = {}, {}
    for name, m, layer in (("GT", gt, "gt"), ("invented", invented, "pred")):
        fs = skeletonize_frame(m, layer, geom)
        _, res = plan_frame(fs.drivable, fs.graph, goal, geom, PlannerConfig())
        assert res.success, name
        shares[name] = unsafe_share(res.path, hits)
        compliance[name] = path_compliance(res.path, gt, geom.m_per_px)
    assert shares["GT"] == 0.0 and compliance["GT"].compliant  # a path planned on GT keeps to GT's road
    assert shares["invented"] > 0.1  # it cuts across the corner's building ...
    assert not compliance["invented"].compliant and compliance["invented"].depth_m > 2.0  # ... deep into it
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


def test_commitment_counts_only_safe_turns_into_gts_branch():
    gt = _left_turn()
    invented = np.concatenate([_line(64, 120, 64, 100), _line(64, 100, 24, 100)[1:]])  # left, 8 m early: no street
    rows = _rows({"Safe": [gt] * 4, "Invented": [invented] * 4, "Crashes": [gt] * 4, "Grazes": [gt] * 4,
                  "GT": [gt] * 4},
                 first={"Crashes": [6.0] * 4, "Grazes": [14.0] * 4},
                 depth={"Crashes": [0.6] * 4, "Grazes": [0.8] * 4})  # fmt: skip
    cells = _cells(rows, which="hard")
    assert cells["Safe"]["ahead_frames"].value == 4.0 and cells["Grazes"]["ahead_frames"].value == 4.0
    assert cells["Invented"]["ahead_frames"].value == 0.0  # the right way, into no branch of GT's
    assert cells["Crashes"]["ahead_frames"].value == 0.0  # off road within the first 10 m
    deep = _rows({"Deep": [gt] * 4, "GT": [gt] * 4}, first={"Deep": [14.0] * 4}, depth={"Deep": [1.5] * 4})
    assert _cells(deep, which="hard")["Deep"]["ahead_frames"].value == 0.0  # through a building beyond 10 m
