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
* an accuracy is bounded and falls for invented structure as for missing structure (the
  paper's raw ratios are shown beside, never bold);
* a count must be able to rank rows: frames planned ahead is also given per event as a share
  of GT's, and GT is scored by the same rule, not as an upper bound;
* a plan that crosses what GT knows is not drivable is unsafe.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from stages.metrics.paths import average_angle_difference, frechet_many, heading_change_deg, path_length, resample_xy
from stages.render.events import EASY, HARD

#: An easy frame's plan "plans the road ahead" when it turns by less than this (deg) ...
STRAIGHT_MAX_TURN_DEG = 20.0
#: ... and reaches at least this share of the GT path's length.
STRAIGHT_MIN_LENGTH_SHARE = 0.5
#: A hard frame's plan "takes the turn" when it turns the route's way by at least this share
#: of the route's heading change from the frame to its goal.
TURN_MIN_SHARE = 0.5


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
        Skeleton branch counts.
    unsafe_share : (N,) float
        Share of the path's nodes on GT-known non-drivable pixels (:mod:`~stages.metrics.safety`);
        NaN where the plan failed.
    subset : (N,) uint8
        EASY, HARD or NEITHER (after the score-time check of easy frames against GT).
    goal_turn_deg : (N,) float
        The route's heading change from the frame to its goal (deg, left positive).
    fps : float
        The row's inference FPS (NaN for OL and GT).
    """

    paths: list[np.ndarray]
    gt_paths: list[np.ndarray]
    ok: np.ndarray
    gt_ok: np.ndarray
    branches: np.ndarray
    gt_branches: np.ndarray
    unsafe_share: np.ndarray
    subset: np.ndarray
    goal_turn_deg: np.ndarray
    fps: float

    def __len__(self) -> int:
        return len(self.ok)

    @classmethod
    def outcomes_only(cls, ok: np.ndarray, unsafe_share: np.ndarray) -> RowFrames:
        """Frames known by their outcome and safety alone (a drive has no GT plan to compare
        with): the metrics that read only ``ok`` and ``unsafe_share`` apply to it unchanged."""
        n = len(ok)
        none = [np.zeros((0, 3))] * n
        return cls(none, none, ok, np.ones(n, bool), np.zeros(n, int), np.zeros(n, int), unsafe_share,
                   np.zeros(n, np.uint8), np.zeros(n), float("nan"))  # fmt: skip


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


def branch_accuracy_per_frame(r: RowFrames) -> np.ndarray:
    """100 x min(N, N_gt) / max(N, N_gt) (%), 100 where both are 0: invented branches cost as
    much as missing ones, and it equals the paper's ratio wherever N <= N_gt."""
    return branch_accuracy_pct(r.branches, r.gt_branches)


def branch_accuracy_pct(branches: np.ndarray, gt_branches: np.ndarray) -> np.ndarray:
    """(N,) bounded branch accuracy (%) of branch counts against GT's (see above)."""
    n, g = np.asarray(branches, float), np.asarray(gt_branches, float)
    hi = np.maximum(n, g)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(hi > 0, 100.0 * np.minimum(n, g) / hi, 100.0)


def branch_ratio_per_frame(r: RowFrames) -> np.ndarray:
    """The paper's 100 x N / N_gt (%), unbounded; NaN where N_gt = 0."""
    n, g = np.asarray(r.branches, float), np.asarray(r.gt_branches, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(g > 0, 100.0 * n / g, np.nan)


def planned_ahead_per_frame(r: RowFrames) -> np.ndarray:
    """1 where the plan already makes the route's manoeuvre, 0 where not, NaN outside hard and
    easy frames or without a GT plan.

    Hard frames: the plan turns the route's way by at least :data:`TURN_MIN_SHARE` of the
    route's turn to the goal. Easy frames: the plan turns by less than
    :data:`STRAIGHT_MAX_TURN_DEG` and is at least :data:`STRAIGHT_MIN_LENGTH_SHARE` as long as
    GT's (it plans the road ahead, not a stub). A failed plan makes no manoeuvre.
    """
    out = np.full(len(r), np.nan)
    mine, gt_len = _lengths(r)
    for i in range(len(r)):
        if not r.gt_ok[i] or r.subset[i] not in (EASY, HARD):
            continue
        if not r.ok[i]:
            out[i] = 0.0
            continue
        change = heading_change_deg(r.paths[i])
        if r.subset[i] == HARD:
            out[i] = float(takes_the_turn(change, float(r.goal_turn_deg[i])))
        else:
            out[i] = float(abs(change) < STRAIGHT_MAX_TURN_DEG and mine[i] >= STRAIGHT_MIN_LENGTH_SHARE * gt_len[i])
    return out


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
    Metric("branch_acc_pct", "Branch accuracy", "%", "Branch acc %", "max", branch_accuracy_per_frame, "mean",
           ("table1", "table2"), "100 min(N, N_gt) / max(N, N_gt) of skeleton branches, 100 when both are 0; "
           "every frame", headline=True),
    Metric("branch_ratio_pct", "Branch ratio, paper", "%", "Branch ratio %", None, branch_ratio_per_frame, "mean",
           ("table1", "table2"), "the paper's 100 N / N_gt, unbounded; frames with N_gt > 0"),
    Metric("ahead_frames", "Frames planned ahead", "#", "Ahead #", "max", planned_ahead_per_frame, "events",
           ("table1", "table2"), "frames of an event whose plan already makes the route's manoeuvre, mean over "
           "events; Table 1 = hard + easy as in the paper", digits=2),
    Metric("ahead_of_gt_pct", "Planned ahead, of GT", "%", "Ahead/GT %", "max", planned_ahead_per_frame,
           "events_vs_gt", ("table1", "table2"), "an event's frames planned ahead as a share of GT's, mean over "
           "events where GT has any"),
    Metric("length_acc_pct", "Path length accuracy", "%", "Length acc %", "max", length_accuracy_per_frame, "mean",
           ("table1", "table2"), "100 min(L, L_gt) / max(L, L_gt); a failed plan has L = 0; frames with a GT path"),
    Metric("length_ratio_pct", "Path length, paper", "%", "Length %", None, length_ratio_per_frame, "mean",
           ("table1", "table2"), "the paper's 100 L / L_gt; a failed plan has L = 0; frames with a GT path"),
    Metric("unsafe_plans_pct", "Unsafe plans", "%", "Unsafe %", "min", unsafe_plan_per_frame, "mean",
           ("table1", "table2"), "plans whose 2 m wide footprint touches a pixel GT knows is not drivable; "
           "successful plans", headline=True),
    Metric("unsafe_length_pct", "Unsafe length", "%", "Unsafe len %", "min", unsafe_length_per_frame, "mean",
           ("table1",), "share of the path's length whose footprint touches GT-known non-drivable pixels; "
           "successful plans"),
    Metric("failed_pct", "Failed plans", "%", "Failed %", "min", failed_per_frame, "mean", ("table1", "table2"),
           "plans that did not reach their local goal (any failure status); every frame", headline=True),
    Metric("fps", "Inference", "FPS", "FPS", "max", fps_per_frame, "constant", ("table1",),
           "the model's measured inference speed at batch 1 (occplan inpaint)", digits=0),
)  # fmt: skip

BY_KEY: dict[str, Metric] = {m.key: m for m in METRICS}
assert len(BY_KEY) == len(METRICS), "metric keys must be unique"
assert all(m.aggregate in AGGREGATIONS for m in METRICS)


def headline() -> list[Metric]:
    """The terminal table's columns (:attr:`Metric.headline`), in column order."""
    return [m for m in METRICS if m.headline]


def in_table(table: str) -> list[Metric]:
    """The metrics a table shows, in column order (read at call time: a test that replaces a
    metric in :data:`METRICS` sees every table follow)."""
    return [m for m in METRICS if table in m.tables]


def reference_markdown() -> str:
    """The metric reference table of docs/metrics.md (a test keeps the docs in step)."""
    lines = ["| key | column | best | aggregation | definition |", "|---|---|---|---|---|"]
    for m in METRICS:
        lines.append(f"| `{m.key}` | {m.title} | {m.best or 'not bold'} | {m.aggregate} | {m.definition} |")
    return "\n".join(lines) + "\n"
