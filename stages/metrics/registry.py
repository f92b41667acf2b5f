"""Every metric of Tables 1 and 2, declared once.

A :class:`Metric` names its column (title, short CLI header, unit, digits), says which value
is best, gives its per-frame function over a :class:`RowFrames` and how it aggregates, and
which tables show it. Tables (Markdown, CSV, JSON, LaTeX), the CLI's table, the per-turn
figures, the bootstrap and the metric reference in docs/metrics.md all read :data:`METRICS`.
Adding a metric is one :class:`Metric` entry and its function.

Rules every metric obeys (docs/metrics.md says why each exists):

* a failed plan never scores better than a successful one: metrics of a path's shape
  (Frechet, AAD) are taken over frames where both the row's and GT's plans succeeded and sit
  beside the failure rate; length scores a failure as a path that stays at the start (0 %);
  the headline safety figure is compliant plans as a share of *every* frame (a failed frame is
  no compliant plan), and a safety column bolds only rows that fail no more often than OL;
* an accuracy is bounded and falls for invented structure as for missing structure (the
  paper's raw ratios are shown beside, never bold); branches are road arms matched by
  direction (:mod:`stages.planning.arms`), so a side street on the wrong side scores nothing;
* a count must be able to rank rows: frames planned ahead is also given per event as a share
  of GT's, and GT is scored by the same rule, not as an upper bound;
* commitment is *safe* commitment: a frame counts only when its plan makes the manoeuvre,
  keeps the car's box on GT's drivable area over the part it drives before replanning
  (:data:`DRIVEN_M`), stays within :data:`LOOSE_TOLERANCE_M` of it beyond, and ends on GT's
  path (:data:`END_TO_GT_M`): the right way into an invented street, or through a parked
  car, is no commitment;
* a plan whose car's box goes more than :data:`~stages.core.footprint.TOLERANCE_M` past
  GT's drivable area is non-compliant (:mod:`stages.compliance`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from stages.metrics.paths import average_angle_difference, frechet_many, heading_change_deg, path_length, resample_xy
from stages.metrics.safety import FrameSafety
from stages.planning.arms import Arms, match_arms
from stages.render.events import EASY, HARD

#: An easy frame's plan "plans the road ahead" when it turns by less than this (deg) ...
STRAIGHT_MAX_TURN_DEG = 20.0
#: ... and reaches at least this share of the GT path's length.
STRAIGHT_MIN_LENGTH_SHARE = 0.5
#: A hard frame's plan "takes the turn" when it turns the route's way by at least this share
#: of the route's heading change from the frame to its goal.
TURN_MIN_SHARE = 0.5
#: Safe commitment: the part of a plan a car drives before it replans (m), which must comply ...
DRIVEN_M = 10.0
#: ... the looser tolerance (m) past GT's drivable area beyond it (predicted space may be
#: slightly off, never through a building or a parked car) ...
LOOSE_TOLERANCE_M = 1.0
#: ... and how near GT's path the plan must end (m): it turns into GT's branch.
END_TO_GT_M = 4.0


def safely_committed(first_violation_m: float, depth_m: float, end_to_gt_m: float) -> bool:
    """Whether a successful plan that makes the route's manoeuvre counts as a commitment: no
    violation within :data:`DRIVEN_M`, no box deeper than :data:`LOOSE_TOLERANCE_M` past GT's
    drivable area anywhere, its end within :data:`END_TO_GT_M` of GT's path (all in m)."""
    return bool(first_violation_m > DRIVEN_M and depth_m <= LOOSE_TOLERANCE_M and end_to_gt_m <= END_TO_GT_M)


def end_to_path_px(path: np.ndarray, gt_path: np.ndarray) -> float:
    """Distance (px) from the last node of ``path`` to the nearest point of ``gt_path`` (each
    (K, >=2) px; GT's resampled to 1 px); inf when either is empty."""
    if len(path) == 0 or len(gt_path) == 0:
        return float("inf")
    q = resample_xy(gt_path)
    return float(np.min(np.hypot(q[:, 0] - path[-1, 0], q[:, 1] - path[-1, 1])))


def takes_the_turn(path_change_deg: float, route_turn_deg: float) -> bool:
    """Whether a plan turning by ``path_change_deg`` makes the route's turn of ``route_turn_deg``
    (deg, left positive): the same way, by at least :data:`TURN_MIN_SHARE` of it."""
    return bool(
        np.sign(path_change_deg) == np.sign(route_turn_deg)
        and abs(path_change_deg) >= TURN_MIN_SHARE * abs(route_turn_deg)
    )


@dataclass
class RowFrames:
    """One table row's plans over N scored frames, aligned with GT's plans of the same frames.

    Attributes
    ----------
    paths, gt_paths : list of (K, 3) float arrays
        ``px, py, theta`` (pixels, radians); (0, 3) where the plan failed.
    ok, gt_ok : (N,) bool
        Whether the row's / GT's plan succeeded.
    branches, gt_branches : (N,) int
        Skeleton branch counts (the paper's).
    arms, gt_arms : list of Arms
        Road arms (:mod:`stages.planning.arms`).
    safety : FrameSafety
        Each plan against the frame's GT (:mod:`~stages.compliance`); NaN where it failed.
    subset : (N,) uint8
        EASY, HARD or NEITHER (after the score-time check of easy frames against GT).
    goal_turn_deg : (N,) float
        The route's heading change from the frame to its goal (deg, left positive).
    fps : float
        The row's inference FPS (NaN for OL and GT).
    m_per_px : float
        The maps' resolution.
    """

    paths: list[np.ndarray]
    gt_paths: list[np.ndarray]
    ok: np.ndarray
    gt_ok: np.ndarray
    branches: np.ndarray
    gt_branches: np.ndarray
    arms: list[Arms]
    gt_arms: list[Arms]
    safety: FrameSafety
    subset: np.ndarray
    goal_turn_deg: np.ndarray
    fps: float
    m_per_px: float

    def __len__(self) -> int:
        return len(self.ok)

    @property
    def unsafe_share(self) -> np.ndarray:
        return self.safety.unsafe_share

    @classmethod
    def outcomes_only(cls, ok: np.ndarray, safety: FrameSafety, m_per_px: float) -> RowFrames:
        """Frames known by their outcome and safety alone (a drive has no GT plan to compare
        with): the metrics that read only ``ok`` and ``safety`` apply to it unchanged."""
        n = len(ok)
        none = [np.zeros((0, 3))] * n
        no_arms = [Arms.none()] * n
        return cls(none, none, ok, np.ones(n, bool), np.zeros(n, int), np.zeros(n, int), no_arms, no_arms, safety,
                   np.zeros(n, np.uint8), np.zeros(n), float("nan"), m_per_px)  # fmt: skip


# ----------------------------------------------------------------- per-frame functions


def _both_ok(r: RowFrames) -> np.ndarray:
    return np.asarray(r.ok, bool) & np.asarray(r.gt_ok, bool)


def frechet_per_frame(r: RowFrames) -> np.ndarray:
    """Discrete Frechet distance (px) of paths resampled to 1 px; NaN unless both plans succeeded."""
    out = np.full(len(r), np.nan)
    rows = np.nonzero(_both_ok(r))[0]
    if len(rows):
        out[rows] = frechet_many([resample_xy(r.paths[i]) for i in rows], [resample_xy(r.gt_paths[i]) for i in rows])
    return out


def aad_per_frame(r: RowFrames) -> np.ndarray:
    """The paper's Eq. 5 (deg); NaN unless both plans succeeded."""
    return np.array(
        [average_angle_difference(r.paths[i], r.gt_paths[i]) if ok else np.nan for i, ok in enumerate(_both_ok(r))]
    )


def _lengths(r: RowFrames) -> tuple[np.ndarray, np.ndarray]:
    mine = np.array([path_length(p) if ok else 0.0 for p, ok in zip(r.paths, r.ok, strict=True)])
    gt = np.array([path_length(p) if ok else np.nan for p, ok in zip(r.gt_paths, r.gt_ok, strict=True)])
    return mine, np.where(gt > 0, gt, np.nan)


def length_accuracy_per_frame(r: RowFrames) -> np.ndarray:
    """100 x min(L, L_gt) / max(L, L_gt) (%); a failed plan has L = 0; NaN without a GT path."""
    mine, gt = _lengths(r)
    with np.errstate(invalid="ignore"):
        return 100.0 * np.minimum(mine, gt) / np.maximum(mine, gt)


def length_ratio_per_frame(r: RowFrames) -> np.ndarray:
    """The paper's 100 x L / L_gt (%); a failed plan has L = 0; NaN without a GT path."""
    mine, gt = _lengths(r)
    return 100.0 * mine / gt


def _arm_matches(r: RowFrames) -> list:
    return [match_arms(a, g) for a, g in zip(r.arms, r.gt_arms, strict=True)]


def branch_f1_per_frame(r: RowFrames) -> np.ndarray:
    """100 x F1 of the frame's road arms matched to GT's by direction (%), 100 where neither
    map has an arm: an invented arm costs as much as a missing one, a mirrored one both."""
    return np.array([100.0 * m.f1 for m in _arm_matches(r)])


def arm_precision_per_frame(r: RowFrames) -> np.ndarray:
    """100 x matched / the row's arms (%); NaN where the row's map has no arm."""
    return np.array([100.0 * m.precision if m.predicted else np.nan for m in _arm_matches(r)])


def arm_recall_per_frame(r: RowFrames) -> np.ndarray:
    """100 x matched / GT's arms (%); NaN where GT has no arm."""
    return np.array([100.0 * m.recall if m.gt else np.nan for m in _arm_matches(r)])


def branch_ratio_per_frame(r: RowFrames) -> np.ndarray:
    """The paper's 100 x N / N_gt (%), unbounded; NaN where N_gt = 0."""
    n, g = np.asarray(r.branches, float), np.asarray(r.gt_branches, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(g > 0, 100.0 * n / g, np.nan)


def planned_ahead_per_frame(r: RowFrames) -> np.ndarray:
    """1 where the plan already makes the route's manoeuvre, safely; 0 where not; NaN outside
    hard and easy frames or without a GT plan.

    Hard frames: the plan turns the route's way by at least :data:`TURN_MIN_SHARE` of the
    route's turn to the goal. Easy frames: the plan turns by less than
    :data:`STRAIGHT_MAX_TURN_DEG` and is at least :data:`STRAIGHT_MIN_LENGTH_SHARE` as long as
    GT's (it plans the road ahead, not a stub). Either way the plan must be
    :func:`safely_committed` (its end on GT's path). A failed plan makes no manoeuvre.
    """
    out = np.full(len(r), np.nan)
    mine, gt_len = _lengths(r)
    s = r.safety
    for i in range(len(r)):
        if not r.gt_ok[i] or r.subset[i] not in (EASY, HARD):
            continue
        if not r.ok[i]:
            out[i] = 0.0
            continue
        change = heading_change_deg(r.paths[i])
        if r.subset[i] == HARD:
            manoeuvre = takes_the_turn(change, float(r.goal_turn_deg[i]))
        else:
            manoeuvre = bool(abs(change) < STRAIGHT_MAX_TURN_DEG and mine[i] >= STRAIGHT_MIN_LENGTH_SHARE * gt_len[i])
        end_m = end_to_path_px(r.paths[i], r.gt_paths[i]) * r.m_per_px
        out[i] = float(manoeuvre and safely_committed(float(s.first_violation_m[i]), float(s.depth_m[i]), end_m))
    return out


def compliant_per_frame(r: RowFrames) -> np.ndarray:
    """100 where the plan succeeded and its car's box complies over its whole length, else 0
    (every frame: a failed plan is not a compliant one)."""
    return 100.0 * (np.asarray(r.ok, bool) & ~(np.asarray(r.safety.first_violation_m) < np.inf))


def _noncompliant_within(r: RowFrames, m: float) -> np.ndarray:
    first = np.asarray(r.safety.first_violation_m, float)
    violated = np.isfinite(first) & (first <= m)  # inf: no violation at all
    return np.where(np.isfinite(r.safety.depth_m), 100.0 * violated, np.nan)


def noncompliant_per_frame(r: RowFrames) -> np.ndarray:
    """100 where a successful plan's box goes past the tolerance anywhere, 0 where not; NaN where it failed."""
    return _noncompliant_within(r, np.inf)


def noncompliant_5m_per_frame(r: RowFrames) -> np.ndarray:
    """As :func:`noncompliant_per_frame`, for the plan's first 5 m."""
    return _noncompliant_within(r, 5.0)


def noncompliant_10m_per_frame(r: RowFrames) -> np.ndarray:
    """As :func:`noncompliant_per_frame`, for the plan's first :data:`DRIVEN_M`."""
    return _noncompliant_within(r, DRIVEN_M)


def depth_per_frame(r: RowFrames) -> np.ndarray:
    """How far (m) the deepest box of a successful plan goes past GT's drivable area; NaN where it failed."""
    return np.asarray(r.safety.depth_m, float)


def violation_seen_per_frame(r: RowFrames) -> np.ndarray:
    """100 where a non-compliant plan's first violation is on a pixel the scan saw, 0 where it
    is on one the map predicted; NaN for compliant and failed plans."""
    return 100.0 * np.asarray(r.safety.violation_seen, float)


def unknown_length_per_frame(r: RowFrames) -> np.ndarray:
    """Share (%) of a successful plan's poses over pixels GT does not know; NaN where it failed."""
    return 100.0 * np.asarray(r.safety.unknown_share, float)


def unsafe_plan_per_frame(r: RowFrames) -> np.ndarray:
    """100 where the plan's footprint touches GT-known non-drivable pixels, 0 where not; NaN
    where the plan failed (a car that does not move crosses nothing, and failing must not pay)."""
    share = np.asarray(r.unsafe_share, float)
    return np.where(np.isfinite(share), 100.0 * (share > 0), np.nan)


def unsafe_length_per_frame(r: RowFrames) -> np.ndarray:
    """Share (%) of the plan's length on GT-known non-drivable pixels; NaN where it failed."""
    return 100.0 * np.asarray(r.unsafe_share, float)


def failed_per_frame(r: RowFrames) -> np.ndarray:
    """100 where the row's plan failed, else 0."""
    return 100.0 * (~np.asarray(r.ok, bool))


def fps_per_frame(r: RowFrames) -> np.ndarray:
    """The row's inference FPS on every frame (a property of the model, not sampled)."""
    return np.full(len(r), r.fps)


# ----------------------------------------------------------------- the registry

#: How per-frame values become a table cell (docs/metrics.md, "Aggregation"):
#: ``mean`` over the frames with a value; ``events`` sums the values of each event (a turn
#: window, or the easy frames of one location chunk) and averages over events -- Table 1
#: shows hard + easy, as the paper composes it; ``events_vs_gt`` takes each event's sum as a
#: share (%) of GT's and averages over events; ``constant`` is a property of the row.
AGGREGATIONS = ("mean", "events", "events_vs_gt", "constant")


@dataclass(frozen=True)
class Metric:
    """One column of the tables.

    Attributes
    ----------
    key : str
        Name in JSON, ``score.h5`` and code (unit suffix included).
    name : str
        What it is, as a column title says it (the title adds the unit).
    unit : str
        ``px``, ``deg``, ``%``, ``#`` or ``FPS``.
    short : str
        Header in the CLI's table.
    best : str or None
        ``"min"`` or ``"max"``: which row is bold; None: never bold (the paper's raw ratios).
    per_frame : callable
        ``RowFrames -> (N,) float``, NaN where the frame is not scored.
    aggregate : str
        One of :data:`AGGREGATIONS`.
    tables : tuple of str
        Which of ``"table1"``, ``"table2"`` show it.
    definition : str
        One line for the metric reference in docs/metrics.md.
    digits : int
        Decimals shown.
    headline : bool
        Shown in the terminal's table (``occplan score``), which must read at 80 columns;
        every column is in the written tables.
    safety : bool
        A safety or commitment column: a row is bold on it only when its failed share is no
        more than OL's (refusing to plan is not safety, and a planner that fails where OL plans
        has not committed earlier).
    evaluations : tuple of str
        Which evaluations report it besides the tables (:data:`EVALUATIONS`): ``"drive"``, a share
        over a log replay's frames (``occplan drive``); ``"sim"``, a share over the closed loop's
        steps (``occplan sim``, ``sim-report``: each step's plan against the scene). Only metrics
        that read a plan's outcome and its box's compliance alone (``RowFrames.outcomes_only``)
        can be in either: neither has a GT plan to compare with.
    """

    key: str
    name: str
    unit: str
    short: str
    best: str | None
    per_frame: Callable[[RowFrames], np.ndarray]
    aggregate: str
    tables: tuple[str, ...]
    definition: str
    digits: int = 2
    headline: bool = False
    safety: bool = False
    evaluations: tuple[str, ...] = ()

    @property
    def title(self) -> str:
        """Column title: name and unit."""
        return f"{self.name} ({self.unit})"


METRICS: tuple[Metric, ...] = (
    Metric("frechet_px", "Frechet distance", "px", "Frechet px", "min", frechet_per_frame, "mean",
           ("table1", "table2"), "discrete Frechet distance to the GT path, both resampled to 1 px; frames where "
           "both plans succeeded", headline=True),
    Metric("aad_deg", "Average angle difference", "deg", "AAD deg", "min", aad_per_frame, "mean",
           ("table1", "table2"), "mean over the path's nodes of the heading difference to the nearest GT node "
           "(paper Eq. 5); frames where both plans succeeded", headline=True),
    Metric("branch_f1_pct", "Branch F1", "%", "Branch F1 %", "max", branch_f1_per_frame, "mean",
           ("table1", "table2"), "F1 of the road arms (roads leaving a 46 m circle about the ego) matched to GT's "
           "by direction within 30 deg; arms GT cannot verify (unknown at their exit) left out; 100 when neither "
           "map has an arm; every frame", headline=True),
    Metric("arm_precision_pct", "Arm precision", "%", "Arm prec %", "max", arm_precision_per_frame, "mean",
           ("table1",), "matched arms / the row's arms; frames where the row's map has an arm"),
    Metric("arm_recall_pct", "Arm recall", "%", "Arm rec %", "max", arm_recall_per_frame, "mean", ("table1",),
           "matched arms / GT's arms; frames where GT has an arm"),
    Metric("branch_ratio_pct", "Branch ratio, paper", "%", "Branch ratio %", None, branch_ratio_per_frame, "mean",
           ("table1", "table2"), "the paper's 100 N / N_gt of skeleton branch counts, unbounded; frames with "
           "N_gt > 0"),
    Metric("ahead_frames", "Frames planned ahead, safely", "#", "Ahead #", "max", planned_ahead_per_frame, "events",
           ("table1", "table2"), "frames of an event whose plan makes the route's manoeuvre, complies within 10 m, "
           "stays within 1 m beyond and ends within 4 m of GT's path; mean over events; Table 1 = hard + easy as "
           "in the paper", digits=2, safety=True),
    Metric("ahead_of_gt_pct", "Planned ahead, of GT", "%", "Ahead/GT %", "max", planned_ahead_per_frame,
           "events_vs_gt", ("table1", "table2"), "an event's frames planned ahead (safely) as a share of GT's, mean "
           "over events where GT has any", safety=True),
    Metric("length_acc_pct", "Path length accuracy", "%", "Length acc %", "max", length_accuracy_per_frame, "mean",
           ("table1", "table2"), "100 min(L, L_gt) / max(L, L_gt); a failed plan has L = 0; frames with a GT path"),
    Metric("length_ratio_pct", "Path length, paper", "%", "Length %", None, length_ratio_per_frame, "mean",
           ("table1", "table2"), "the paper's 100 L / L_gt; a failed plan has L = 0; frames with a GT path"),
    Metric("compliant_pct", "Compliant plans, of all frames", "%", "Compliant %", "max", compliant_per_frame,
           "mean", ("table1", "table2"), "plans that succeeded and whose car's box (4.5 x 1.9 m) never goes more "
           "than 0.3 m past GT's drivable area; every frame (a failed plan is not compliant)", headline=True,
           safety=True, evaluations=('drive', 'sim')),
    Metric("noncompliant_pct", "Non-compliant plans", "%", "Non-compl %", "min", noncompliant_per_frame, "mean",
           ("table1", "table2"), "successful plans whose box goes more than 0.3 m past GT's drivable area",
           safety=True, evaluations=('drive', 'sim')),
    Metric("noncompliant_10m_pct", "Non-compliant within 10 m", "%", "Non-compl 10m %", "min",
           noncompliant_10m_per_frame, "mean", ("table1", "table2"), "successful plans non-compliant within their "
           "first 10 m (what a car replanning each frame drives)", safety=True, evaluations=('drive', 'sim')),
    Metric("noncompliant_5m_pct", "Non-compliant within 5 m", "%", "Non-compl 5m %", None,
           noncompliant_5m_per_frame, "mean", ("table1",), "successful plans non-compliant within their first 5 m; "
           "where in the plan violations lie, not bold (a plan that leaves the road at 6 m ties at 0)", safety=True),
    Metric("depth_m", "Depth past drivable", "m", "Depth m", "min", depth_per_frame, "mean", ("table1",),
           "how far the deepest box of a successful plan goes past GT's drivable area (0 inside it)", safety=True),
    Metric("violation_seen_pct", "Violations on seen pixels", "%", "Seen viol %", None, violation_seen_per_frame,
           "mean", ("table1",), "non-compliant plans whose first violation lies on a pixel the scan saw (the rest: "
           "predicted); descriptive, not bold"),
    Metric("unknown_length_pct", "Length over GT-unknown", "%", "Unknown len %", None, unknown_length_per_frame,
           "mean", ("table1",), "share of a successful plan's poses over pixels GT does not know (not scored as off "
           "road); descriptive, not bold"),
    Metric("unsafe_plans_pct", "Touching plans", "%", "Touch %", None, unsafe_plan_per_frame, "mean",
           ("table1", "table2"), "zero tolerance: plans whose 2 m wide footprint touches one pixel GT knows is not "
           "drivable (closed GT mask); successful plans; not bold", evaluations=('drive',)),
    Metric("unsafe_length_pct", "Touching length", "%", "Touch len %", None, unsafe_length_per_frame, "mean",
           ("table1",), "share of the path's length whose footprint touches GT-known non-drivable pixels; "
           "successful plans; not bold", evaluations=('drive',)),
    Metric("failed_pct", "Failed plans", "%", "Failed %", "min", failed_per_frame, "mean", ("table1", "table2"),
           "plans that did not reach their local goal, or had none beyond a car length (any failure status); "
           "every frame", headline=True, evaluations=('drive', 'sim')),
    Metric("fps", "Inference", "FPS", "FPS", "max", fps_per_frame, "constant", ("table1",),
           "the model's measured inference speed at batch 1 (occplan inpaint)", digits=0),
)  # fmt: skip

#: Where a metric can be reported besides the tables (:attr:`Metric.evaluations`).
EVALUATIONS = ("drive", "sim")

BY_KEY: dict[str, Metric] = {m.key: m for m in METRICS}
assert len(BY_KEY) == len(METRICS), "metric keys must be unique"
assert all(m.aggregate in AGGREGATIONS for m in METRICS)
assert all(set(m.evaluations) <= set(EVALUATIONS) for m in METRICS)


def headline() -> list[Metric]:
    """The terminal table's columns (:attr:`Metric.headline`), in column order."""
    return [m for m in METRICS if m.headline]


def in_table(table: str) -> list[Metric]:
    """The metrics a table shows, in column order (read at call time: a test that replaces a
    metric in :data:`METRICS` sees every table follow)."""
    return [m for m in METRICS if table in m.tables]


def in_evaluation(evaluation: str) -> list[Metric]:
    """The metrics ``evaluation`` ("drive" or "sim") reports, in registry order (read at call
    time, as :func:`in_table`)."""
    return [m for m in METRICS if evaluation in m.evaluations]


def reference_markdown() -> str:
    """The metric reference table of docs/metrics.md (a test keeps the docs in step)."""
    lines = ["| key | column | best | aggregation | definition |", "|---|---|---|---|---|"]
    for m in METRICS:
        lines.append(f"| `{m.key}` | {m.title} | {m.best or 'not bold'} | {m.aggregate} | {m.definition} |")
    return "\n".join(lines) + "\n"
