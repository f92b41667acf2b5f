"""The closed loop's car (stages.sim.vehicle): the bicycle's kinematics, pure pursuit on known
paths, the speed profile and the steering limit, each against an answer known by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stages.sim.vehicle import (
    VehicleConfig,
    VehicleState,
    bicycle_step,
    brake,
    follow,
    nearest_index,
    path_curvature,
    path_feasible,
    smoothed_curvature,
    speed_profile,
)

CFG = VehicleConfig()
DT = 0.1


def _circle(radius_m: float, n: int = 400, turns: float = 0.75) -> np.ndarray:
    """A counter-clockwise arc from (0, 0), heading +x, centre (0, radius)."""
    t = np.linspace(0.0, 2 * math.pi * turns, n)
    return np.c_[radius_m * np.sin(t), radius_m * (1 - np.cos(t))]


def test_a_held_steering_angle_drives_the_circle_of_its_radius():
    steer = 0.3
    radius = CFG.wheelbase_m / math.tan(steer)
    s = VehicleState(0.0, 0.0, 0.0, speed_m_s=5.0, steer_rad=steer)
    for _ in range(200):
        s = bicycle_step(s, steer, 0.0, 0.01, CFG)
    assert math.hypot(s.x_m, s.y_m - radius) == pytest.approx(radius, rel=1e-3)
    assert s.speed_m_s == 5.0


def test_the_steering_angle_and_its_rate_are_limited():
    s = bicycle_step(VehicleState(0.0, 0.0, 0.0, 1.0), 2.0, 0.0, DT, CFG)
    assert s.steer_rad == pytest.approx(CFG.max_steer_rate_rad_s * DT)
    for _ in range(50):
        s = bicycle_step(s, 2.0, 0.0, DT, CFG)
    assert s.steer_rad == pytest.approx(CFG.max_steer_rad)


def test_braking_stops_the_car_in_v_squared_over_twice_the_deceleration():
    s = VehicleState(0.0, 0.0, 0.0, speed_m_s=8.0)
    for _ in range(300):  # 3 s; it needs 2.4
        s = brake(s, 0.01, CFG)
    assert s.speed_m_s == 0.0
    # The braking ramps up at the emergency jerk j over tau = a / j, then holds a.
    a, j, v = CFG.max_decel_m_s2, CFG.emergency_jerk_m_s3, 8.0
    tau = a / j
    ramp = v * tau - j * tau**3 / 6
    assert s.x_m == pytest.approx(ramp + (v - j * tau**2 / 2) ** 2 / (2 * a), rel=1e-2)
    assert s.y_m == pytest.approx(0.0)
    # Without the ramp (an infinite jerk): v^2 / 2a.
    s = VehicleState(0.0, 0.0, 0.0, speed_m_s=8.0)
    for _ in range(300):
        s = bicycle_step(s, 0.0, -a, 0.01, CFG, jerk_m_s3=1e9)
    assert s.x_m == pytest.approx(v**2 / (2 * a), rel=1e-2)


def test_the_acceleration_changes_no_faster_than_the_jerk_limit():
    s = VehicleState(0.0, 0.0, 0.0, speed_m_s=0.0)
    accel = []
    for _ in range(400):
        s = bicycle_step(s, 0.0, CFG.speed_gain_per_s * (CFG.cruise_m_s - s.speed_m_s), 0.01, CFG)
        accel.append(s.accel_m_s2)
    jerk = np.diff(np.r_[0.0, accel]) / 0.01
    assert np.max(np.abs(jerk)) <= CFG.max_jerk_m_s3 + 1e-9
    assert max(accel) <= CFG.max_accel_m_s2


def test_pure_pursuit_follows_a_straight_road_and_reaches_cruise_speed():
    path = np.c_[np.linspace(0, 200, 401), np.full(401, 1.0)]  # 1 m to the left of the car
    s = VehicleState(0.0, 0.0, 0.0)
    for _ in range(150):
        s = follow(s, path, DT, CFG)
    assert abs(s.y_m - 1.0) < 0.05 and abs(s.heading_rad) < 0.01
    assert s.speed_m_s == pytest.approx(CFG.cruise_m_s, abs=0.05)


def test_pure_pursuit_holds_a_curve_it_can_drive_at_the_curve_s_speed():
    radius = 12.0
    path = _circle(radius)
    s = VehicleState(0.0, 0.0, 0.0, speed_m_s=3.0)
    errors, speeds = [], []
    for _ in range(120):
        s = follow(s, path, DT, CFG)
        errors.append(abs(math.hypot(s.x_m, s.y_m - radius) - radius))
        speeds.append(s.speed_m_s)
    assert max(errors[30:]) < 0.5  # pure pursuit cuts a curve inside by a known small amount
    assert max(speeds) <= math.sqrt(CFG.max_lateral_accel_m_s2 * radius) + 0.1


def test_the_speed_profile_slows_for_curves_and_stops_at_the_end():
    straight = np.c_[np.linspace(0, 50, 101), np.zeros(101)]
    v = speed_profile(straight, CFG)
    assert v[0] == CFG.cruise_m_s and v[-1] == 0.0
    s_to_end = 50.0 - straight[:, 0]
    assert np.all(v <= np.sqrt(2 * CFG.max_decel_m_s2 * s_to_end) + 1e-9)
    curve = speed_profile(_circle(8.0), CFG)
    assert curve[len(curve) // 2] == pytest.approx(math.sqrt(CFG.max_lateral_accel_m_s2 * 8.0), rel=0.02)


def test_a_kink_shorter_than_the_lookahead_does_not_slow_the_car_but_an_arc_does():
    # A straight plan at Hybrid A*'s 0.8 m spacing with one 4-degree kink (0.09 /m point-wise).
    x = np.arange(75) * 0.8
    kinked = np.c_[x, np.where(x > x[38], (x - x[38]) * math.tan(math.radians(4.0)), 0.0)]
    assert np.abs(path_curvature(kinked)).max() > 0.08
    v = speed_profile(kinked, CFG)
    assert np.all(v[: len(v) // 2 + 5] == CFG.cruise_m_s)  # 8 m/s through the kink
    # A 10 m arc of 8 m radius keeps its curvature, and its speed, in the middle.
    arc = _circle(8.0)
    assert smoothed_curvature(arc, CFG.curvature_window_m)[len(arc) // 2] == pytest.approx(1 / 8.0, rel=0.02)
    # The window averages the plan's signed curvature: an S of opposite kinks cancels.
    s_bend = np.c_[x, np.where(np.arange(75) == 38, 0.06, 0.0)]
    assert np.abs(smoothed_curvature(s_bend, CFG.curvature_window_m)).max() < 0.5 * np.abs(path_curvature(s_bend)).max()


def test_a_plan_tighter_than_the_steering_allows_is_not_feasible():
    assert abs(path_curvature(_circle(10.0))[200]) == pytest.approx(0.1, rel=0.01)
    tightest = 1.0 / CFG.max_curvature_per_m
    assert path_feasible(_circle(5.5), CFG)  # Hybrid A*'s minimum turning radius
    assert not path_feasible(_circle(0.8 * tightest), CFG)


def test_the_nearest_point_is_the_closest_one():
    path = np.c_[np.arange(10.0), np.zeros(10)]
    assert nearest_index(VehicleState(6.2, 3.0, 0.0), path) == 6


def test_a_plan_is_stitched_onto_the_car_and_smoothed_within_its_spare_clearance():
    from stages.sim.vehicle import path_curvature, smooth_path, stitch_path

    # Hybrid A*'s way: 1.6 m arcs, straight then a 5.5 m turn, then straight (kinks between).
    pts, x, y, th = [], 0.0, 0.0, 0.0
    for k in range(30):
        kappa = 1 / 5.5 if 10 <= k < 14 else 0.0
        for _ in range(2):
            th += kappa * 0.8
            x, y = x + 0.8 * math.cos(th), y + 0.8 * math.sin(th)
            pts.append((x, y))
    plan = np.array(pts)
    smooth = smooth_path(plan)
    assert np.allclose(smooth[[0, -1]], plan[[0, -1]])  # the ends stay
    assert np.max(np.hypot(*(smooth - plan).T)) <= 0.15 + 1e-9  # within the footprint's spare
    # The curvature's jumps (0 -> 1/5.5 in one point) are spread: its steepest change is less.
    assert np.max(np.abs(np.diff(path_curvature(smooth)))) < np.max(np.abs(np.diff(path_curvature(plan))))
    # Stitched: the plan from its point nearest the car on, the car's position first.
    car = np.array([8.3, 0.4])
    joined = stitch_path(plan, car)
    assert np.allclose(joined[0], car) and np.allclose(joined[1], plan[9]) and len(joined) == len(plan) - 8
