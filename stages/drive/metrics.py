"""Log-replay figures of a drive: commitment, stability, safety, latency (arrays in, dicts out).

* **Commitment distance** of a turn event: how many metres before the turn's entry the plan
  takes the correct turn *safely* in *every* later frame of the event's window up to the
  entry; 0 when the last window frame does not. A frame takes it safely when its plan makes
  the route's turn (:func:`~stages.metrics.registry.takes_the_turn`) and is
  :func:`~stages.metrics.registry.safely_committed` (complies within its first 10 m, stays
  within 1 m of GT's drivable area beyond, ends within 4 m of the car's own future route): the
  rule of ``occplan score``'s frames planned ahead. An event's frames are its window's frames
  in the drive.
* **Stability**: the discrete Frechet distance (m) between consecutive plans in a common
  frame: the previous plan, moved into this frame by the pose change and trimmed to start at
  its node nearest the car, against this plan (both resampled to 1 px). Pairs of successful
  plans of consecutive frames only; median and 95th percentile.
* **Safety**: as ``occplan score`` measures it (:mod:`stages.metrics.safety`), the registry's
  definitions (the metrics it reports in ``"drive"``,
  :func:`stages.metrics.registry.in_evaluation`): compliant plans of every frame, non-compliant
  successful plans (whole plan and first 10 m), and the zero-tolerance touch shares beside them.
* **Latency**: per stage (inpaint, skeleton, plan) and end to end, median, p95 and max (ms),
  and the share of frames over the 100 ms budget of a 10 Hz lidar.

Intervals (95 %) come from the cluster bootstrap of ``occplan score``
(:mod:`stages.metrics.score`): commitment over turn events, safety over turn events and
location chunks. :func:`paired_difference` compares two drives over the same frames with the
same draws (argmax against probability-aware planning, say).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from stages.core.stats import Estimate, estimate, paired, ratio, ratio_replicates, resampled_means
from stages.metrics.paths import frechet_many, resample_xy
from stages.metrics.safety import FrameSafety
from stages.metrics.score import Clusters, frame_clusters, replicate_weights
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
    1 / 0 where the frame is in a turn window (-1 elsewhere), whether the plan makes the turn
    (safe or not); ``end_to_route_m`` is how far the plan ends from the car's future route;
    ``entry_s_m`` maps ``(group, turn id)`` to the turn's entry.
    """

    group: np.ndarray
    turn_id: np.ndarray
    route_s_m: np.ndarray
    difficulty: np.ndarray
    ok: np.ndarray
    reused: np.ndarray
    takes: np.ndarray
    safety: FrameSafety
    end_to_route_m: np.ndarray
    stability_m: np.ndarray
    ms: dict[str, np.ndarray]
    entry_s_m: dict[tuple[int, int], float] = field(default_factory=dict)


def takes_safely(d: DriveFrames) -> np.ndarray:
    """(N,) bool: the frame's plan makes the turn and is safely committed (the registry's rule)."""
    from stages.metrics.registry import safely_committed

    s = d.safety
    return np.array([t == 1 and safely_committed(float(f), float(dep), float(e))
                     for t, f, dep, e in zip(d.takes, s.first_violation_m, s.depth_m, d.end_to_route_m,
                                             strict=True)], dtype=bool)  # fmt: skip


def _event_commitments(d: DriveFrames) -> dict[tuple[int, int], float]:
    """Safe commitment distance (m) of every turn event of a drive, keyed by (group, turn id)."""
    events = sorted({(int(g), int(t)) for g, t in zip(d.group, d.turn_id, strict=True) if t >= 0} & set(d.entry_s_m))
    safe = takes_safely(d)
    out = {}
    for g, t in events:
        sel = (d.group == g) & (d.turn_id == t) & (d.takes >= 0)
        order = np.argsort(d.route_s_m[sel])
        out[(g, t)] = commitment_distance(d.route_s_m[sel][order], safe[sel][order], d.entry_s_m[(g, t)])
    return out


def _clusters(d: DriveFrames) -> Clusters:
    return frame_clusters(d.group, d.turn_id, np.where(d.turn_id >= 0, HARD, d.difficulty), d.route_s_m)


def _frame_terms(d: DriveFrames, clusters: Clusters) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per cluster (numerator, denominator) of each share that is a mean over frames.

    The per-frame values are the metric registry's (its metrics reported in ``"drive"``), so
    ``score`` and ``drive`` cannot disagree on what an unsafe or failed plan is: unsafe shares are over
    successful plans (a failed plan has no path to touch anything); compliant plans and failures
    over every frame. (No per-frame function of these reads the resolution.)
    """
    from stages.metrics import registry

    outcome = registry.RowFrames.outcomes_only(np.asarray(d.ok, bool), d.safety, float("nan"))
    out = {}
    for metric in registry.in_evaluation("drive"):
        key = metric.key
        v = metric.per_frame(outcome)
        valid = np.isfinite(v)
        num = np.bincount(clusters.code, np.where(valid, v, 0.0), minlength=clusters.n)
        out[key] = num, np.bincount(clusters.code, valid, minlength=clusters.n).astype(float)
    return out


@dataclass(frozen=True)
class Spread:
    """Median, 95th percentile and maximum of a per-frame figure (latency, ms)."""

    median: float
    p95: float
    max: float


@dataclass
class DriveFigures:
    """Every log-replay figure of a drive (the module docstring says what each is).

    Attributes
    ----------
    commitment_m : Estimate or None
        Mean commitment distance over turn events (None without turn events).
    committed_pct : float or None
        Share of turn events committed to at all (> 0 m).
    commitment_by_event : dict
        ``"group:turn" -> m``.
    shares : dict
        the registry's ``"drive"`` metrics but failures -> Estimate.
    failed_pct : float
        Failed plans, share of every frame (%), the registry's ``failed_pct`` (its interval is in
        the paired differences).
    stability_median_m, stability_p95_m : float
        Frechet distance between consecutive plans.
    latency_ms : dict
        Stage -> :class:`Spread`.
    """

    frames: int
    turn_events: int
    commitment_m: Estimate | None
    committed_pct: float | None
    commitment_by_event: dict[str, float]
    shares: dict[str, Estimate]
    stability_median_m: float
    stability_p95_m: float
    stability_pairs: int
    failed_pct: float
    reused_pct: float
    latency_ms: dict[str, Spread]
    over_budget_pct: float

    def as_json(self) -> dict[str, object]:
        """The JSON of ``drive.json`` and the drive artifact's ``summary`` attribute."""
        out: dict[str, object] = {"frames": self.frames, "turn_events": self.turn_events}
        if self.commitment_m is not None:
            out |= {"commitment_m": self.commitment_m.as_json(), "committed_pct": self.committed_pct,
                    "commitment_by_event": self.commitment_by_event}  # fmt: skip
        out |= {k: e.as_json() for k, e in self.shares.items()}
        out["stability_m"] = {"median": self.stability_median_m, "p95": self.stability_p95_m,
                              "pairs": self.stability_pairs}  # fmt: skip
        out |= {"failed_pct": self.failed_pct, "reused_pct": self.reused_pct}
        out["latency_ms"] = {k: {"median": v.median, "p95": v.p95, "max": v.max} for k, v in self.latency_ms.items()}
        out["over_budget_pct"] = self.over_budget_pct
        return out


def _share(x: np.ndarray) -> float:
    return float(100 * np.mean(x)) if len(x) else float("nan")


def summarise(d: DriveFrames, n_boot: int = 2000, seed: int = 0) -> DriveFigures:
    """Every log-replay figure of the module docstring, with 95 % intervals where rows are compared."""
    commit = _event_commitments(d)
    commit_arr = np.array(list(commit.values()))
    commitment, committed = None, None
    if len(commit_arr):
        commitment = estimate(float(commit_arr.mean()), resampled_means(commit_arr, n_boot, seed))
        committed = float(100 * np.mean(commit_arr > 0))
    clusters = _clusters(d)
    w = replicate_weights(clusters, n_boot, seed)
    terms = _frame_terms(d, clusters)
    shares = {key: estimate(ratio(num, den), ratio_replicates(w, num, den))
              for key, (num, den) in terms.items() if key != "failed_pct"}  # fmt: skip
    stab = d.stability_m[np.isfinite(d.stability_m)]
    return DriveFigures(
        frames=int(len(d.ok)), turn_events=len(commit), commitment_m=commitment, committed_pct=committed,
        commitment_by_event={f"{g}:{t}": float(c) for (g, t), c in commit.items()} if len(commit_arr) else {},
        shares=shares,
        stability_median_m=float(np.median(stab)) if len(stab) else float("nan"),
        stability_p95_m=float(np.percentile(stab, 95)) if len(stab) else float("nan"),
        stability_pairs=int(len(stab)), failed_pct=ratio(*terms["failed_pct"]), reused_pct=_share(d.reused),
        latency_ms={k: Spread(float(np.median(v)), float(np.percentile(v, 95)), float(v.max()))
                    for k, v in d.ms.items() if len(v)},
        over_budget_pct=_share(d.ms["total"] > BUDGET_MS),
    )  # fmt: skip


#: What :func:`paired_difference` compares.
DIFFERENCE_KEYS = ("commitment_m", "compliant_pct", "noncompliant_10m_pct", "unsafe_plans_pct", "failed_pct")


def paired_difference(base: DriveFrames, other: DriveFrames, n_boot: int = 2000, seed: int = 0) -> dict[str, Estimate]:
    """``other - base`` for two drives over the same frames, with paired 95 % intervals.

    Both drives are resampled with the same draws (the same turn events for commitment, the same
    events and location chunks for safety and failures), so what the two drives share (a hard
    turn, a cluttered street) cancels out of the interval. A difference whose interval excludes
    0 is one the data support.

    Raises
    ------
    ValueError
        When the two drives are not over the same frames.
    """
    same = len(base.ok) == len(other.ok) and all(
        np.array_equal(getattr(base, k), getattr(other, k)) for k in ("group", "turn_id", "route_s_m")
    )
    if not same:
        raise ValueError("a paired difference needs two drives over the same frames")
    out: dict[str, Estimate] = {}
    ca, cb = _event_commitments(base), _event_commitments(other)
    keys = sorted(ca.keys() & cb.keys())
    if keys:
        diff = np.array([cb[k] - ca[k] for k in keys])
        out["commitment_m"] = estimate(float(diff.mean()), resampled_means(diff, n_boot, seed), len(keys))
    clusters = _clusters(base)
    w = replicate_weights(clusters, n_boot, seed)
    ta, tb = _frame_terms(base, clusters), _frame_terms(other, clusters)
    for key, (na, da) in ta.items():
        nb, db = tb[key]
        out[key] = paired(ratio(na, da), ratio_replicates(w, na, da), ratio(nb, db), ratio_replicates(w, nb, db),
                          clusters.n)  # fmt: skip
    return out
