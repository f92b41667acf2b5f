"""Closed-loop figures in the language of closed-loop benchmarks, with intervals over episodes.

Per episode (:func:`episode_columns`):

* **route completion**: how far along the route the car got (1 when it reached the destination);
* **driving score**: route completion x the compliant share of the distance it drove x a
  collision penalty: CARLA's 0.60 for a vehicle (a parked car or truck) and 0.65 for anything
  static (a building, wall, pole, tree). CARLA discounts off-road driving from route completion;
  here the non-compliant share does that, on the yardstick's box rule;
* **collision** (0/1), **distance driven**, **non-compliant distance** (the box past the road by
  more than the tolerance), **time**.

A row's figures (:func:`summarise`) pool them: means over episodes, collisions per km and the
non-compliant share of distance as ratios of sums, the time to destination over the episodes
that reached it, the safe commitment distance over the turns the car reached. Intervals: 95 %
percentile bootstrap over episodes (a turn's commitment is resampled with its episode).

Two rows driven on the same episodes (the same seeds) are compared per episode
(:func:`paired_difference`): the same bootstrap replicates for both, so the interval is of the
difference. A non-inferiority bound is the one-sided 95 % upper bound of ``other - base`` on a
figure where lower is better (collisions per km, non-compliant share).

Collisions are rare, and a bootstrap over episodes with no collision in them gives an interval
of [0, 0] however few kilometres were driven: a count that can only tie its bound. So collisions
per km also get the exact (Garwood) Poisson bound on the events per kilometre driven: a row's
upper bound is at least the two-sided 97.5 % one, and a paired difference's one-sided upper bound
at least the row's one-sided 95 % Poisson bound minus the baseline's observed rate. With no
collision in 1 km the row's rate may still be up to 3.7 per km, and only about 3 km without one
(20 episodes of 150 m) can show a margin of 1 per km.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.stats import chi2

from stages.core.codes import OUTCOMES, STATUSES
from stages.core.stats import BOOT_SEED, N_BOOT, Estimate, percentile_interval, unit_weights
from stages.drive.metrics import Spread
from stages.metrics import registry
from stages.metrics.registry import RowFrames
from stages.metrics.safety import FrameSafety
from stages.sim.loop import STEP_STAGES, EpisodeResult
from stages.sim.scores import VEHICLE_IDS, carla_score, comfort, nuplan_score

#: The row figures of the episodes, in table order: key, what it is, whether higher is better.
EPISODE_FIGURES: tuple[tuple[str, str, bool], ...] = (
    ("nuplan_score", "nuPlan-style score (0-100)", True),
    ("driving_score", "CARLA driving score (0-100)", True),
    ("route_completion_pct", "route completion (%)", True),
    ("comfortable_pct", "comfortable episodes (%)", True),
    ("reached_pct", "reached the destination (%)", True),
    ("collisions_per_km", "collisions per km", False),
    ("offroad_per_km", "off-road events per km", False),
    ("noncompliant_pct", "non-compliant share of distance (%)", False),
    ("safe_commitment_m", "safe commitment per turn (m)", True),
    ("time_to_destination_s", "time to destination (s, median of reached)", False),
    ("straight_speed_m_s", "speed on straight road (m/s, median of episodes)", True),
)


#: Infractions by kind, counted per km of driving (a row's extra table): collisions with a
#: vehicle and with anything static, off-road runs, and the outcomes that end a route early.
INFRACTIONS = ("collision_vehicle", "collision_static", "off_road", "route_deviation", "stuck", "timeout")

#: A row figure from the metric registry (its metrics reported in "sim") is keyed by this prefix.
PLANS = "plans_"


def sim_figures() -> tuple[tuple[str, str, bool], ...]:
    """Every row figure, in table order: the episodes' (:data:`EPISODE_FIGURES`), then the steps'
    plans as the tables score plans, each metric of the registry reported in ``"sim"``
    (:func:`stages.metrics.registry.in_evaluation`; read at call time), over every step of every
    episode, its interval over episodes."""
    plans = tuple((PLANS + m.key, f"plans: {m.name.lower()} ({m.unit})", m.best == "max")
                  for m in registry.in_evaluation("sim"))  # fmt: skip
    return EPISODE_FIGURES + plans


def driving_score(completion: float, route_length_m: float, noncompliant_m: float, collision_label: int) -> float:
    """CARLA's driving score of one episode, 0..1 (:func:`stages.sim.scores.carla_score`)."""
    return carla_score(completion, route_length_m, noncompliant_m, collision_label)


def episode_nuplan_score(r: EpisodeResult) -> float:
    """The nuPlan-style score of one episode, 0..1 (:mod:`stages.sim.scores`)."""
    return nuplan_score(collision_label=r.collision_label, max_offroad_m=r.max_offroad_m, progress_m=r.progress_m,
                        expert_m=r.expert_progress_m, min_ttc_s=float(np.min(r.ttc(), initial=np.inf)),
                        comfortable=comfort(r.trail)[0])  # fmt: skip


@dataclass
class EpisodeColumns:
    """Per-episode figures of one row, aligned by episode (seed)."""

    seed: np.ndarray  # (E,) int64
    outcome: np.ndarray  # (E,) uint8 index into OUTCOMES
    completion: np.ndarray  # (E,) float64, 0..1
    distance_m: np.ndarray
    noncompliant_m: np.ndarray
    time_s: np.ndarray
    collision_label: np.ndarray  # (E,) uint8, 0 = none
    driving_score: np.ndarray  # (E,) 0..1
    #: Per turn the car reached: its episode's row, the commitment (m), whether it took the exit.
    turn_episode: np.ndarray
    turn_commit_m: np.ndarray
    turn_took: np.ndarray
    step_ms: np.ndarray  # (S, len(STEP_STAGES)) every step of every episode
    #: Per step of every episode: its episode's row, whether its plan succeeded, and its plan's
    #: box against the scene (:class:`~stages.sim.loop.PlanCheck`; NaN where there was no plan).
    step_episode: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    step_ok: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    step_depth_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    step_first_violation_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: Per episode: the nuPlan-style score (0..1), whether comfort passed, the runs of off-road
    #: driving, and the infractions by kind (:data:`INFRACTIONS`) as 0/1 or counts.
    nuplan_score: np.ndarray = field(default_factory=lambda: np.zeros(0))
    comfortable: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    offroad_events: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: Per turn: the index of its instruction in the episode (rows are paired by turn on it).
    turn_index: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    #: Per episode: its median speed on straight road (m/s, NaN: none).
    straight_speed_m_s: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        # Columns made by hand without the scores: unknown (NaN), no comfort, no off-road runs;
        # turns without an index: their order in the episode.
        if len(self.turn_index) != len(self.turn_episode):
            self.turn_index = np.array([int(np.sum(self.turn_episode[:k] == e))
                                        for k, e in enumerate(self.turn_episode)], np.int64)  # fmt: skip
        n = len(self.seed)
        if len(self.nuplan_score) != n:
            self.nuplan_score = np.full(n, np.nan)
        if len(self.comfortable) != n:
            self.comfortable = np.zeros(n, bool)
        if len(self.offroad_events) != n:
            self.offroad_events = np.zeros(n)
        if len(self.straight_speed_m_s) != n:
            self.straight_speed_m_s = np.full(n, np.nan)

    def infractions(self, kind: str) -> np.ndarray:
        """(E,) float64 each episode's count of infraction ``kind`` (:data:`INFRACTIONS`)."""
        if kind == "off_road":
            return self.offroad_events.astype(np.float64)
        if kind.startswith("collision_"):
            vehicle = np.isin(self.collision_label, VEHICLE_IDS)
            hit = self.collision_label > 0
            return (hit & (vehicle if kind == "collision_vehicle" else ~vehicle)).astype(np.float64)
        return (self.outcome == OUTCOMES.index(kind)).astype(np.float64)

    def step_frames(self) -> RowFrames:
        """The steps' plans as the metric registry reads plans known by outcome and compliance."""
        n = len(self.step_ok)
        nan = np.full(n, np.nan)
        safety = FrameSafety(nan, self.step_depth_m, self.step_first_violation_m, np.zeros(n), nan)
        return RowFrames.outcomes_only(self.step_ok, safety, float("nan"))

    @property
    def collided(self) -> np.ndarray:
        return (self.collision_label > 0).astype(np.float64)

    @property
    def reached(self) -> np.ndarray:
        return (self.outcome == OUTCOMES.index("reached")).astype(np.float64)


def episode_columns(results: Sequence[EpisodeResult]) -> EpisodeColumns:
    """The columns of a row's episode results."""
    turns = [(k, c, t, i) for k, r in enumerate(results) for _, c, t, i in r.turns]
    return EpisodeColumns(
        seed=np.array([r.seed for r in results], np.int64),
        outcome=np.array([OUTCOMES.index(r.outcome) for r in results], np.uint8),
        completion=np.array([r.route_completion for r in results], np.float64),
        distance_m=np.array([r.distance_m for r in results], np.float64),
        noncompliant_m=np.array([r.noncompliant_m for r in results], np.float64),
        time_s=np.array([r.time_s for r in results], np.float64),
        collision_label=np.array([r.collision_label for r in results], np.uint8),
        driving_score=np.array(
            [driving_score(r.route_completion, r.route_length_m, r.noncompliant_m, r.collision_label) for r in results],
            np.float64,
        ),  # fmt: skip
        turn_episode=np.array([t[0] for t in turns], np.int64),
        turn_commit_m=np.array([t[1] for t in turns], np.float64),
        turn_took=np.array([t[2] for t in turns], bool),
        turn_index=np.array([t[3] for t in turns], np.int64),
        step_ms=np.concatenate([r.step_ms for r in results]) if results else np.zeros((0, len(STEP_STAGES))),
        nuplan_score=np.array([episode_nuplan_score(r) for r in results], np.float64),
        comfortable=np.array([comfort(r.trail)[0] for r in results], bool),
        offroad_events=np.array([r.offroad_events for r in results], np.float64),
        straight_speed_m_s=np.array([r.straight_speed_m_s for r in results], np.float64),
        **_step_columns(
            [np.full(len(r.step_status), k, np.int64) for k, r in enumerate(results)],
            [np.array([s == STATUSES[0] for s in r.step_status], bool) for r in results],
            [r.step_check() for r in results],
        ),
    )


def _step_columns(episode: list[np.ndarray], ok: list[np.ndarray],
                  check: list[tuple[np.ndarray, np.ndarray]]) -> dict[str, np.ndarray]:  # fmt: skip
    cat = lambda parts, dtype: np.concatenate(parts).astype(dtype) if parts else np.zeros(0, dtype)  # noqa: E731
    return {"step_episode": cat(episode, np.int64), "step_ok": cat(ok, bool),
            "step_depth_m": cat([c[0] for c in check], np.float64),
            "step_first_violation_m": cat([c[1] for c in check], np.float64)}  # fmt: skip


#: How a turn is stored: -1 right, +1 left.
TURN_CODE = {"left": 1.0, "right": -1.0}


def sim_record(results: Sequence[EpisodeResult]) -> tuple[dict[str, np.ndarray], dict[str, list[np.ndarray]]]:
    """(episode columns, ragged columns) that an ``occplan.sim`` file stores for a row's episodes
    (:func:`stages.io.sim.write_sim`); the driving score is computed here, not by the writer."""
    columns: dict[str, np.ndarray] = {
        "episode": np.array([r.seed for r in results], np.int64),
        "outcome": np.array([OUTCOMES.index(r.outcome) for r in results], np.uint8),
        "route_completion": np.array([r.route_completion for r in results], np.float32),
        "route_length_m": np.array([r.route_length_m for r in results], np.float32),
        "time_s": np.array([r.time_s for r in results], np.float32),
        "distance_m": np.array([r.distance_m for r in results], np.float32),
        "noncompliant_m": np.array([r.noncompliant_m for r in results], np.float32),
        "collision_label": np.array([r.collision_label for r in results], np.uint8),
        "driving_score": np.array(
            [driving_score(r.route_completion, r.route_length_m, r.noncompliant_m, r.collision_label) for r in results],
            np.float32,
        ),  # fmt: skip
        "nuplan_score": np.array([episode_nuplan_score(r) for r in results], np.float32),
        "comfortable": np.array([comfort(r.trail)[0] for r in results], np.uint8),
        "max_offroad_m": np.array([r.max_offroad_m for r in results], np.float32),
        "offroad_events": np.array([r.offroad_events for r in results], np.int32),
        "progress_m": np.array([r.progress_m for r in results], np.float32),
        "expert_progress_m": np.array([r.expert_progress_m for r in results], np.float32),
        "straight_speed_m_s": np.array([r.straight_speed_m_s for r in results], np.float32),
    }
    checks = [r.step_check() for r in results]
    ragged: dict[str, list[np.ndarray]] = {
        "trail": [r.trail.astype(np.float64) for r in results],
        "step_ms": [r.step_ms.astype(np.float32) for r in results],
        "step_status": [np.array([STATUSES.index(s) for s in r.step_status], np.uint8) for r in results],
        "step_reused": [r.step_reused.astype(np.uint8) for r in results],
        "step_safe": [r.step_safe.astype(np.uint8) for r in results],
        "step_depth_m": [depth.astype(np.float32) for depth, _ in checks],
        "step_first_violation_m": [first.astype(np.float32) for _, first in checks],
        "turns": [np.array([(TURN_CODE[t], c, float(took), i) for t, c, took, i in r.turns],
                           np.float32).reshape(-1, 4) for r in results],
        "step_ttc_s": [r.ttc().astype(np.float32) for r in results],
    }  # fmt: skip
    return columns, ragged


def _nuplan_of_record(columns: dict[str, np.ndarray], ttc: list[np.ndarray]) -> np.ndarray:
    """(E,) the nuPlan-style score of each episode of a record, from its terms (the stored score
    is what the run computed; the scores' rules are applied again when a record is read)."""
    return np.array([nuplan_score(collision_label=int(columns["collision_label"][k]),
                                  max_offroad_m=float(columns["max_offroad_m"][k]),
                                  progress_m=float(columns["progress_m"][k]),
                                  expert_m=float(columns["expert_progress_m"][k]),
                                  min_ttc_s=float(np.min(ttc[k], initial=np.inf)),
                                  comfortable=bool(columns["comfortable"][k])) for k in range(len(columns["episode"]))],
                    np.float64)  # fmt: skip


def columns_of_record(columns: dict[str, np.ndarray], ragged: dict[str, list[np.ndarray]]) -> EpisodeColumns:
    """The :class:`EpisodeColumns` of what :func:`stages.io.sim.read_sim` read."""
    turns = ragged["turns"]
    turn_episode = (
        np.concatenate([np.full(len(t), k, np.int64) for k, t in enumerate(turns)]) if turns else np.zeros(0, np.int64)
    )
    allt = np.concatenate(turns) if turns else np.zeros((0, 4), np.float32)
    steps = ragged["step_ms"]
    real = lambda name: columns[name].astype(np.float64)  # noqa: E731
    return EpisodeColumns(
        seed=columns["episode"].astype(np.int64), outcome=columns["outcome"], completion=real("route_completion"),
        distance_m=real("distance_m"), noncompliant_m=real("noncompliant_m"), time_s=real("time_s"),
        collision_label=columns["collision_label"], driving_score=real("driving_score"),
        turn_episode=turn_episode, turn_commit_m=allt[:, 1].astype(np.float64), turn_took=allt[:, 2] > 0.5,
        turn_index=np.round(allt[:, 3]).astype(np.int64),
        step_ms=np.concatenate(steps).astype(np.float64) if steps else np.zeros((0, 7)),
        nuplan_score=_nuplan_of_record(columns, ragged["step_ttc_s"]), comfortable=columns["comfortable"] > 0,
        offroad_events=real("offroad_events"), straight_speed_m_s=real("straight_speed_m_s"),
        **_step_columns([np.full(len(s), k, np.int64) for k, s in enumerate(ragged["step_status"])],
                        [np.asarray(s) == 0 for s in ragged["step_status"]],
                        list(zip(ragged["step_depth_m"], ragged["step_first_violation_m"], strict=True))),
    )  # fmt: skip


def _figure(c: EpisodeColumns, key: str, w: np.ndarray) -> tuple[float, np.ndarray]:
    """A row figure and its replicates under episode weights ``w`` (n_boot, E)."""
    ones = np.ones(len(c.seed))

    def ratio(num: np.ndarray, den: np.ndarray, scale: float) -> tuple[float, np.ndarray]:
        with np.errstate(invalid="ignore", divide="ignore"):
            value = scale * float(num.sum() / den.sum()) if den.sum() > 0 else float("nan")
            return value, scale * (w @ num) / (w @ den)

    if key == "nuplan_score":
        return ratio(c.nuplan_score, ones, 100.0)
    if key == "comfortable_pct":
        return ratio(c.comfortable.astype(np.float64), ones, 100.0)
    if key == "offroad_per_km":
        return ratio(c.offroad_events, c.distance_m, 1000.0)
    if key == "route_completion_pct":
        return ratio(c.completion, ones, 100.0)
    if key == "driving_score":
        return ratio(c.driving_score, ones, 100.0)
    if key == "reached_pct":
        return ratio(c.reached, ones, 100.0)
    if key == "collisions_per_km":
        return ratio(c.collided, c.distance_m, 1000.0)
    if key == "noncompliant_pct":
        return ratio(c.noncompliant_m, c.distance_m, 100.0)
    if key == "safe_commitment_m":
        per_ep = np.bincount(c.turn_episode, c.turn_commit_m, minlength=len(ones))
        count = np.bincount(c.turn_episode, minlength=len(ones)).astype(np.float64)
        return ratio(per_ep, count, 1.0)
    if key.startswith(PLANS):
        v = registry.BY_KEY[key[len(PLANS) :]].per_frame(c.step_frames())
        valid = np.isfinite(v)
        num = np.bincount(c.step_episode, np.where(valid, v, 0.0), minlength=len(ones))
        return ratio(num, np.bincount(c.step_episode, valid, minlength=len(ones)).astype(np.float64), 1.0)
    if key == "straight_speed_m_s":
        v = c.straight_speed_m_s
        ok = np.isfinite(v)
        value = float(np.median(v[ok])) if ok.any() else float("nan")
        reps = np.full(len(w), np.nan)
        for b in range(len(w)):
            sample = np.repeat(v[ok], w[b, ok].astype(int))
            reps[b] = np.median(sample) if len(sample) else np.nan
        return value, reps
    if key == "time_to_destination_s":
        ok = c.reached > 0
        value = float(np.median(c.time_s[ok])) if ok.any() else float("nan")
        reps = np.full(len(w), np.nan)
        idx = np.flatnonzero(ok)
        for b in range(len(w)):
            times = np.repeat(c.time_s[idx], w[b, idx].astype(int))
            reps[b] = np.median(times) if len(times) else np.nan
        return value, reps
    raise KeyError(key)


def poisson_upper_per_km(events: float, km: float, level: float = 0.95) -> float:
    """The exact (Garwood) one-sided upper bound at ``level`` of an event rate (per km) from
    ``events`` events in ``km`` kilometres: ``chi2.ppf(level, 2 k + 2) / 2 / km``; inf for 0 km."""
    if km <= 0:
        return float("inf")
    return float(chi2.ppf(level, 2.0 * events + 2.0) / 2.0 / km)


@dataclass
class SimFigures:
    """A row's figures (:data:`FIGURES`), outcome counts and latency per stage."""

    episodes: int
    figures: dict[str, Estimate]
    outcomes: dict[str, int]
    turns: int
    took_exit_pct: float
    latency_ms: dict[str, Spread]
    over_budget_pct: float

    def as_json(self) -> dict:
        return {"episodes": self.episodes, "figures": {k: v.as_json() for k, v in self.figures.items()},
                "outcomes": self.outcomes, "turns": self.turns, "took_exit_pct": self.took_exit_pct,
                "latency_ms": {k: vars(v) for k, v in self.latency_ms.items()},
                "over_budget_pct": self.over_budget_pct}  # fmt: skip


def summarise(c: EpisodeColumns, n_boot: int = N_BOOT, seed: int = BOOT_SEED, budget_ms: float = 100.0) -> SimFigures:
    """A row's figures with 95 % intervals over episodes (module docstring)."""
    w = unit_weights(len(c.seed), n_boot, seed) if len(c.seed) else np.zeros((n_boot, 0))
    figures = {}
    for key, _, _ in sim_figures():
        value, reps = _figure(c, key, w)
        lo, hi = percentile_interval(reps)
        if key == "collisions_per_km":
            hi = max(hi, poisson_upper_per_km(float(c.collided.sum()), float(c.distance_m.sum()) / 1000.0, 0.975))
        figures[key] = Estimate(value, lo, hi)
    ms = c.step_ms
    latency = {s: Spread(float(np.median(ms[:, i])), float(np.percentile(ms[:, i], 95)), float(ms[:, i].max()))
               for i, s in enumerate(STEP_STAGES)} if len(ms) else {}  # fmt: skip
    over = float(100.0 * np.mean(ms[:, STEP_STAGES.index("total")] > budget_ms)) if len(ms) else float("nan")
    return SimFigures(
        episodes=len(c.seed), figures=figures,
        outcomes={o: int(np.sum(c.outcome == i)) for i, o in enumerate(OUTCOMES)}, turns=len(c.turn_commit_m),
        took_exit_pct=float(100.0 * c.turn_took.mean()) if len(c.turn_took) else float("nan"),
        latency_ms=latency, over_budget_pct=over,
    )  # fmt: skip


@dataclass(frozen=True)
class PairedFigure:
    """``other - base`` on the shared episodes: the difference, its two-sided 95 % interval and
    its one-sided 95 % bounds (lower and upper)."""

    diff: Estimate
    lower_95: float
    upper_95: float
    #: Collisions per km only: (the row's collisions, its km, the baseline's rate per km, the
    #: bootstrap's own one-sided upper bound): the Poisson floor under ``upper_95`` (module
    #: docstring).
    poisson: tuple[float, float, float, float] | None = None

    def as_json(self) -> dict:
        return {**self.diff.as_json(), "one_sided_lower_95": self.lower_95, "one_sided_upper_95": self.upper_95}


def _subset(c: EpisodeColumns, rows: np.ndarray) -> EpisodeColumns:
    keep_turn = np.isin(c.turn_episode, rows)
    remap = -np.ones(len(c.seed), np.int64)
    remap[rows] = np.arange(len(rows))
    keep_step = np.isin(c.step_episode, rows)
    return EpisodeColumns(c.seed[rows], c.outcome[rows], c.completion[rows], c.distance_m[rows], c.noncompliant_m[rows],
                          c.time_s[rows], c.collision_label[rows], c.driving_score[rows],
                          remap[c.turn_episode[keep_turn]], c.turn_commit_m[keep_turn], c.turn_took[keep_turn],
                          c.step_ms, remap[c.step_episode[keep_step]], c.step_ok[keep_step],
                          c.step_depth_m[keep_step], c.step_first_violation_m[keep_step], c.nuplan_score[rows],
                          c.comfortable[rows], c.offroad_events[rows], c.turn_index[keep_turn],
                          c.straight_speed_m_s[rows])  # fmt: skip


def merge_columns(parts: Sequence[EpisodeColumns]) -> EpisodeColumns:
    """One row's columns from the shards that drove disjoint sets of its episodes, ordered by
    seed as one run would be (:func:`stages.pipelines.sim.episode_seeds`). ValueError when two
    shards drove the same episode."""
    seeds = np.concatenate([c.seed for c in parts])
    if len(np.unique(seeds)) != len(seeds):
        raise ValueError("two shards drove the same episode")
    offsets = np.cumsum([0, *(len(c.seed) for c in parts)])
    cat = lambda name: np.concatenate([getattr(c, name) for c in parts])  # noqa: E731
    shifted = lambda name: np.concatenate([getattr(c, name) + o for c, o in zip(parts, offsets, strict=False)])  # noqa: E731
    merged = EpisodeColumns(
        cat("seed"), cat("outcome"), cat("completion"), cat("distance_m"), cat("noncompliant_m"), cat("time_s"),
        cat("collision_label"), cat("driving_score"), shifted("turn_episode"), cat("turn_commit_m"), cat("turn_took"),
        cat("step_ms"), shifted("step_episode"), cat("step_ok"), cat("step_depth_m"), cat("step_first_violation_m"),
        cat("nuplan_score"), cat("comfortable"), cat("offroad_events"), cat("turn_index"), cat("straight_speed_m_s"),
    )  # fmt: skip
    order = np.argsort(merged.seed, kind="stable")
    rank = np.empty(len(order), np.int64)
    rank[order] = np.arange(len(order))
    turn_episode, step_episode = rank[merged.turn_episode], rank[merged.step_episode]
    t, st = np.argsort(turn_episode, kind="stable"), np.argsort(step_episode, kind="stable")
    return EpisodeColumns(
        merged.seed[order], merged.outcome[order], merged.completion[order], merged.distance_m[order],
        merged.noncompliant_m[order], merged.time_s[order], merged.collision_label[order],
        merged.driving_score[order], turn_episode[t], merged.turn_commit_m[t], merged.turn_took[t],
        merged.step_ms, step_episode[st], merged.step_ok[st], merged.step_depth_m[st],
        merged.step_first_violation_m[st], merged.nuplan_score[order], merged.comfortable[order],
        merged.offroad_events[order], merged.turn_index[t], merged.straight_speed_m_s[order],
    )  # fmt: skip


def turn_keys(c: EpisodeColumns) -> set[tuple[int, int]]:
    """The turns a row reached, as (episode seed, instruction index)."""
    return {(int(c.seed[e]), int(i)) for e, i in zip(c.turn_episode, c.turn_index, strict=True)}


def restrict_turns(c: EpisodeColumns, keys: set[tuple[int, int]]) -> EpisodeColumns:
    """``c`` with only the turns in ``keys`` (:func:`turn_keys`): commitment compared over the
    same turns, not over whichever each row survived to."""
    keep = np.array([(int(c.seed[e]), int(i)) in keys for e, i in zip(c.turn_episode, c.turn_index, strict=True)],
                    bool)  # fmt: skip
    return replace(c, turn_episode=c.turn_episode[keep], turn_commit_m=c.turn_commit_m[keep],
                   turn_took=c.turn_took[keep], turn_index=c.turn_index[keep])  # fmt: skip


def episodes_to_decide(p: PairedFigure, margin: float | None = None) -> float:
    """How many paired episodes the comparison ``p`` would need to be decided, if the observed
    difference were the true one and its spread fell as 1/sqrt(n) (a planning figure, not a test).

    Without ``margin``: until the two-sided 95 % interval excludes 0, ``n (h / |d|)^2`` with ``h``
    the interval's half-width on the side of 0. With ``margin`` (non-inferiority, lower is
    better): until the one-sided 95 % upper bound falls under the margin, ``n ((u - d) / (m - d))^2``.
    NaN when the bootstrap gave no spread; inf when the difference alone cannot decide it (a zero
    difference, or one beyond the margin)."""
    d, n = p.diff.value, p.diff.n or 0
    if not (np.isfinite(d) and n):
        return float("nan")
    if margin is None:
        half = (d - p.diff.low) if d > 0 else (p.diff.high - d)
        if not np.isfinite(half):
            return float("nan")
        if half <= 0:
            return float(n) if d != 0 else float("nan")
        return float("inf") if d == 0 else float(np.ceil(n * (half / abs(d)) ** 2))
    if d >= margin:
        return float("inf")
    spread = (p.poisson[3] if p.poisson is not None else p.upper_95) - d
    if not np.isfinite(spread):
        return float("nan")
    need = float(max(np.ceil(n * (spread / (margin - d)) ** 2), 1.0)) if spread > 0 else 1.0
    if p.poisson is not None:
        # The Poisson floor: the row's events and km grow with the episodes.
        events, km, base_rate, _ = p.poisson
        if km <= 0:
            return float("nan")

        def decided(m: float) -> bool:
            f = m / n
            return poisson_upper_per_km(events * f, km * f) - base_rate <= margin

        if not decided(1e7):
            return float("inf")
        lo, hi = 0, int(1e7)
        while hi - lo > 1:
            mid = (lo + hi) // 2
            lo, hi = (lo, mid) if decided(mid) else (mid, hi)
        need = max(need, float(hi))
    return need


def paired_difference(base: EpisodeColumns, other: EpisodeColumns, n_boot: int = N_BOOT,
                      seed: int = BOOT_SEED) -> dict[str, PairedFigure]:  # fmt: skip
    """``other - base`` on every figure, over the episodes (seeds) both rows drove."""
    shared = np.intersect1d(base.seed, other.seed)
    b, o = (
        _subset(c, np.array([int(np.flatnonzero(c.seed == s)[0]) for s in shared], np.int64)) for c in (base, other)
    )
    # Commitment is paired by turn: over the turns both rows reached.
    both = turn_keys(b) & turn_keys(o)
    b, o = restrict_turns(b, both), restrict_turns(o, both)
    w = unit_weights(len(shared), n_boot, seed)
    out = {}
    for key, _, _ in sim_figures():
        vb, rb = _figure(b, key, w)
        vo, ro = _figure(o, key, w)
        d = ro - rb
        lo, hi = percentile_interval(d)
        good = d[np.isfinite(d)]
        l95, u95 = (float(np.percentile(good, 5)), float(np.percentile(good, 95))) if len(good) else (np.nan, np.nan)
        poisson = None
        if key == "collisions_per_km":
            poisson = (float(o.collided.sum()), float(o.distance_m.sum()) / 1000.0, vb if np.isfinite(vb) else 0.0, u95)
            u95 = max(u95, poisson_upper_per_km(poisson[0], poisson[1]) - poisson[2])
        out[key] = PairedFigure(Estimate(vo - vb, lo, hi, n=len(shared)), l95, u95, poisson)
    return out
