"""The closed loop judged as nuPlan and CARLA judge theirs: per-episode scores from what the car
did (its trail), what it met (the box against the scene) and what the expert would have done.

Everything here is a plain function of arrays; the formulas and their sources are in
docs/sim.md ("Scores").

**Comfort** (:func:`comfort`, nuPlan's ``ego_is_comfortable``). From the trail at 10 Hz
(``t, x, y, heading, speed``), each signal differentiated with a Savitzky-Golay filter
(:data:`SAVGOL_WINDOW` samples, quadratic; nuPlan's ``approximate_derivatives`` does the same):
longitudinal acceleration ``dv/dt``, longitudinal jerk, yaw rate ``dtheta/dt`` (heading
unwrapped), yaw acceleration, lateral acceleration ``v * dtheta/dt``, and the jerk magnitude
``|d a/dt|`` of the world-frame acceleration vector. An episode passes when every filtered
sample lies within nuPlan's bounds (:data:`COMFORT_BOUNDS`).

**Expert progress** (:func:`expert_progress_m`). The expert is the route follower: it drives
the route itself with the car's speed profile (cruise, the lateral-acceleration limit on the
route's curvature, the acceleration limit from standstill). Its progress at time ``t`` is what
the car is compared with: nuPlan's ``ego_progress_along_expert_route``.

**nuPlan-style score** (:func:`nuplan_score`)::

    score = no_at_fault_collision * drivable_area_compliance * making_progress
            * (5 * progress + 5 * ttc + 2 * comfortable) / 12

* ``no_at_fault_collision``: 1; 0 on a collision with a vehicle (a parked car or truck); 0.5 on
  one with anything else static (the world is static, so every collision is the ego's fault);
* ``drivable_area_compliance``: 0 when a corner of the box was ever more than 0.3 m outside the
  road (nuPlan's ``max_violation_threshold``), else 1;
* ``making_progress``: 0 when ``progress < 0.2`` (nuPlan's threshold), else 1;
* ``progress``: ``min(1, ego's mean route progress / expert's)``, each the mean over the
  episode's time of how far along the route it was (:func:`mean_progress_m`), 1 when the expert's
  mean is under :data:`MIN_EXPERT_PROGRESS_M`. nuPlan compares the progress at the end of a
  fixed 15 s scenario; an episode here ends when the car arrives, when the expert has long
  arrived too, so the final progress would rank a car that crawled to the destination with
  one that drove there: the mean over time keeps the time it took;
* ``ttc``: 1 when the time to collision stayed at or above 0.95 s at every step (the box carried
  forward at its speed and heading, every 0.1 s up to 1 s), else 0;
* ``comfortable``: :func:`comfort`'s pass.

nuPlan's speed-limit compliance (weight 4) and driving-direction compliance (a multiplier) are
left out: the town has no posted limits (the car's profile never exceeds its cruise, so the
term could only tie 1) and no lanes with a direction.

**CARLA driving score** (:func:`carla_score`)::

    driving_score = max(0, route_completion - off_road_m / route_length_m) * penalty

with ``penalty`` 0.60 for a collision with a vehicle and 0.65 with anything static (CARLA
leaderboard 1.0's coefficients), and the route ended by a deviation over 30 m, a blocked agent
(``stuck``) or a timeout (the loop's outcomes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.signal import savgol_filter

from stages.core import labels as L

#: nuPlan's comfort bounds (``ego_is_comfortable``): key -> (lower, upper), SI units.
COMFORT_BOUNDS: dict[str, tuple[float, float]] = {
    "lon_accel_m_s2": (-4.05, 2.40),
    "lat_accel_m_s2": (-4.89, 4.89),
    "yaw_rate_rad_s": (-0.95, 0.95),
    "yaw_accel_rad_s2": (-1.93, 1.93),
    "lon_jerk_m_s3": (-4.13, 4.13),
    "jerk_mag_m_s3": (0.0, 8.37),
}
#: Savitzky-Golay window (samples at 10 Hz) and order of the comfort derivatives.
SAVGOL_WINDOW = 5
SAVGOL_ORDER = 2
#: nuPlan's weights of the weighted terms that apply here, and its thresholds.
WEIGHTS = {"progress": 5.0, "ttc": 5.0, "comfortable": 2.0}
PROGRESS_MULTIPLIER_MIN = 0.2
MIN_EXPERT_PROGRESS_M = 5.0
TTC_THRESHOLD_S = 0.95
TTC_HORIZON_S = 1.0
TTC_STEP_S = 0.1
DRIVABLE_TOLERANCE_M = 0.3
#: Depths past the road are known to the centimetre (the scene's raster stores cm) and travel as
#: float32: a corner exactly 30 cm out is compliant, where float32(0.3) > 0.3 had zeroed 14 of the
#: GT oracle's 40 scores at 6aa0842.
DEPTH_RESOLUTION_M = 0.01
#: CARLA's collision penalties (leaderboard 1.0): a vehicle, anything static.
PENALTY_VEHICLE = 0.60
PENALTY_STATIC = 0.65
VEHICLE_IDS = (L.CAR, L.TRUCK)
#: nuPlan's at-fault collision multipliers: a vehicle, anything static.
NUPLAN_COLLISION_VEHICLE = 0.0
NUPLAN_COLLISION_STATIC = 0.5


def _derivative(y: np.ndarray, dt_s: float, order: int = 1) -> np.ndarray:
    n = len(y)
    if n < 3:
        return np.zeros(n)
    window = min(SAVGOL_WINDOW, n if n % 2 else n - 1)
    return savgol_filter(y, window, min(SAVGOL_ORDER, window - 1), deriv=order, delta=dt_s, mode="interp")


def comfort_signals(trail: np.ndarray) -> dict[str, np.ndarray]:
    """The filtered signals of :data:`COMFORT_BOUNDS` (each (T,)) of a trail (T, 5)
    ``t_s, x_m, y_m, heading_rad, speed_m_s`` sampled at a fixed period."""
    t = np.asarray(trail, np.float64)
    if len(t) < 3:
        return {k: np.zeros(len(t)) for k in COMFORT_BOUNDS}
    dt = float(np.median(np.diff(t[:, 0])))
    v, heading = t[:, 4], np.unwrap(t[:, 3])
    yaw_rate = _derivative(heading, dt)
    vx, vy = v * np.cos(heading), v * np.sin(heading)
    ax, ay = _derivative(vx, dt), _derivative(vy, dt)
    return {
        "lon_accel_m_s2": _derivative(v, dt),
        "lat_accel_m_s2": v * yaw_rate,
        "yaw_rate_rad_s": yaw_rate,
        "yaw_accel_rad_s2": _derivative(heading, dt, 2),
        "lon_jerk_m_s3": _derivative(v, dt, 2),
        "jerk_mag_m_s3": np.hypot(_derivative(ax, dt), _derivative(ay, dt)),
    }


def comfort(trail: np.ndarray) -> tuple[bool, dict[str, float]]:
    """(whether every filtered signal stayed within :data:`COMFORT_BOUNDS`, each signal's worst
    excursion as a share of its bound: 1.0 is at the bound)."""
    worst = {}
    ok = True
    for key, sig in comfort_signals(trail).items():
        lo, hi = COMFORT_BOUNDS[key]
        share = 0.0
        if len(sig):
            share = max(float(np.max(sig)) / hi, float(np.min(sig)) / lo if lo < 0 else 0.0)
        worst[key] = share
        ok &= share <= 1.0
    return bool(ok), worst


def expert_progress_m(
    route_s_m: np.ndarray, route_curvature_per_m: np.ndarray, t_s: float | np.ndarray, *, cruise_m_s: float,
    max_lateral_accel_m_s2: float, max_accel_m_s2: float, max_decel_m_s2: float,
) -> float | np.ndarray:  # fmt: skip
    """How far along the route (m) the expert is ``t_s`` (a time or an array of them) after
    starting from rest: the route driven at ``min(cruise, sqrt(a_lat / |kappa|))``, limited
    backwards by the braking deceleration and forwards by the acceleration (module docstring)."""
    s = np.asarray(route_s_m, np.float64)
    with np.errstate(divide="ignore"):
        v = np.minimum(cruise_m_s, np.sqrt(max_lateral_accel_m_s2 / np.abs(np.asarray(route_curvature_per_m))))
    ds = np.diff(s)
    for i in range(len(s) - 2, -1, -1):
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2.0 * max_decel_m_s2 * ds[i]))
    v[0] = 0.0
    for i in range(1, len(s)):
        v[i] = min(v[i], math.sqrt(v[i - 1] ** 2 + 2.0 * max_accel_m_s2 * ds[i - 1]))
    # Time per segment at the mean of its end speeds; a segment whose both ends are 0 never ends.
    with np.errstate(divide="ignore"):
        dt = np.where(v[1:] + v[:-1] > 0, 2.0 * ds / (v[1:] + v[:-1]), np.inf)
    clock = np.r_[0.0, np.cumsum(dt)]
    finite = np.isfinite(clock)
    out = np.interp(t_s, clock[finite], s[finite])
    return float(out) if np.ndim(out) == 0 else out


def mean_progress_m(t_s: np.ndarray, progress_m: np.ndarray) -> float:
    """The mean over time (m) of a route progress sampled at times ``t_s`` (trapezoids); the
    progress itself at a single sample."""
    t, p = np.asarray(t_s, np.float64), np.asarray(progress_m, np.float64)
    if len(t) < 2 or t[-1] <= t[0]:
        return float(p[-1]) if len(p) else 0.0
    return float(np.sum(0.5 * (p[1:] + p[:-1]) * np.diff(t)) / (t[-1] - t[0]))


@dataclass(frozen=True)
class NuplanTerms:
    """One episode's terms of the nuPlan-style score (module docstring) and the score, 0..1."""

    collision: float
    drivable: float
    making_progress: float
    progress: float
    ttc: float
    comfortable: float

    @property
    def score(self) -> float:
        weighted = (WEIGHTS["progress"] * self.progress + WEIGHTS["ttc"] * self.ttc
                    + WEIGHTS["comfortable"] * self.comfortable) / sum(WEIGHTS.values())  # fmt: skip
        return float(self.collision * self.drivable * self.making_progress * weighted)


def nuplan_terms(*, collision_label: int, max_offroad_m: float, progress_m: float, expert_m: float,
                 min_ttc_s: float, comfortable: bool) -> NuplanTerms:  # fmt: skip
    """The terms of one episode from what the loop recorded (module docstring)."""
    collision = 1.0
    if collision_label:
        collision = NUPLAN_COLLISION_VEHICLE if collision_label in VEHICLE_IDS else NUPLAN_COLLISION_STATIC
    progress = 1.0 if expert_m < MIN_EXPERT_PROGRESS_M else min(1.0, max(progress_m, 0.0) / expert_m)
    return NuplanTerms(
        collision=collision,
        drivable=0.0 if max_offroad_m > DRIVABLE_TOLERANCE_M + DEPTH_RESOLUTION_M / 2 else 1.0,
        making_progress=1.0 if progress >= PROGRESS_MULTIPLIER_MIN else 0.0,
        progress=progress,
        ttc=1.0 if min_ttc_s >= TTC_THRESHOLD_S else 0.0,
        comfortable=1.0 if comfortable else 0.0,
    )


def nuplan_score(**kwargs: float | int | bool) -> float:
    """The nuPlan-style score of one episode, 0..1 (:func:`nuplan_terms`' keywords)."""
    return nuplan_terms(**kwargs).score  # type: ignore[arg-type]


def collision_penalty(collision_label: int) -> float:
    """CARLA's penalty factor for an episode's collision (1: none)."""
    if not collision_label:
        return 1.0
    return PENALTY_VEHICLE if collision_label in VEHICLE_IDS else PENALTY_STATIC


def carla_score(completion: float, route_length_m: float, offroad_m: float, collision_label: int) -> float:
    """CARLA's driving score of one episode, 0..1 (module docstring)."""
    off = offroad_m / route_length_m if route_length_m > 0 else 0.0
    return float(max(0.0, completion - off) * collision_penalty(collision_label))


def time_to_collision_s(obstacle_hit: np.ndarray) -> float:
    """The first of the carried-forward boxes (K,) that meets an obstacle, as a time (s):
    box ``k`` is ``(k + 1) * TTC_STEP_S`` ahead; inf when none does."""
    hit = np.flatnonzero(np.asarray(obstacle_hit) > 0)
    return float((hit[0] + 1) * TTC_STEP_S) if len(hit) else math.inf


def projected_poses(pose: np.ndarray, speed_m_s: float) -> np.ndarray:
    """(K, 3) the box pose carried forward at its speed and heading every :data:`TTC_STEP_S`
    up to :data:`TTC_HORIZON_S` (nuPlan's constant-velocity projection)."""
    k = np.arange(1, int(round(TTC_HORIZON_S / TTC_STEP_S)) + 1) * TTC_STEP_S
    x, y, th = (float(v) for v in pose[:3])
    d = speed_m_s * k
    return np.stack([x + d * math.cos(th), y + d * math.sin(th), np.full(len(k), th)], axis=1)
