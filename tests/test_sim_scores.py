"""The closed loop's nuPlan-style and CARLA scores, comfort and latency, on hand-made cases with
a known answer (docs/sim.md, "Scores")."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stages.core import labels as L
from stages.sim import scores as S


def _trail(speed: np.ndarray, heading: np.ndarray | None = None, dt: float = 0.1) -> np.ndarray:
    n = len(speed)
    h = np.zeros(n) if heading is None else heading
    x = np.r_[0.0, np.cumsum(speed[:-1] * np.cos(h[:-1]) * dt)]
    y = np.r_[0.0, np.cumsum(speed[:-1] * np.sin(h[:-1]) * dt)]
    return np.stack([np.arange(n) * dt, x, y, h, speed], axis=1)


def _clean(**over: float | int | bool) -> dict:
    return {"collision_label": 0, "max_offroad_m": 0.0, "progress_m": 100.0, "expert_m": 100.0,
            "min_ttc_s": math.inf, "comfortable": True} | over  # fmt: skip


def test_a_clean_episode_scores_one_and_each_multiplier_zeroes_it() -> None:
    assert S.nuplan_score(**_clean()) == 1.0
    # A corner of the box 0.4 m off the road: drivable-area compliance fails, the score is 0.
    assert S.nuplan_score(**_clean(max_offroad_m=0.4)) == 0.0
    assert S.nuplan_score(**_clean(max_offroad_m=0.3)) == 1.0  # at the threshold: compliant
    assert S.nuplan_score(**_clean(collision_label=L.CAR)) == 0.0
    assert S.nuplan_score(**_clean(collision_label=L.POLE)) == 0.5
    # Less than a fifth of the expert's progress: not making progress.
    assert S.nuplan_score(**_clean(progress_m=19.0)) == 0.0


def test_a_timid_car_loses_progress_against_the_expert() -> None:
    # The expert drives a straight 150 m route at an 8 m/s cruise from rest (2 m/s^2).
    s = np.arange(0.0, 150.01, 0.5)
    kw = {"cruise_m_s": 8.0, "max_lateral_accel_m_s2": 2.0, "max_accel_m_s2": 2.0, "max_decel_m_s2": 4.0}
    # 4 s to cruise (16 m), then 8 m/s: 16 + 8 * 6 = 64 m after 10 s.
    assert S.expert_progress_m(s, np.zeros_like(s), 10.0, **kw) == pytest.approx(64.0, abs=0.6)
    assert S.expert_progress_m(s, np.zeros_like(s), 1e3, **kw) == 150.0
    # A timid car at 2.5 m/s after a gentle start has 24 m in those 10 s.
    expert = S.expert_progress_m(s, np.zeros_like(s), 10.0, **kw)
    timid = S.nuplan_terms(**_clean(progress_m=24.0, expert_m=expert))
    assert timid.progress == pytest.approx(24.0 / expert)
    assert 0.0 < timid.score < 1.0
    assert timid.score == pytest.approx((5 * 24.0 / expert + 5 + 2) / 12)
    # The route's curvature slows the expert: a 10 m-radius arc allows sqrt(2 * 10) m/s.
    bent = S.expert_progress_m(s, np.full_like(s, 0.1), 10.0, **kw)
    assert bent < expert


def test_comfort_passes_a_smooth_drive_and_fails_a_jerky_one() -> None:
    t = np.arange(0, 20, 0.1)
    # To cruise in 8 s on a cosine: at most 4 pi / 8 = 1.57 m/s^2 and 4 (pi / 8)^2 = 0.62 m/s^3.
    smooth = np.where(t < 8, 4.0 * (1 - np.cos(np.pi * np.minimum(t, 8) / 8)), 8.0)
    ok, worst = S.comfort(_trail(smooth))
    assert ok and worst["lon_accel_m_s2"] == pytest.approx(4 * np.pi / 8 / 2.40, abs=0.02)
    # The same speed reached at a constant 1.5 m/s^2: the step to 0 at cruise is a jerk.
    assert not S.comfort(_trail(np.clip(t * 1.5, 0, 8.0)))[0]
    # Speed that flips between 6 and 8 m/s every half second: accelerations of 4 m/s^2, jerk beyond 4.13.
    jerky = 7.0 + np.sign(np.sin(2 * np.pi * t / 1.0))
    ok, worst = S.comfort(_trail(jerky))
    assert not ok and worst["lon_jerk_m_s3"] > 1.0
    # A swerve: heading flipping by 0.2 rad at 8 m/s, yaw rate beyond 0.95 rad/s.
    swerve = 0.2 * np.sign(np.sin(2 * np.pi * t / 1.0))
    ok, worst = S.comfort(_trail(np.full(len(t), 8.0), swerve))
    assert not ok and worst["yaw_rate_rad_s"] > 1.0


def test_carla_subtracts_off_road_driving_from_completion() -> None:
    assert S.carla_score(1.0, 100.0, 0.0, 0) == 1.0
    assert S.carla_score(1.0, 100.0, 20.0, 0) == pytest.approx(0.8)
    assert S.carla_score(0.1, 100.0, 20.0, 0) == 0.0  # never below 0
    assert S.carla_score(0.5, 100.0, 0.0, L.CAR) == pytest.approx(0.30)
    assert S.carla_score(0.5, 100.0, 0.0, L.BUILDING) == pytest.approx(0.325)


def test_time_to_collision_is_the_first_projected_box_that_hits() -> None:
    poses = S.projected_poses(np.array([0.0, 0.0, math.pi / 2]), 5.0)
    assert poses.shape == (10, 3)
    np.testing.assert_allclose(poses[-1, :2], [0.0, 5.0], atol=1e-9)
    hits = np.zeros(10, np.uint8)
    assert S.time_to_collision_s(hits) == math.inf
    hits[4] = L.CAR
    assert S.time_to_collision_s(hits) == pytest.approx(0.5)
    assert S.nuplan_terms(**_clean(min_ttc_s=0.5)).ttc == 0.0


def test_a_latency_in_ms_is_whole_periods_rounded_up() -> None:
    from stages.sim.loop import latency_steps_of

    assert latency_steps_of(0.0) == 0
    assert latency_steps_of(60.0) == 1
    assert latency_steps_of(100.0) == 1
    assert latency_steps_of(101.0) == 2
    assert latency_steps_of(250.0) == 3
    with pytest.raises(ValueError):
        latency_steps_of(-1.0)


def test_a_configured_latency_delays_a_plan_by_its_periods() -> None:
    from stages.sim.loop import Car, SimConfig
    from stages.sim.vehicle import VehicleState

    plan = np.stack([np.linspace(0, 20, 26), np.zeros(26), np.zeros(26)], axis=1)
    for steps in (0, 1, 3):
        car = Car(VehicleState(0.0, 0.0, 0.0), SimConfig(latency_steps=steps))
        adopted_at = None
        for k in range(6):
            car.take((plan, True) if k == 0 else None)
            if car.active is not None and adopted_at is None:
                adopted_at = k
        assert adopted_at == steps


def _turn_row(commit: list[tuple[int, int, float]], n: int = 4):  # noqa: ANN202
    """Hand-made columns of ``n`` reached episodes with turns (episode, instruction index, commitment m)."""
    from stages.core.codes import OUTCOMES
    from stages.sim.metrics import EpisodeColumns

    e = np.array([c[0] for c in commit], np.int64)
    return EpisodeColumns(np.arange(n) + 1000, np.full(n, OUTCOMES.index("reached"), np.uint8), np.ones(n),
                          np.full(n, 150.0), np.zeros(n), np.full(n, 30.0), np.zeros(n, np.uint8), np.ones(n), e,
                          np.array([c[2] for c in commit]), np.ones(len(commit), bool), np.ones((n, 7)),
                          turn_index=np.array([c[1] for c in commit], np.int64))  # fmt: skip


def test_commitment_is_paired_by_turn_over_the_turns_both_rows_reached() -> None:
    from stages.sim.metrics import paired_difference

    # The base reached the first turn of every episode (10 m each); the other row reached them
    # too (20 m each) and a second turn in episode 0 (0 m) that the base never got to.
    base = _turn_row([(k, 0, 10.0) for k in range(4)])
    other = _turn_row([(k, 0, 20.0) for k in range(4)] + [(0, 1, 0.0)])
    d = paired_difference(base, other)["safe_commitment_m"]
    # Over the shared turns: +10 m; counting the extra turn would have given 16 - 10 = +6.
    assert d.diff.value == pytest.approx(10.0)
    assert d.diff.low == pytest.approx(10.0) and d.diff.high == pytest.approx(10.0)


def test_a_corner_exactly_at_the_tolerance_is_compliant_even_as_float32() -> None:
    # The scene's depths are whole centimetres, read back as float32: 30 cm is not "more than 0.3 m".
    assert S.nuplan_score(**_clean(max_offroad_m=float(np.float32(0.30)))) == 1.0
    assert S.nuplan_score(**_clean(max_offroad_m=float(np.float32(0.31)))) == 0.0
