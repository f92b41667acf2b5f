"""Closed-loop figures of a drive: commitment, stability, safety, latency (arrays in, dicts out).

* **Commitment distance** of a turn event: how many metres before the turn's entry the plan
  takes the correct turn (:func:`~stages.metrics.registry.takes_the_turn` of the route's turn
  to the goal) in *every* later frame of the event's window up to the entry; 0 when the last
  window frame does not take it. An event's frames are its window's frames in the drive.
* **Stability**: the discrete Frechet distance (m) between consecutive plans in a common
  frame: the previous plan, moved into this frame by the pose change and trimmed to start at
  its node nearest the car, against this plan (both resampled to 1 px). Pairs of successful
  plans of consecutive frames only; median and 95th percentile.
* **Safety**: as ``occplan score`` measures it (:mod:`stages.metrics.safety`): the share of
  successful plans whose 2 m footprint touches a pixel the frame's GT knows is not drivable,
  and the share of path length that does.
* **Latency**: per stage (inpaint, skeleton, plan) and end to end, median, p95 and max (ms),
  and the share of frames over the 100 ms budget of a 10 Hz lidar.

Intervals (95 %) come from the cluster bootstrap of ``occplan score``
(:mod:`stages.metrics.score`): commitment over turn events, safety over turn events and
location chunks.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from stages.metrics.paths import frechet_many, resample_xy
from stages.metrics.score import frame_clusters, percentile_interval, replicate_weights
from stages.render.events import HARD

#: A 10 Hz lidar's frame budget, ms.
BUDGET_MS = 100.0
STAGES = ("inpaint", "skeleton", "plan", "total")


def commitment_distance(s_m: np.ndarray, takes: np.ndarray, entry_s_m: float) -> float:
    """Metres before ``entry_s_m`` from which every later frame takes the turn.

    Parameters
    ----------
    s_m : (K,) float
        Route position of the event's window frames, increasing.
    takes : (K,) bool
        Whether each frame's plan takes the turn (a failed plan does not).
    entry_s_m : float
        Route position of the turn's entry.
    """
    takes = np.asarray(takes, bool)
    if len(takes) == 0 or not takes[-1]:
        return 0.0
    misses = np.nonzero(~takes)[0]
    first = int(misses[-1]) + 1 if len(misses) else 0
    return float(entry_s_m - s_m[first])


def trimmed_to_car(path_px: np.ndarray, car_px: tuple[float, float]) -> np.ndarray:
    """The part of a path from its node nearest the car on."""
    d = np.hypot(path_px[:, 0] - car_px[0], path_px[:, 1] - car_px[1])
    return path_px[int(np.argmin(d)) :]


def stability_m(prev_in_this: list[np.ndarray], this: list[np.ndarray], car_px: tuple[float, float],
                m_per_px: float) -> np.ndarray:  # fmt: skip
    """Frechet distance (m) of each (previous plan in this frame, this plan) pair."""
    if not this:
        return np.zeros(0)
    ps = [resample_xy(trimmed_to_car(p, car_px)) for p in prev_in_this]
    qs = [resample_xy(q) for q in this]
    return frechet_many(ps, qs) * m_per_px


@dataclass
class DriveFrames:
    """Per-frame records of one or more drives, pooled (N frames).

    ``group`` tells drives apart (events and location chunks are per group); ``takes`` is
    1 / 0 where the frame is in a turn window (-1 elsewhere); ``entry_s_m`` maps
    ``(group, turn id)`` to the turn's entry.
    """

    group: np.ndarray
    turn_id: np.ndarray
    route_s_m: np.ndarray
    difficulty: np.ndarray
    ok: np.ndarray
    reused: np.ndarray
    takes: np.ndarray
    unsafe_share: np.ndarray
    stability_m: np.ndarray
    ms: dict[str, np.ndarray]
    entry_s_m: dict[tuple[int, int], float] = field(default_factory=dict)


def summarise(d: DriveFrames, n_boot: int = 2000, seed: int = 0) -> dict[str, object]:
    """Every closed-loop figure of the module docstring, with 95 % intervals where rows are compared."""
    out: dict[str, object] = {"frames": int(len(d.ok))}
    events = sorted({(int(g), int(t)) for g, t in zip(d.group, d.turn_id, strict=True) if t >= 0 and (g, t) in
                     {(int(a), int(b)) for a, b in d.entry_s_m}})  # fmt: skip
    commit = []
    for g, t in events:
        sel = (d.group == g) & (d.turn_id == t) & (d.takes >= 0)
        order = np.argsort(d.route_s_m[sel])
        commit.append(commitment_distance(d.route_s_m[sel][order], d.takes[sel][order] == 1, d.entry_s_m[(g, t)]))
    commit_arr = np.array(commit)
    rng = np.random.default_rng(seed)
    out["turn_events"] = len(events)
    if len(commit_arr):
        reps = commit_arr[rng.integers(0, len(commit_arr), (n_boot, len(commit_arr)))].mean(axis=1)
        lo, hi = percentile_interval(reps)
        out["commitment_m"] = {"value": float(commit_arr.mean()), "low": lo, "high": hi}
        out["committed_pct"] = float(100 * np.mean(commit_arr > 0))
        out["commitment_by_event"] = {f"{g}:{t}": float(c) for (g, t), c in zip(events, commit, strict=True)}
    clusters = frame_clusters(d.group, d.turn_id, np.where(d.turn_id >= 0, HARD, d.difficulty), d.route_s_m)
    w = replicate_weights(clusters, n_boot, seed)
    share = np.asarray(d.unsafe_share, float)
    for key, v in (("unsafe_plans_pct", np.where(np.isfinite(share), 100.0 * (share > 0), np.nan)),
                   ("unsafe_length_pct", 100.0 * share)):  # fmt: skip
        valid = np.isfinite(v)
        num = np.bincount(clusters.code, np.where(valid, v, 0.0), minlength=clusters.n)
        den = np.bincount(clusters.code, valid, minlength=clusters.n).astype(float)
        with np.errstate(invalid="ignore", divide="ignore"):
            reps = (w @ num) / (w @ den)
        lo, hi = percentile_interval(reps)
        out[key] = {"value": float(num.sum() / den.sum()) if den.sum() else float("nan"), "low": lo, "high": hi}
    stab = d.stability_m[np.isfinite(d.stability_m)]
    out["stability_m"] = {
        "median": float(np.median(stab)) if len(stab) else float("nan"),
        "p95": float(np.percentile(stab, 95)) if len(stab) else float("nan"),
        "pairs": int(len(stab)),
    }
    out["failed_pct"] = float(100 * np.mean(~d.ok)) if len(d.ok) else float("nan")
    out["reused_pct"] = float(100 * np.mean(d.reused)) if len(d.reused) else float("nan")
    out["latency_ms"] = {k: {"median": float(np.median(v)), "p95": float(np.percentile(v, 95)), "max": float(v.max())}
                         for k, v in d.ms.items() if len(v)}  # fmt: skip
    out["over_budget_pct"] = float(100 * np.mean(d.ms["total"] > BUDGET_MS)) if len(d.ms["total"]) else float("nan")
    return out
