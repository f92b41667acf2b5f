import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.ndimage import distance_transform_edt

from stages.core import labels as L
from stages.planning.dubins import arc_end, dubins_point, dubins_pose
from stages.planning.hybrid_astar import PlannerConfig, hybrid_astar, profile_config
from stages.planning.skeleton import END, JUNCTION, close_mask, road_mask, skeleton_graph

M = 0.4  # m/px
UP = math.pi / 2
START = (64.0, 120.0, UP)


def _road(h=128, w=128):
    return np.zeros((h, w), bool)


def straight():
    m = _road()
    m[:, 54:74] = True
    return m, (64.0, 10.0)


def l_turn():
    m = _road()
    m[40:128, 54:74] = True
    m[40:60, 0:74] = True
    return m, (4.0, 50.0)


def t_junction():
    m = _road()
    m[40:128, 54:74] = True
    m[40:60, :] = True
    return m, (123.0, 50.0)


def four_way():
    m = _road()
    m[:, 54:74] = True
    m[54:74, :] = True
    return m, (4.0, 64.0)


def s_curve():
    m = _road()
    yy, xx = np.mgrid[0:128, 0:128]
    centre = 64 + 14 * np.sin(np.clip(120 - yy, 0, None) / 116 * 2 * np.pi)
    m[np.abs(xx - centre) < 11] = True
    return m, (float(centre[4, 0]), 4.0)


def narrow_gap():
    m = _road()
    m[:, 44:84] = True
    m[60:66, :] = False
    m[60:66, 58:70] = True  # a 12 px = 4.8 m gap: a 2 m wide car fits
    return m, (64.0, 10.0)


SOLVABLE = [straight, l_turn, t_junction, four_way, s_curve, narrow_gap]


def check_path(res, free, start, goal, cfg):
    p = res.path
    assert res.success and res.status == "ok" and len(p) >= 2
    assert np.allclose(p[0], start, atol=1e-6)
    assert math.hypot(p[-1, 0] - goal[0], p[-1, 1] - goal[1]) <= cfg.goal_tol_m / M + 1e-6
    # Margin: every footprint disc's centre keeps the discs' radius from non-free pixels (edge-padded EDT).
    pad = 10
    clear = distance_transform_edt(np.pad(free, pad, mode="edge"))[pad:-pad, pad:-pad]
    for off in np.asarray(cfg.disc_offsets_m) / M:
        x, y = p[:, 0] + off * np.cos(p[:, 2]), p[:, 1] - off * np.sin(p[:, 2])
        cols, rows = np.floor(x + 0.5).astype(int), np.floor(y + 0.5).astype(int)
        if off == 0:
            assert ((cols >= 0) & (cols < free.shape[1]) & (rows >= 0) & (rows < free.shape[0])).all()
        cols, rows = np.clip(cols, 0, free.shape[1] - 1), np.clip(rows, 0, free.shape[0] - 1)  # the edge continues
        assert (clear[rows, cols] >= max(cfg.clearance_m / M, 1.0) - 1e-9).all()
    # Curvature: heading change per distance never exceeds 1 / min radius.
    ds = np.hypot(*np.diff(p[:, :2], axis=0).T)
    dth = np.abs((np.diff(p[:, 2]) + math.pi) % (2 * math.pi) - math.pi)
    kmax = np.max(np.abs(cfg.curvatures())) * M  # per px
    ok = ds > 1e-6
    assert (dth[ok] / ds[ok] <= kmax * 1.02 + 1e-6).all()


@pytest.mark.parametrize("make", SOLVABLE, ids=lambda f: f.__name__)
@pytest.mark.parametrize("profile", ["default", "paper"])
def test_hand_made_maps_are_solved(make, profile):
    free, goal = make()
    if profile == "paper" and make in (l_turn, t_junction, four_way):
        pytest.skip("the paper's 48 px turning radius does not fit a 20 px road turn at this scale")
    cfg = profile_config(profile, M)
    res = hybrid_astar(free, START, goal, m_per_px=M, cfg=cfg)
    check_path(res, free, START, goal, cfg)


def test_paper_profile_turns_on_a_map_scaled_for_it():
    # The original constants (48 px radius) need a wide junction: a 60 px road.
    m = np.zeros((256, 256), bool)
    m[60:256, 100:160] = True
    m[60:120, :160] = True
    res = hybrid_astar(m, (130.0, 250.0, UP), (10.0, 90.0), m_per_px=M, cfg=profile_config("paper", M))
    check_path(res, m, (130.0, 250.0, UP), (10.0, 90.0), profile_config("paper", M))


def test_goal_with_heading():
    free, _ = l_turn()
    res = hybrid_astar(free, START, (8.0, 50.0, math.pi), m_per_px=M)
    assert res.success
    assert abs(((res.path[-1, 2] - math.pi) + math.pi) % (2 * math.pi) - math.pi) <= math.radians(15.0)


def test_unsolvable_maps_fail_fast_with_the_right_status():
    free, goal = straight()
    blocked = free.copy()
    blocked[60:66, :] = False
    res = hybrid_astar(blocked, START, goal, m_per_px=M)
    assert res.status == "no_path" and res.expansions == 0 and res.ms < 200
    res = hybrid_astar(_road(), START, goal, m_per_px=M)
    assert res.status == "no_road" and not res.success and len(res.path) == 0
    res = hybrid_astar(free, (5.0, 120.0, UP), goal, m_per_px=M)
    assert res.status == "start_blocked"
    res = hybrid_astar(free, START, (5.0, 10.0), m_per_px=M)
    assert res.status == "goal_blocked"
    res = hybrid_astar(free, START, (float("nan"), 10.0), m_per_px=M)
    assert not res.success


def test_node_limit():
    free, goal = s_curve()
    res = hybrid_astar(free, START, goal, m_per_px=M, cfg=PlannerConfig(max_expansions=3, analytic=False))
    assert res.status == "node_limit" and res.expansions >= 3


def test_reverse_option_finds_a_path_behind():
    free, _ = straight()
    res = hybrid_astar(free, START, (64.0, 126.0), m_per_px=M, cfg=PlannerConfig(reverse=True))
    assert res.success and res.path[-1, 1] > START[1]


def test_unknown_profile():
    with pytest.raises(ValueError, match="unknown planner profile"):
        profile_config("fast", M)


def test_dubins_paths_end_where_they_should():
    rng = np.random.default_rng(0)
    segs = np.zeros((3, 2))
    for _ in range(300):
        x0, y0, t0, x1, y1, t1 = rng.uniform(-30, 30, 6)
        length = dubins_pose(x0, y0, t0, x1, y1, t1, 5.0, segs)
        assert np.isfinite(length) and length >= math.hypot(x1 - x0, y1 - y0) - 1e-9
        x, y, t = x0, y0, t0
        for k, s in segs:
            x, y, t = arc_end(x, y, t, k, s)
        assert math.hypot(x - x1, y - y1) < 1e-5
        assert np.all(np.abs(segs[:, 0]) <= 1 / 5.0 + 1e-12)
    # Straight ahead: exactly the distance.
    assert dubins_pose(0, 0, 0, 10, 0, 0, 5.0, segs) == pytest.approx(10.0)
    assert dubins_point(0, 0, 0, 10, 0, 5.0, segs) == pytest.approx(10.0)
    # A quarter circle to the left.
    assert dubins_pose(0, 0, 0, 5, 5, math.pi / 2, 5.0, segs) == pytest.approx(5 * math.pi / 2)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), profile=st.sampled_from(["default", "paper"]))
def test_random_maps_never_return_an_infeasible_path(seed, profile):
    rng = np.random.default_rng(seed)
    free = np.ones((96, 96), bool)
    for _ in range(int(rng.integers(0, 14))):
        r, c = rng.integers(0, 96, 2)
        free[r : r + int(rng.integers(3, 20)), c : c + int(rng.integers(3, 20))] = False
    free[86:96, 40:56] = True
    start = (48.0, 90.0, UP)
    goal = (float(rng.uniform(5, 90)), float(rng.uniform(5, 60)))
    cfg = profile_config(profile, M)
    res = hybrid_astar(free, start, goal, m_per_px=M, cfg=cfg)
    assert res.status in ("ok", "no_path", "start_blocked", "goal_blocked", "node_limit")
    assert res.ms < 5000
    if res.success:
        # The goal may be snapped to the nearest safe pixel within the tolerance.
        check_path(res, free, start, goal, replace_tol(cfg))
    else:
        assert len(res.path) == 0 and math.isinf(res.cost)


def replace_tol(cfg: PlannerConfig) -> PlannerConfig:
    from dataclasses import replace

    return replace(cfg, goal_tol_m=2 * cfg.goal_tol_m)


# ------------------------------------------------------------------ skeleton


def test_skeleton_of_a_four_way_crossing():
    free, _ = four_way()
    g = skeleton_graph(free, m_per_px=M)
    assert (g.kinds == JUNCTION).sum() == 1 and (g.kinds == END).sum() == 4
    assert g.branch_count == 3 and len(g.edges) == 4
    j = g.waypoints[g.kinds == JUNCTION][0]
    assert np.allclose(j, (63.5, 63.5), atol=2.0)
    # Ends reach the image border (the padding keeps roads that leave the view).
    ends = g.waypoints[g.kinds == END]
    assert (np.minimum(ends, 127 - ends).min(axis=1) <= 2).all()


def test_skeleton_t_junction_and_straight_road():
    free, _ = t_junction()
    assert skeleton_graph(free, m_per_px=M).branch_count == 2
    free, _ = straight()
    g = skeleton_graph(free, m_per_px=M)
    assert g.branch_count == 0 and (g.kinds == END).sum() == 2 and len(g.edges) == 1


def test_short_spurs_are_pruned_and_near_waypoints_merged():
    free, _ = straight()
    free[60:68, 74:80] = True  # a 6 px bump beside the road makes a short spur
    g = skeleton_graph(free, m_per_px=M)
    assert g.branch_count == 0 and (g.kinds == JUNCTION).sum() == 0


def test_empty_mask_and_closing():
    g = skeleton_graph(np.zeros((32, 32), bool), m_per_px=M)
    assert len(g.waypoints) == 0 and g.branch_count == 0 and not g.skeleton.any()
    sparse = np.zeros((64, 64), bool)
    sparse[::3, 28:36] = True  # ring-like rows of a scan
    closed = close_mask(sparse, m_per_px=M, dilate_m=3.2, erode_m=2.6)
    assert closed[:, 30:34].all()
    assert road_mask(np.array([[7, 8], [0, 7]], np.uint8)).tolist() == [[True, False], [False, True]]


def test_odd_kernels_close_symmetrically_and_even_ones_do_not():
    """An even square has no centre pixel: OpenCV anchors it off-centre and the closing grows the
    mask towards the right and bottom only (issue 24); odd sides close symmetrically."""
    block = np.zeros((64, 64), bool)
    block[24:40, 24:40] = True  # symmetric about the image centre
    even = close_mask(block, m_per_px=0.4, dilate_m=3.2, erode_m=2.6)  # the shipped 8 / 6 px
    assert not np.array_equal(even, even[::-1, ::-1])
    assert even[24:40, 40].all() and not even[24:40, 23].any()  # grew right, not left
    odd = close_mask(block, m_per_px=0.4, dilate_m=3.2, erode_m=2.6, odd=True)  # 9 / 7 px
    assert np.array_equal(odd, odd[::-1, ::-1]) and np.array_equal(odd, odd.T)
    assert odd.sum() == (16 + 2) ** 2  # 9 - 7 = 2 px of growth, one a side


def test_seen_obstacles_stay_obstacles_through_closing_filling_and_the_ego_disc():
    from stages.planning.skeleton import drivable_area

    scan = np.zeros((64, 64), np.uint8)
    scan[::2, 20:44] = L.ROAD  # sparse rings of road, as a scan sees it
    scan[30:33, 30:33] = L.CAR  # a car seen in the middle of the road, next to the ego
    seen = (scan != 0) & (scan != L.ROAD)
    kw = {"m_per_px": 0.4, "kind": "scan", "ego_px": (32.0, 32.0)}
    assert drivable_area(scan, **kw)[30:33, 30:33].all()  # closing and the ego disc made it road
    kept = drivable_area(scan, **kw, obstacles=seen)
    assert not kept[30:33, 30:33].any() and kept[10:20, 26:38].all()


def test_the_scan_s_notches_cut_the_drivable_mask_but_grow_no_twigs_in_the_skeleton():
    """A predicted straight road whose kerbs the scan saw as a row of parked cars' points: the
    car may not drive on them, but the skeleton (where the roads go) is traced without them, so
    it stays one straight road instead of growing a twig into every notch."""
    from stages.core.geometry import BevGeometry
    from stages.planning.frame import plan_frame, skeletonize_frame

    geom = BevGeometry(size_px=128, m_per_px=0.4)
    pred = np.full((128, 128), L.SIDEWALK, np.uint8)
    pred[:, 44:84] = L.ROAD  # a 16 m wide road through the ego
    scan = np.zeros_like(pred)
    for r in range(4, 124, 9):  # a car's few points every 3.6 m along both kerbs, 2 px deep into the road
        scan[r : r + 2, 44:46] = L.CAR
        scan[r : r + 2, 82:84] = L.CAR
    notched = scan == L.CAR
    fs = skeletonize_frame(pred, "pred", geom, scan=scan)
    assert not (fs.drivable & notched).any()  # seen obstacles stay obstacles
    assert fs.topology is not None and fs.topology[notched].all()
    assert fs.graph.branch_count == 0, fs.graph.branch_count  # one road, no junction
    twigs = skeleton_graph(fs.drivable, m_per_px=geom.m_per_px)
    assert twigs.branch_count > 0  # what tracing the notched mask gave: a twig into the notches
    _, res = plan_frame(fs.drivable, fs.graph, np.array([64.0, 0.0]), geom, PlannerConfig())
    assert res.success
    c = np.clip(np.floor(res.path[:, 0] + 0.5).astype(int), 0, 127)
    r = np.clip(np.floor(res.path[:, 1] + 0.5).astype(int), 0, 127)
    assert not notched[r, c].any()


def _standable_by_warping(safe: np.ndarray, cfg: PlannerConfig, m_per_px: float, n_headings: int = 16) -> np.ndarray:
    """The reference: the mask warped once per heading and disc (OpenCV, nearest, edge continued)."""
    import cv2

    h, w = safe.shape
    out = np.zeros_like(safe)
    for theta in np.arange(n_headings) * (math.pi / n_headings):
        fits = safe.copy()
        for off in [o / m_per_px for o in cfg.disc_offsets_m if o != 0.0]:
            dx, dy = off * math.cos(theta), -off * math.sin(theta)
            m = np.array([[1.0, 0.0, -dx], [0.0, 1.0, -dy]])
            moved = cv2.warpAffine(safe.astype(np.uint8), m, (w, h), flags=cv2.INTER_NEAREST,
                                   borderMode=cv2.BORDER_REPLICATE)  # fmt: skip
            fits &= moved.astype(bool)
        out |= fits
    return out


@pytest.mark.parametrize("m_per_px", [0.2, 0.3, 0.4, 0.8])
def test_standable_mask_is_the_warped_masks(m_per_px: float) -> None:
    """Views into the padded mask at OpenCV's whole-pixel shifts give the warps' answer exactly."""
    from scipy.ndimage import binary_dilation

    from stages.planning.hybrid_astar import safe_mask, standable_mask

    rng = np.random.default_rng(int(m_per_px * 10))
    cfg = PlannerConfig()
    for _ in range(6):
        road = binary_dilation(rng.random((90, 110)) < 0.004, iterations=int(rng.integers(2, 10)))
        road |= rng.random(road.shape) < 0.05  # speckle: single safe pixels test the rounding
        safe = safe_mask(road, cfg.clearance_m / m_per_px)
        assert np.array_equal(standable_mask(safe, cfg, m_per_px), _standable_by_warping(safe, cfg, m_per_px))


def test_fill_small_holes_fills_exactly_the_small_enclosed_holes() -> None:
    """Against a plain reference (scipy's 4-connected labels, each hole's area and whether it
    reaches the border), on masks with holes of every size, some at the border."""
    from scipy.ndimage import label

    from stages.planning.skeleton import fill_small_holes

    rng = np.random.default_rng(11)
    for _ in range(20):
        mask = rng.random((70, 90)) > rng.uniform(0.02, 0.4)
        lab, n = label(~mask, structure=[[0, 1, 0], [1, 1, 1], [0, 1, 0]])
        want = mask.copy()
        for k in range(1, n + 1):
            hole = lab == k
            border = hole[0].any() or hole[-1].any() or hole[:, 0].any() or hole[:, -1].any()
            if not border and hole.sum() <= 4.0 / (0.5 * 0.5):
                want |= hole
        assert np.array_equal(fill_small_holes(mask, m_per_px=0.5, max_hole_m2=4.0), want)
