"""The closed loop (stages.sim) on the tiny town, each outcome on a hand-made scene with a known
answer, the real GT planner through a junction, the fast scene GT against the exact one, the
navigator's targets, and the figures that must be able to say "worse"."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from stages.core import labels as L
from stages.synth.town import Route
from tests.conftest import TINY_GEOM, TINY_SPEC


@pytest.fixture(scope="module")
def world():
    from stages.sim.sensor import SimSensor
    from stages.sim.world import SceneRaster

    sensor = SimSensor.of(TINY_SPEC)
    return sensor, SceneRaster.of(sensor.town.scene)


@pytest.fixture(scope="module")
def episode(world):
    from stages.sim.episode import make_episode

    sensor, _ = world
    return make_episode(sensor.town, 3, length_m=90.0, min_junctions=1)


def _run(world, episode, planner, cfg=None, raster=None, **kw):
    from stages.sim.loop import run_episode

    sensor, r = world
    return run_episode(episode, sensor, raster or r, planner, TINY_GEOM, cfg, **kw)


def test_the_route_through_a_free_junction_reaches_its_destination(world, episode) -> None:
    from stages.sim.scripted import RouteFollower

    res = _run(world, episode, RouteFollower(episode.route, TINY_GEOM))
    assert res.outcome == "reached", res.outcome
    assert res.route_completion == 1.0
    assert res.collision_label == 0 and res.noncompliant_m < 0.5
    # It drove about the route's length, and the trail ends near the route's end.
    assert 0.8 * res.route_length_m < res.distance_m < 1.1 * res.route_length_m
    assert np.hypot(*(res.trail[-1, 1:3] - episode.route.xy[-1])) <= 5.0


def test_each_step_reports_how_far_along_the_route_the_car_is(world, episode) -> None:
    """What `sim --episodes 1`'s progress bar shows: metres along the route, rising to its length."""
    from stages.pipelines.sim import _step_watchers
    from stages.sim.scripted import RouteFollower

    seen: list[tuple[int, int]] = []
    res = _run(
        world,
        episode,
        RouteFollower(episode.route, TINY_GEOM),
        on_step=_step_watchers(None, lambda m, n: seen.append((m, n))),
    )
    assert res.outcome == "reached" and len(seen) > 10
    metres = [m for m, _ in seen]
    assert metres == sorted(metres) and metres[0] < 5 and metres[-1] > 0.8 * res.route_length_m
    assert {n for _, n in seen} == {int(res.route_length_m)}
    assert _step_watchers(None, None) is None


def test_a_plan_into_a_parked_car_is_a_collision(world, episode) -> None:
    from stages.sim.scripted import RouteFollower
    from stages.sim.world import SceneRaster

    sensor, _ = world
    scene = sensor.town.scene
    k = int(np.searchsorted(episode.route.s_m, 30.0))
    x, y = episode.route.xy[k]
    h = episode.route.heading_rad[k]
    car = np.array([[x, y, math.cos(h), math.sin(h), 2.2, 0.9, 0.0, 1.5, 0.0]])
    blocked = SceneRaster.of(replace(scene, boxes=np.vstack([scene.boxes, car]),
                                     box_labels=np.r_[scene.box_labels, np.uint8(L.CAR)]))  # fmt: skip
    res = _run(world, episode, RouteFollower(episode.route, TINY_GEOM), raster=blocked)
    assert res.outcome == "collision" and res.collision_label == L.CAR
    # It hit the car's near end: about 30 m minus half the two cars' lengths along the route.
    assert 20.0 < res.distance_m < 30.0


def test_a_plan_over_the_kerb_leaves_the_drivable_area(world, episode) -> None:
    from stages.sim.loop import SimConfig
    from stages.sim.scripted import RouteFollower

    # 9 m to the right: past the parking lane (7 m met a parked car first once the car steered
    # within its comfort limits and drove its plans smoothed) and over the kerb.
    res = _run(world, episode, RouteFollower(episode.route, TINY_GEOM, offset_m=9.0))
    assert res.outcome == "off_road", res.outcome
    assert res.noncompliant_m >= SimConfig().off_road_run_m
    assert res.route_completion < 0.5


def test_a_car_that_never_plans_is_stuck(world, episode) -> None:
    from stages.sim.loop import SimConfig
    from stages.sim.scripted import RouteFollower

    res = _run(world, episode, RouteFollower(episode.route, TINY_GEOM, fail=True))
    assert res.outcome == "stuck"
    assert res.distance_m == 0.0
    assert SimConfig().stuck_s <= res.time_s <= SimConfig().stuck_s + 0.2
    assert all(s == "no_path" for s in res.step_status)


def test_a_destination_out_of_reach_times_out(world, episode) -> None:
    from stages.sim.loop import SimConfig, timeout_s
    from stages.sim.scripted import RouteFollower

    # The car is scored against a route whose end lies 1 km beyond where its plans end.
    r = episode.route
    far = Route(np.vstack([r.xy, r.xy[-1] + [1000.0, 0.0]]), np.r_[r.heading_rad, r.heading_rad[-1]],
                np.r_[r.s_m, r.s_m[-1] + 1000.0])  # fmt: skip
    cfg = SimConfig(stuck_s=1e9, timeout_base_s=12.0, timeout_speed_m_s=1e9)
    res = _run(world, replace(episode, route=far), RouteFollower(r, TINY_GEOM), cfg)
    assert res.outcome == "timeout"
    assert abs(res.time_s - timeout_s(cfg, float(far.s_m[-1]))) <= 0.2
    assert res.route_completion < 0.2


def test_the_gt_planner_closes_the_loop_through_a_junction(world, episode) -> None:
    from stages.core.geometry import BevGeometry
    from stages.planning.online import DriveConfig, OnlinePlanner
    from stages.sim.loop import run_episode, world_planner

    # The frames' 0.4 m pixels (on the tiny town's 0.8 m ones GT's own plan cuts the last corner's
    # kerb by more than the tolerance: a planner on a coarse map, not the simulator).
    geom = BevGeometry(size_px=160, m_per_px=0.4)
    sensor, raster = world
    seen = []
    res = run_episode(episode, sensor, raster, OnlinePlanner(world_planner(DriveConfig(layer="gt"), geom), geom), geom, needs_gt=True,
                      on_step=lambda d: seen.append(d["step"].plan.status))  # fmt: skip
    assert res.outcome == "reached", (res.outcome, res.route_completion)
    assert res.collision_label == 0
    assert np.mean(np.array(seen) == "ok") > 0.8
    # Every step is timed, and the car moved only on its own plans (no log after the start).
    assert res.step_ms.shape == (len(res.step_status), 7) and np.all(res.step_ms[:, -1] > 0)


def test_a_plan_made_a_period_ago_is_what_the_car_drives(world, episode) -> None:
    # With the default one-period latency the car does not move in the first period (it has no
    # plan yet); without latency it does.
    from stages.sim.loop import SimConfig
    from stages.sim.scripted import RouteFollower

    late = _run(world, episode, RouteFollower(episode.route, TINY_GEOM), SimConfig(timeout_base_s=0.15,
                                                                                  timeout_speed_m_s=1e9))  # fmt: skip
    now = _run(world, episode, RouteFollower(episode.route, TINY_GEOM), SimConfig(latency_steps=0, timeout_base_s=0.15,
                                                                                 timeout_speed_m_s=1e9))  # fmt: skip
    assert late.trail[1, 4] == 0.0 and now.trail[1, 4] > 0.0


def test_the_fast_scene_gt_is_the_exact_one(world, episode) -> None:
    from stages.core.geometry import ego_from_sensor
    from stages.sim.scene_gt import scene_gt_bev
    from stages.synth.generate import world_from_pose

    sensor, raster = world
    same = []
    for k in np.linspace(0, len(episode.route.xy) - 1, 4).astype(int):
        pose = world_from_pose(episode.route.xy[k : k + 1], episode.route.heading_rad[k : k + 1])[0]
        wfe = ego_from_sensor(pose @ sensor.pose_from_velo)
        same.append(np.mean(raster.gt_bev(wfe, TINY_GEOM) == scene_gt_bev(sensor.town.scene, wfe, TINY_GEOM)))
    assert min(same) > 0.98, same


def test_the_box_check_sees_the_road_and_what_is_on_it(world, episode) -> None:
    _, raster = world
    on_route = np.c_[episode.route.xy, episode.route.heading_rad]
    check = raster.check_boxes(on_route)
    assert np.all(check.depth_m <= 0.3) and not np.any(check.obstacle)
    # Across the heading, 12 m to the side, the box is off the road or in something.
    side = on_route.copy()
    side[:, 0] += 12.0 * np.sin(side[:, 2])
    side[:, 1] -= 12.0 * np.cos(side[:, 2])
    moved = raster.check_boxes(side)
    assert np.mean((moved.depth_m > 0.3) | (moved.obstacle > 0)) > 0.8


def test_the_navigator_aims_beyond_the_junction_in_the_instruction_s_direction() -> None:
    from stages.sim.episode import Episode, Instruction
    from stages.sim.navigation import AHEAD_M, EXIT_M, Navigator

    route = Route(np.zeros((2, 2)), np.zeros(2), np.array([0.0, 1.0]))
    for turn, exit_dir in (("left", (0.0, 1.0)), ("right", (0.0, -1.0)), ("straight", (1.0, 0.0))):
        ep = Episode((-20.0, 0.0, 0.0), (500.0, 500.0), (Instruction(turn, (0.0, 0.0), 20.0),), route, 0)
        nav = Navigator(ep)
        np.testing.assert_allclose(nav.target(np.array([-20.0, 0.0]), 0.0), EXIT_M * np.array(exit_dir), atol=1e-9)
        # Far from the junction the car follows its road: straight ahead.
        far = Navigator(ep).target(np.array([-100.0, 0.0]), 0.0)
        np.testing.assert_allclose(far, [-100.0 + AHEAD_M, 0.0])
        # Through the junction and out along the exit: done, and the destination is next.
        nav.target(np.array([-5.0, 0.0]), 0.0)
        out = 10.0 * np.array(exit_dir)
        nav.target(out, math.atan2(exit_dir[1], exit_dir[0]))
        assert nav.next_index == 1 and nav.took_exit == [True]
    # The wrong way out is recorded as such.
    ep = Episode((-20.0, 0.0, 0.0), (-10.0, -30.0), (Instruction("left", (0.0, 0.0), 20.0),), route, 0)
    nav = Navigator(ep)
    nav.target(np.array([-5.0, 0.0]), 0.0)
    nav.target(np.array([0.0, -21.0]), -math.pi / 2)  # it turned right
    assert nav.took_exit == [False]
    # After the last junction: beyond the destination, on the line from the car to it.
    to_dest = np.array([-10.0, -9.0]) / math.hypot(10.0, 9.0)
    np.testing.assert_allclose(nav.target(np.array([0.0, -21.0]), -math.pi / 2), [-10.0, -30.0] + EXIT_M * to_dest)


def test_the_navigator_aims_at_an_exit_once_it_can_be_in_view_and_keeps_its_direction_after() -> None:
    from stages.sim.episode import Episode, Instruction
    from stages.sim.navigation import AHEAD_M, EXIT_IN_VIEW_M, EXIT_M, NEAR_M, Navigator

    route = Route(np.zeros((2, 2)), np.zeros(2), np.array([0.0, 1.0]))
    ep = Episode((-60.0, 0.0, 0.0), (500.0, 500.0), (Instruction("right", (0.0, 0.0), 60.0),), route, 0)
    see = 51.2
    # 60 m off, the junction cannot be in view: straight on along the road, any waypoint.
    nav = Navigator(ep, see_m=see)
    np.testing.assert_allclose(nav.target(np.array([-60.0, 0.0]), 0.0), [-60.0 + AHEAD_M, 0.0])
    assert nav.min_ahead_m is None
    # 48 m off, it can: beyond the junction along the exit, the local goal no more than
    # EXIT_IN_VIEW_M short of the junction (not the cross street behind the car, episode 8).
    nav = Navigator(ep, see_m=see)
    np.testing.assert_allclose(nav.target(np.array([-48.0, 0.0]), 0.0), [0.0, -EXIT_M], atol=1e-9)
    assert nav.min_ahead_m == pytest.approx(48.0 - EXIT_IN_VIEW_M)
    # Within NEAR_M of the junction every waypoint may be the goal (the exit lies beside the car).
    near = -(NEAR_M - 0.5)
    np.testing.assert_allclose(nav.target(np.array([near, 0.0]), 0.0), [0.0, -EXIT_M], atol=1e-9)
    assert nav.min_ahead_m is None
    # Out along the exit, still turning (heading 23 degrees short of the new street): the
    # target ahead is along the exit, not the car's heading; 20 m on, the heading again.
    nav.target(np.array([-5.0, 0.0]), 0.0)
    mid_turn = -math.pi / 2 + math.radians(23.0)
    np.testing.assert_allclose(nav.target(np.array([1.0, -7.0]), mid_turn), [1.0, -7.0 - AHEAD_M], atol=1e-9)
    assert nav.took_exit == [True]
    far = np.array([0.0, -30.0])
    np.testing.assert_allclose(
        nav.target(far, mid_turn), far + AHEAD_M * np.array([math.cos(mid_turn), math.sin(mid_turn)])
    )


def test_the_sim_keeps_half_a_pixel_more_clearance_from_obstacles_only() -> None:
    from stages.core.geometry import BevGeometry
    from stages.planning.frame import obstacle_clear
    from stages.planning.online import DriveConfig
    from stages.sim.loop import world_planner

    geom = BevGeometry(size_px=64, m_per_px=0.4)
    cfg = DriveConfig(layer="gt")
    sim = world_planner(cfg, geom).planner
    assert sim.obstacle_margin_m == pytest.approx(0.2) and cfg.planner.obstacle_margin_m == 0.0
    assert obstacle_clear((np.zeros((64, 64), np.uint8),), geom, cfg.planner) is None  # the tables: no margin
    # A road (columns 10-53) with a parked car on its left kerb (rows 20-31) and a sidewalk beyond.
    m = np.full((64, 64), L.SIDEWALK, np.uint8)
    m[:, 10:54] = L.ROAD
    m[20:32, 10:15] = L.CAR
    clear = obstacle_clear((m,), geom, sim)
    r_px = (sim.clearance_m + 0.2) / geom.m_per_px  # 3.25 px
    # Beside the car: a disc centre 3 px (1.2 m) from its pixels is out, 4 px (1.6 m) is in.
    assert not clear[25, 14 + 3] and clear[25, 14 + 4]
    assert 3 < r_px < 4
    # Beside the sidewalk (a kerb, not contact) the margin does not apply: the whole row is clear.
    assert clear[5, 10:54].all() and clear[5, 0:10].all()


def test_safe_commitment_counts_the_run_that_holds_at_the_decision() -> None:
    from stages.sim.loop import safe_commitment_m

    d = np.array([40.0, 30.0, 20.0, 15.0, 11.0, 8.0, 5.0])
    assert safe_commitment_m(d, np.array([0, 1, 1, 1, 1, 0, 0], bool)) == 30.0
    assert safe_commitment_m(d, np.array([1, 1, 0, 1, 1, 1, 1], bool)) == 15.0
    # A plan that wavers at the decision step earns nothing, whatever came before.
    assert safe_commitment_m(d, np.array([1, 1, 1, 1, 0, 1, 1], bool)) == 0.0
    assert safe_commitment_m(np.array([40.0, 30.0]), np.array([1, 1], bool)) == 0.0


def _columns(outcomes, collisions, nc, completion, seeds=None):
    from stages.core.codes import OUTCOMES
    from stages.sim.metrics import EpisodeColumns, driving_score
    from stages.sim.scores import nuplan_score

    n = len(outcomes)
    dist = np.full(n, 150.0)
    ds = [driving_score(c, 150.0, x, k) for c, x, k in zip(completion, nc, collisions, strict=True)]
    # Off-road by 0.5 m wherever some distance was non-compliant; the expert reached the end.
    nu = [nuplan_score(collision_label=k, max_offroad_m=0.5 if x > 0 else 0.0, progress_m=150.0 * c,
                       expert_m=150.0, min_ttc_s=np.inf, comfortable=True)
          for c, x, k in zip(completion, nc, collisions, strict=True)]  # fmt: skip
    return EpisodeColumns(np.arange(n) if seeds is None else np.asarray(seeds), np.array([OUTCOMES.index(o) for o in outcomes], np.uint8),
                          np.asarray(completion, float), dist, np.asarray(nc, float), np.full(n, 30.0),
                          np.asarray(collisions, np.uint8), np.asarray(ds), np.zeros(0, np.int64), np.zeros(0),
                          np.zeros(0, bool), np.ones((n, 7)), nuplan_score=np.asarray(nu))  # fmt: skip


def test_a_reckless_row_loses_every_safety_figure_and_the_driving_score() -> None:
    from stages.sim.metrics import paired_difference, summarise

    n = 40
    safe = _columns(["reached"] * n, [0] * n, [0.0] * n, [1.0] * n)
    # A reckless row: it gets there just as often, but every other episode touches a parked car.
    crash = [L.CAR if i % 2 else 0 for i in range(n)]
    reckless = _columns(["collision" if c else "reached" for c in crash], crash, [5.0] * n,
                        [0.5 if c else 1.0 for c in crash])  # fmt: skip
    s, r = summarise(safe), summarise(reckless)
    assert r.figures["collisions_per_km"].value > s.figures["collisions_per_km"].value
    d = paired_difference(safe, reckless)
    for key in ("collisions_per_km", "noncompliant_pct"):
        assert d[key].diff.low > 0, key  # worse, and the interval says so
    for key in ("nuplan_score", "driving_score", "route_completion_pct"):
        assert d[key].diff.high < 0, key
    # A row compared with itself: no difference.
    same = paired_difference(safe, safe)
    assert same["driving_score"].diff.value == 0.0


def test_the_driving_score_penalises_collisions_as_carla_does() -> None:
    from stages.sim.metrics import driving_score

    assert driving_score(1.0, 100.0, 0.0, 0) == 1.0
    assert driving_score(0.5, 100.0, 0.0, L.CAR) == pytest.approx(0.30)
    assert driving_score(0.5, 100.0, 0.0, L.BUILDING) == pytest.approx(0.325)
    assert driving_score(1.0, 100.0, 25.0, 0) == pytest.approx(0.75)


def test_a_sim_file_round_trips(world, episode, tmp_path: Path) -> None:
    from dataclasses import replace

    from stages.core.errors import InputError
    from stages.io.sim import write_sim
    from stages.pipelines.sim import read_sim_columns
    from stages.sim.metrics import episode_columns, sim_record
    from stages.sim.scripted import RouteFollower

    res = _run(world, episode, RouteFollower(episode.route, TINY_GEOM))
    both = [res, replace(res, seed=res.seed + 1)]  # two episodes (a seed twice is refused on reading)
    out = tmp_path / "sim.h5"
    write_sim(out, *sim_record(both), params={"town": 0}, inputs=[], geometry=TINY_GEOM, summary_json="{}",
              row="route", force=False)  # fmt: skip
    row, cols, _ = read_sim_columns(out)
    want = episode_columns(both)
    assert row == "route" and np.array_equal(cols.outcome, want.outcome) and list(cols.seed) == [res.seed, res.seed + 1]
    np.testing.assert_allclose(cols.distance_m, want.distance_m, rtol=1e-6)
    np.testing.assert_allclose(cols.step_first_violation_m, want.step_first_violation_m, rtol=1e-6)
    with pytest.raises(InputError):
        write_sim(
            out, *sim_record([res]), params={}, inputs=[], geometry=TINY_GEOM, summary_json="{}", row="x", force=False
        )


def test_no_collision_in_a_few_episodes_cannot_show_non_inferiority() -> None:
    from stages.sim.metrics import episodes_to_decide, paired_difference, summarise

    # No collision in either row: the bootstrap alone would say [0, 0] for any number of episodes.
    few = _columns(["reached"] * 6, [0] * 6, [0.0] * 6, [1.0] * 6)  # 0.9 km
    many = _columns(["reached"] * 40, [0] * 40, [0.0] * 40, [1.0] * 40)  # 6 km
    assert summarise(few).figures["collisions_per_km"].high == pytest.approx(3.689 / 0.9, rel=1e-3)
    d_few = paired_difference(few, few)["collisions_per_km"]
    d_many = paired_difference(many, many)["collisions_per_km"]
    assert d_few.upper_95 == pytest.approx(2.996 / 0.9, rel=1e-3)  # over a margin of 1 / km: not decided
    assert d_many.upper_95 == pytest.approx(2.996 / 6.0, rel=1e-3)  # under it: non-inferior
    # 3.0 km without a collision decides it: 20 episodes of 150 m.
    assert episodes_to_decide(d_few, margin=1.0) == 20
    assert episodes_to_decide(d_many, margin=1.0) == 20


def test_episodes_to_decide_scales_the_interval_as_one_over_root_n() -> None:
    from stages.drive.metrics import Estimate
    from stages.sim.metrics import PairedFigure, episodes_to_decide

    # +2 with a lower half-width of 4 at 10 episodes: the half-width must fall by 2, so 40.
    assert episodes_to_decide(PairedFigure(Estimate(2.0, -2.0, 6.0, n=10), -1.0, 5.0)) == 40
    assert episodes_to_decide(PairedFigure(Estimate(-1.0, -3.0, 0.5, n=10), -2.5, 0.2)) == 23
    # Already decided: no more than it has; no difference: never.
    assert episodes_to_decide(PairedFigure(Estimate(2.0, 1.0, 3.0, n=10), 1.2, 2.8)) <= 10
    assert np.isinf(episodes_to_decide(PairedFigure(Estimate(0.0, -1.0, 1.0, n=10), -0.8, 0.8)))
    # Non-inferiority: upper bound 0.5 above a difference of 0.2 against a margin of 1 at 10: 4.
    assert episodes_to_decide(PairedFigure(Estimate(0.2, -0.5, 0.9, n=10), -0.3, 0.7), margin=1.0) == 4
    assert np.isinf(episodes_to_decide(PairedFigure(Estimate(1.5, 1.0, 2.0, n=10), 1.1, 1.9), margin=1.0))


def test_the_margin_keeps_off_a_prediction_s_obstacles_only_where_its_mask_does() -> None:
    """A fill's invented car pixel 1.2 m from the ego (inside clearance + margin, outside the
    footprint's own clearance; in the ego's blind disc, which the mask declares road) must not
    block the start. The same pixel seen by the lidar does not either, since the car's box (half
    width 0.95 m) clears it (the start relief, stages.planning.frame.start_relief); seen 0.8 m
    off, inside the box, it does. Off the mask a predicted obstacle keeps the margin, and the
    scan's obstacles keep it wherever they are."""
    from stages.core.geometry import BevGeometry
    from stages.planning.frame import obstacle_clear
    from stages.planning.online import DriveConfig, OnlinePlanner
    from stages.sim.loop import world_planner

    geom = BevGeometry(size_px=64, m_per_px=0.4)
    cx, cy = (int(round(v)) for v in geom.ego_px)
    road = np.full((64, 64), L.SIDEWALK, np.uint8)
    road[:, cx - 10 : cx + 11] = L.ROAD
    with_car = road.copy()
    with_car[cy, cx + 3] = L.CAR  # 3 px = 1.2 m right of the ego
    goal = np.array([cx, 4.0])
    wfe = np.eye(4)

    def fill(scan: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return with_car, (with_car == L.ROAD).astype(np.float32)

    for mode in ("argmax", "risk"):
        pred = OnlinePlanner(world_planner(DriveConfig(layer="pred", mode=mode), geom), geom, fill)
        assert pred.step(road, road, goal, wfe).plan.status != "start_blocked", mode
    seen = OnlinePlanner(world_planner(DriveConfig(layer="lidar"), geom), geom)
    assert seen.step(with_car, with_car, goal, wfe).plan.status == "ok"
    touching = road.copy()
    touching[cy, cx + 2] = L.CAR  # 0.8 m: the pixel reaches 0.6 m, inside the box
    seen.reset()
    assert seen.step(touching, touching, goal, wfe).plan.status == "start_blocked"
    sim = world_planner(DriveConfig(layer="pred"), geom).planner
    beside = (cy, cx + 4)  # 1.6 m from the car pixel: clear of the footprint's own 1.1 m, not of 1.3 m
    mask = np.zeros((64, 64), bool)
    assert not obstacle_clear((road, with_car), geom, sim, drivable=mask)[beside]
    mask[cy - 2 : cy + 3, cx + 1 : cx + 6] = True
    assert obstacle_clear((road, with_car), geom, sim, drivable=mask)[beside]
    assert not obstacle_clear((with_car, road), geom, sim, drivable=mask)[beside]  # the scan's: always
    assert OnlinePlanner(world_planner(DriveConfig(layer="lidar"), geom), geom).step(road, road, goal, wfe).plan.success


def test_a_worker_block_runs_blas_torch_and_numba_on_one_thread_and_restores_them() -> None:
    """The closed loop's main process drives its share on one thread of each library, BLAS
    included (numpy's OpenBLAS is loaded before the block, so only a runtime call changes it);
    alone, on one BLAS thread beside torch's and numba's."""
    import numba
    import numpy as np
    import torch
    from threadpoolctl import threadpool_info, threadpool_limits

    from stages.pipelines.sim import _threads

    def blas() -> set[int]:
        return {i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"}

    np.ones((4, 4)) @ np.ones((4, 4))  # BLAS loaded
    with threadpool_limits(limits=2, user_api="blas"):
        before = blas(), torch.get_num_threads(), numba.get_num_threads()
        with _threads(1):
            assert blas() == {1} and torch.get_num_threads() == 1 and numba.get_num_threads() == 1
        assert (blas(), torch.get_num_threads(), numba.get_num_threads()) == before
        with _threads(None):  # one process on every core: torch and numba keep theirs
            assert (blas(), torch.get_num_threads(), numba.get_num_threads()) == ({1}, *before[1:])
        assert (blas(), torch.get_num_threads(), numba.get_num_threads()) == before
