"""Per-frame values -> table cells with 95 % bootstrap intervals (arrays in, dicts out).

Neighbouring frames are not independent (they see the same street), so intervals come from a
*cluster bootstrap*: a cluster is a turn event (the hard frames of one turn window) or a
location chunk (the other frames within one ``CHUNK_M`` stretch of the drive); hard events and
location chunks are resampled with replacement, each within its own stratum, the same draws
for every row (so rows are compared paired). Every cell is a ratio estimator
``sum(num_c) / sum(den_c)`` over clusters, so a bootstrap replicate is two dot products.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages.core.stats import (
    BOOT_SEED,
    N_BOOT,
    Estimate,
    estimate,
    paired,
    ratio,
    ratio_replicates,
    stratified_weights,
)
from stages.metrics import registry
from stages.metrics.registry import Metric, RowFrames
from stages.render.events import EASY, HARD, NEITHER

#: Length of the location chunks that cluster frames outside turn windows (m of driving).
CHUNK_M = 20.0
#: An easy event (the easy frames of one chunk) needs this many scored frames.
EASY_EVENT_MIN_FRAMES = 5
#: Bootstrap replicates and their seed.
#: Subsets a cell can be computed over.
SUBSETS = {"all": (EASY, HARD, NEITHER), "hard": (HARD,), "easy": (EASY,)}


@dataclass
class Clusters:
    """Cluster of each scored frame.

    Attributes
    ----------
    code : (N,) int64
        Cluster index of each frame, 0..C-1.
    is_event : (C,) bool
        Stratum of each cluster: a turn event (True) or a location chunk.
    """

    code: np.ndarray
    is_event: np.ndarray

    @property
    def n(self) -> int:
        return len(self.is_event)


def frame_clusters(group: np.ndarray, turn_id: np.ndarray, subset: np.ndarray, route_s_m: np.ndarray) -> Clusters:
    """Clusters of frames from their group (sequence), turn event, subset and route position."""
    hard = np.asarray(subset) == HARD
    chunk = np.floor(np.asarray(route_s_m, float) / CHUNK_M).astype(np.int64)
    keys = np.stack([np.asarray(group, np.int64), hard.astype(np.int64), np.where(hard, turn_id, chunk)], axis=1)
    uniq, code = np.unique(keys, axis=0, return_inverse=True)
    return Clusters(code.reshape(-1).astype(np.int64), uniq[:, 1].astype(bool))


def replicate_weights(clusters: Clusters, n_boot: int = N_BOOT, seed: int = BOOT_SEED) -> np.ndarray:
    """(n_boot, C) float: the tables' bootstrap, clusters drawn within their stratum (turn events,
    location chunks; :func:`stages.core.stats.stratified_weights`)."""
    return stratified_weights(clusters.is_event, n_boot, seed)


def cluster_terms(
    metric: Metric, values: np.ndarray, gt_values: np.ndarray, sel: np.ndarray, clusters: Clusters
) -> tuple[np.ndarray, np.ndarray]:
    """Per-cluster numerator and denominator of ``metric`` over the frames ``sel``.

    Parameters
    ----------
    values, gt_values : (N,) float
        The row's and GT's per-frame values (NaN = not scored).
    sel : (N,) bool
        Frames of the subset.
    """
    c = clusters.n
    valid = sel & np.isfinite(values)
    v = np.where(valid, values, 0.0)
    num = np.bincount(clusters.code, v, minlength=c)
    count = np.bincount(clusters.code, valid, minlength=c)
    if metric.aggregate in ("mean", "constant"):
        return num, count
    enough = count >= np.where(clusters.is_event, 1, EASY_EVENT_MIN_FRAMES)
    if metric.aggregate == "events":
        return np.where(enough, num, 0.0), enough.astype(float)
    gv = np.where(valid & np.isfinite(gt_values), gt_values, 0.0)
    gt_num = np.bincount(clusters.code, gv, minlength=c)
    ok = enough & (gt_num > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(ok, 100.0 * num / gt_num, 0.0), ok.astype(float)


def metric_cell(
    metric: Metric, values: np.ndarray, gt_values: np.ndarray, subset: np.ndarray, which: str,
    clusters: Clusters, weights: np.ndarray,
) -> Estimate:  # fmt: skip
    """A cell of ``metric`` over the subset ``which`` ("all", "hard", "easy").

    Table 1's ``events`` cell is the paper's composition: hard events' mean + easy events' mean.
    A ``constant`` metric has no interval.
    """
    if metric.aggregate == "constant":
        finite = values[np.isfinite(values)]
        v = float(finite[0]) if len(finite) else float("nan")
        return Estimate(v, float("nan"), float("nan"), int(len(values)), np.full(len(weights), v))
    parts = ("hard", "easy") if (metric.aggregate == "events" and which == "all") else (which,)
    value, reps, n = 0.0, np.zeros(len(weights)), 0
    for part in parts:
        sel = np.isin(subset, SUBSETS[part])
        num, den = cluster_terms(metric, values, gt_values, sel, clusters)
        value += ratio(num, den)
        reps = reps + ratio_replicates(weights, num, den)
        n += int(den.sum()) if metric.aggregate != "mean" else int(np.sum(sel & np.isfinite(values)))
    return estimate(value, reps, n, keep=True)


def per_frame_values(rows: dict[str, RowFrames]) -> dict[str, dict[str, np.ndarray]]:
    """Every metric's per-frame values for every row: ``{row: {metric key: (N,)}}``."""
    out: dict[str, dict[str, np.ndarray]] = {}
    for name, r in rows.items():
        cache: dict[object, np.ndarray] = {}
        out[name] = {}
        for m in registry.METRICS:
            if m.per_frame not in cache:
                cache[m.per_frame] = np.asarray(m.per_frame(r), dtype=np.float64)
            out[name][m.key] = cache[m.per_frame]
    return out


def table_cells(
    values: dict[str, dict[str, np.ndarray]], metrics: list[Metric], subset: np.ndarray, which: str,
    clusters: Clusters, weights: np.ndarray, gt_row: str = "GT",
) -> dict[str, dict[str, Estimate]]:  # fmt: skip
    """``{row: {metric key: Estimate}}`` of one table column set over the subset ``which``."""
    return {
        name: {
            m.key: metric_cell(m, vals[m.key], values[gt_row][m.key], subset, which, clusters, weights) for m in metrics
        }
        for name, vals in values.items()
    }


def paired_differences(cells: dict[str, dict[str, Estimate]], reference: str) -> dict[str, dict[str, Estimate]]:
    """``{row: {metric: row - reference}}`` with intervals from the shared bootstrap draws."""
    out: dict[str, dict[str, Estimate]] = {}
    for name, row in cells.items():
        if name == reference:
            continue
        out[name] = {}
        for key, cell in row.items():
            ref = cells[reference][key]
            assert cell.replicates is not None and ref.replicates is not None
            out[name][key] = paired(ref.value, ref.replicates, cell.value, cell.replicates)
    return out
