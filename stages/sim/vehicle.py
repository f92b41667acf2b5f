"""The car that a closed loop moves: a kinematic bicycle, a pure-pursuit steering controller and a
speed profile along a plan.

Nothing here knows about maps or files. A plan is an (K, 2) array of positions in metres, in the
frame the state is in. One step of :func:`bicycle_step` integrates the rear-axle kinematic
bicycle over ``dt_s``::

    x' = v cos(theta)      y' = v sin(theta)      theta' = v tan(delta) / L      v' = a

with the steering angle ``delta`` moved towards its command at no more than
``max_steer_rate_rad_s`` and held within ``max_steer_rad``, and the acceleration ``a`` held
within ``[-max_decel_m_s2, max_accel_m_s2]``. The speed never goes below 0, because the car does
not reverse.

Pure pursuit (:func:`pure_pursuit_steer`) aims the rear axle at the point of the plan one
lookahead distance ``l_d = max(min_lookahead_m, lookahead_s * v)`` ahead of the plan's point
nearest the car, and steers onto the arc that reaches it: ``delta = atan(2 L sin(alpha) / l_d)``,
where ``alpha`` is the target's bearing from the heading.

The speed profile (:func:`speed_profile`) is ``min(cruise, sqrt(max_lateral_accel / |kappa|))``
at each point of the plan, where ``kappa`` is the plan's signed curvature averaged over
``curvature_window_m`` of it (:func:`smoothed_curvature`): pure pursuit aims at least
``min_lookahead_m`` ahead (``lookahead_s * cruise_m_s`` at cruise), so the car cuts a kink
shorter than that and turns with the plan's mean curvature over it. Taken point by point, the
4-degree kinks of Hybrid A*'s plans on straight streets (0.09 /m at 0.8 m spacing) and the short
correction arcs that start many a fresh plan slowed the car to 3-5 m/s at each: a median speed
of 3.6 m/s for an 8 m/s cruise in the GT oracle's 40 episodes at d95d817. The profile is limited
backwards by the braking deceleration, so the car stops at the plan's end; the acceleration
limit of :func:`bicycle_step` keeps the start gentle.
The speed command (:func:`speed_command`) is proportional to the error against the profile's
least speed over the next ``speed_preview_s`` of driving.

A plan is feasible for the car (:func:`path_feasible`) when its curvature stays within the
steering limit, ``|kappa| <= tan(max_steer) / L``. The defaults allow a 3.9 m radius, and
Hybrid A*'s plans turn no tighter than 5.5 m (``PlannerConfig.min_turn_radius_m``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np


@dataclass(frozen=True)
class VehicleConfig:
    """The car's limits and the controller's gains (SI units)."""

    wheelbase_m: float = 2.7  # a mid-size estate like KITTI-360's VW Passat
    max_steer_rad: float = 0.6  # 34 deg: a 3.9 m turning radius at the rear axle
    max_steer_rate_rad_s: float = 0.8
    max_accel_m_s2: float = 2.0
    max_decel_m_s2: float = 4.0  # also how the car brakes to a stop when a plan fails
    cruise_m_s: float = 8.0  # 29 km/h, an urban street with parked cars
    max_lateral_accel_m_s2: float = 2.0
    min_lookahead_m: float = 3.0
    lookahead_s: float = 0.8  # lookahead distance per m/s of speed
    speed_gain_per_s: float = 1.5  # acceleration per m/s of speed error
    #: The speed target is the profile's least over this much time ahead (s): a proportional
    #: controller that only looked at the nearest point started braking too late for a corner.
    speed_preview_s: float = 1.0
    #: The speed profile's curvature is the plan's mean over this much of it (m): pure pursuit's
    #: lookahead at cruise (``lookahead_s * cruise_m_s``), over which the car smooths the plan. A
    #: 3 m window (the shortest lookahead) still slowed the car to 4-5 m/s for the 1.6 m correction
    #: arc that starts many a fresh plan.
    curvature_window_m: float = 6.4
    #: How fast the acceleration may change (m/s^3): half nuPlan's comfort bound on the
    #: longitudinal jerk (4.13), which its filter reads off the speed. Without a limit the
    #: proportional controller stepped from 2 m/s^2 to 0 on reaching cruise, a jerk of 20 m/s^3.
    max_jerk_m_s3: float = 2.0
    #: The steering moves no faster than keeps the yaw acceleration ``v tan'(delta) / L`` within
    #: this (rad/s^2): three quarters of nuPlan's comfort bound (1.93). At cruise the steering
    #: rate limit alone allowed 8 / 2.7 x 0.8 = 2.4 rad/s^2, and the GT oracle's correction
    #: steering after a replan failed comfort in 2 of 3 episodes.
    max_yaw_accel_rad_s2: float = 1.45
    #: And the lateral jerk ``v^2 tan'(delta) / L`` within this (m/s^3): nuPlan's jerk magnitude
    #: (8.37) counts it, and with the yaw acceleration alone capped it reached 8-9 m/s^3 at cruise.
    max_lateral_jerk_m_s3: float = 5.0
    #: The jerk of braking for a failed plan (m/s^3): an emergency, beyond comfort.
    emergency_jerk_m_s3: float = 10.0

    @property
    def max_curvature_per_m(self) -> float:
        return math.tan(self.max_steer_rad) / self.wheelbase_m


@dataclass(frozen=True)
class VehicleState:
    """Rear-axle position (m), heading (rad, counter-clockwise from +x), speed (m/s), steering (rad)."""

    x_m: float
    y_m: float
    heading_rad: float
    speed_m_s: float = 0.0
    steer_rad: float = 0.0
    accel_m_s2: float = 0.0  # the acceleration of the last step (the jerk limit's reference)


def bicycle_step(state: VehicleState, steer_cmd_rad: float, accel_cmd_m_s2: float, dt_s: float,
                 cfg: VehicleConfig, jerk_m_s3: float | None = None) -> VehicleState:  # fmt: skip
    """The state ``dt_s`` later under the commands, within the car's limits (module docstring);
    the acceleration moves towards its command at no more than ``jerk_m_s3`` (default
    :attr:`VehicleConfig.max_jerk_m_s3`)."""
    rate = cfg.max_steer_rate_rad_s
    if state.speed_m_s > 0 and cfg.max_yaw_accel_rad_s2 > 0:
        sec2 = 1.0 / math.cos(state.steer_rad) ** 2  # d tan(delta) / d delta
        v = state.speed_m_s
        rate = min(rate, cfg.max_yaw_accel_rad_s2 * cfg.wheelbase_m / (v * sec2),
                   cfg.max_lateral_jerk_m_s3 * cfg.wheelbase_m / (v * v * sec2))  # fmt: skip
    max_change = rate * dt_s
    steer = state.steer_rad + float(np.clip(steer_cmd_rad - state.steer_rad, -max_change, max_change))
    steer = float(np.clip(steer, -cfg.max_steer_rad, cfg.max_steer_rad))
    accel = float(np.clip(accel_cmd_m_s2, -cfg.max_decel_m_s2, cfg.max_accel_m_s2))
    da = (cfg.max_jerk_m_s3 if jerk_m_s3 is None else jerk_m_s3) * dt_s
    accel = state.accel_m_s2 + float(np.clip(accel - state.accel_m_s2, -da, da))
    if state.speed_m_s <= 0.0 and accel < 0.0:
        accel = 0.0  # standing still: no braking to carry into the next start
    v0 = state.speed_m_s
    v1 = max(0.0, v0 + accel * dt_s)
    v = 0.5 * (v0 + v1)  # the mean speed over the step (exact for constant acceleration)
    heading = state.heading_rad + v * math.tan(steer) / cfg.wheelbase_m * dt_s
    mid = 0.5 * (state.heading_rad + heading)
    # A stop ends the braking: the acceleration is what the speed did.
    applied = (v1 - v0) / dt_s if v1 == 0.0 else accel
    return VehicleState(state.x_m + v * math.cos(mid) * dt_s, state.y_m + v * math.sin(mid) * dt_s,
                        heading, v1, steer, applied)  # fmt: skip


def nearest_index(state: VehicleState, path_m: np.ndarray) -> int:
    """Index of the plan's point (K, 2) nearest the rear axle."""
    d = np.hypot(path_m[:, 0] - state.x_m, path_m[:, 1] - state.y_m)
    return int(np.argmin(d))


def pure_pursuit_steer(state: VehicleState, path_m: np.ndarray, cfg: VehicleConfig) -> tuple[float, int]:
    """(steering command in rad, index of the target point) on plan ``path_m`` (K, 2), K >= 1."""
    path_m = np.asarray(path_m, np.float64)
    start = nearest_index(state, path_m)
    lookahead = max(cfg.min_lookahead_m, cfg.lookahead_s * state.speed_m_s)
    d = np.hypot(path_m[start:, 0] - state.x_m, path_m[start:, 1] - state.y_m)
    beyond = np.nonzero(d >= lookahead)[0]
    target = start + int(beyond[0]) if len(beyond) else len(path_m) - 1
    dx, dy = path_m[target, 0] - state.x_m, path_m[target, 1] - state.y_m
    alpha = math.atan2(dy, dx) - state.heading_rad
    alpha = math.atan2(math.sin(alpha), math.cos(alpha))
    dist = max(math.hypot(dx, dy), 1e-6)
    return math.atan2(2.0 * cfg.wheelbase_m * math.sin(alpha), dist), target


def path_curvature(path_m: np.ndarray) -> np.ndarray:
    """(K,) signed curvature (1/m) of a plan from each point's neighbours (0 at the ends)."""
    p = np.asarray(path_m, np.float64)
    k = np.zeros(len(p))
    if len(p) < 3:
        return k
    a, b, c = p[:-2], p[1:-1], p[2:]
    ab, bc, ac = (np.hypot(*(v - u).T) for u, v in ((a, b), (b, c), (a, c)))
    cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    with np.errstate(invalid="ignore", divide="ignore"):
        k[1:-1] = np.where(ab * bc * ac > 0, 2.0 * cross / (ab * bc * ac), 0.0)
    return k


def smoothed_curvature(path_m: np.ndarray, window_m: float) -> np.ndarray:
    """(K,) signed curvature (1/m) of a plan (K, 2), each point's the mean of
    :func:`path_curvature` over the points within ``window_m / 2`` of it along the plan."""
    p = np.asarray(path_m, np.float64)
    k = path_curvature(p)
    if len(p) < 3 or window_m <= 0:
        return k
    s = np.r_[0.0, np.cumsum(np.hypot(*np.diff(p, axis=0).T))]
    lo = np.searchsorted(s, s - window_m / 2, side="left")
    hi = np.searchsorted(s, s + window_m / 2, side="right")
    c = np.r_[0.0, np.cumsum(k)]
    return (c[hi] - c[lo]) / (hi - lo)


def path_feasible(path_m: np.ndarray, cfg: VehicleConfig, tolerance: float = 1.05) -> bool:
    """Whether the plan turns no tighter than the car can (its curvature within ``tolerance`` x
    the steering limit; the tolerance absorbs the noise of curvature from sampled points)."""
    return bool(np.all(np.abs(path_curvature(path_m)) <= tolerance * cfg.max_curvature_per_m))


def speed_profile(path_m: np.ndarray, cfg: VehicleConfig) -> np.ndarray:
    """(K,) target speed (m/s) at each point of the plan (module docstring): 0 at its end, and
    never more than the car can brake from in time for what follows."""
    p = np.asarray(path_m, np.float64)
    v = np.full(len(p), cfg.cruise_m_s)
    if len(p) == 0:
        return v
    with np.errstate(divide="ignore"):
        v = np.minimum(v, np.sqrt(cfg.max_lateral_accel_m_s2 / np.abs(smoothed_curvature(p, cfg.curvature_window_m))))
    s = np.hypot(*np.diff(p, axis=0).T) if len(p) > 1 else np.zeros(0)
    v[-1] = 0.0
    for i in range(len(p) - 2, -1, -1):
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2.0 * cfg.max_decel_m_s2 * s[i]))
    return v


def speed_command(state: VehicleState, path_m: np.ndarray, profile: np.ndarray, cfg: VehicleConfig) -> float:
    """Acceleration command (m/s²): proportional to the error against the profile's least speed
    from the car's nearest point to ``speed_preview_s`` ahead of it at its speed."""
    i = nearest_index(state, path_m)
    s = np.r_[0.0, np.cumsum(np.hypot(*np.diff(path_m[i:], axis=0).T))] if len(path_m) - i > 1 else np.zeros(1)
    j = i + int(np.searchsorted(s, state.speed_m_s * cfg.speed_preview_s, side="right"))
    target = float(np.min(profile[i : max(j, i + 1)]))
    return cfg.speed_gain_per_s * (target - state.speed_m_s)


def follow(state: VehicleState, path_m: np.ndarray, dt_s: float, cfg: VehicleConfig,
           profile: np.ndarray | None = None) -> VehicleState:  # fmt: skip
    """One control step along plan ``path_m``: pure pursuit steers, the speed profile (``profile``,
    computed when not given) sets the acceleration (:func:`speed_command`, within the limits)."""
    steer, _ = pure_pursuit_steer(state, path_m, cfg)
    profile = speed_profile(path_m, cfg) if profile is None else profile
    return bicycle_step(state, steer, speed_command(state, path_m, profile, cfg), dt_s, cfg)


def brake(state: VehicleState, dt_s: float, cfg: VehicleConfig) -> VehicleState:
    """One step of braking at the car's full deceleration, steering held (a failed plan)."""
    return bicycle_step(state, state.steer_rad, -cfg.max_decel_m_s2, dt_s, replace(cfg, max_steer_rate_rad_s=0.0),
                        cfg.emergency_jerk_m_s3)  # fmt: skip


def stitch_path(path_m: np.ndarray, xy_m: np.ndarray) -> np.ndarray:
    """(K', 2) a plan (K, 2) joined onto the car at ``xy_m`` (2,): the plan from its point
    nearest the car on, with the car's position first. A plan made from a scan a period ago
    starts where the car was then; followed from its start, the car would first steer back."""
    p = np.asarray(path_m, np.float64)
    if len(p) == 0:
        return p
    i = int(np.argmin(np.hypot(p[:, 0] - xy_m[0], p[:, 1] - xy_m[1])))
    rest = p[i + 1 :] if np.hypot(*(p[i] - xy_m)) < 1e-6 else p[i:]
    return np.vstack([np.asarray(xy_m, np.float64)[None, :2], rest])


def smooth_path(path_m: np.ndarray, *, max_shift_m: float = 0.15, weight: float = 0.3,
                iterations: int = 60) -> np.ndarray:  # fmt: skip
    """(K, 2) a plan smoothed as a path: each inner point moved towards the mean of its
    neighbours (``weight`` per iteration), never more than ``max_shift_m`` from where it was, the
    ends fixed. Hybrid A*'s plans are chains of 1.6 m arcs of five curvatures, with a 4-degree
    kink at each change; the smoothed path has the same course and a curvature the car's
    steering can follow. The shift stays within what the planner's footprint keeps spare (its
    discs' 1.10 m clearance covers a 0.95 m half width: 0.15 m), so the smoothed path is as safe
    on the planner's map as the plan was."""
    p = np.asarray(path_m, np.float64).copy()
    if len(p) < 3:
        return p
    orig = p.copy()
    for _ in range(iterations):
        mid = 0.5 * (p[:-2] + p[2:])
        p[1:-1] += weight * (mid - p[1:-1])
        shift = p[1:-1] - orig[1:-1]
        n = np.hypot(shift[:, 0], shift[:, 1])
        over = n > max_shift_m
        p[1:-1][over] = orig[1:-1][over] + shift[over] * (max_shift_m / n[over])[:, None]
    return p
