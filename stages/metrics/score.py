"""Per-frame metrics and their aggregation into the paper's Tables 1 and 2 (arrays in, dicts out).

Definitions (docs/metrics.md):

* Frechet: discrete Frechet distance (px) between the layer's and the GT's path, both
  resampled to 1 px spacing.
* AAD: :func:`~stages.metrics.paths.average_angle_difference` (deg).
* Path length: 100 x L_layer / L_gt (%).
* Branch accuracy: 100 x N_layer / N_gt over frames with N_gt > 0 (%), raw (can exceed 100,
  as the paper's) and capped at 100 per frame.
* Frames planned ahead: per turn event, the frames of its window in which the layer's path
  makes the GT path's turn (:func:`~stages.metrics.paths.makes_the_turn`); frames whose GT
  path does not turn yet are not counted; averaged over events. The GT row counts the frames
  whose GT path turns (the upper bound).
* A failed plan is scored, not dropped: its path is the start pose alone (length 0, a
  Frechet distance as far as the GT path reaches, the start heading for AAD). Frames whose GT
  plan failed have no reference and are left out of the path metrics (counted separately).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages.metrics.paths import (
    average_angle_difference,
    discrete_frechet,
    heading_change_deg,
    makes_the_turn,
    path_length,
    resample_xy,
)


@dataclass
class FrameScore:
    frechet_px: float  # NaN when asked not to compute it (see score_frame)
    aad_deg: float
    length_pct: float
    branch_pct: float  # NaN when N_gt == 0
    heading_change_deg: float
    path_1px: np.ndarray  # the scored path resampled to 1 px (what Frechet compares)


def scored_path(path: np.ndarray, start: np.ndarray) -> np.ndarray:
    """The path to score: the planned one, or the start pose alone for a failed plan."""
    path = np.asarray(path, dtype=np.float64).reshape(-1, 3)
    return path if len(path) else np.asarray(start, dtype=np.float64).reshape(1, 3)


def score_frame(
    path: np.ndarray, gt_path: np.ndarray, start: np.ndarray, n_layer: int, n_gt: int, *, with_frechet: bool = True
) -> FrameScore:
    """Metrics of one layer's plan against the GT plan of the same frame (GT plan succeeded).

    ``with_frechet=False`` leaves the Frechet distance NaN, for callers that batch it
    (:func:`stages.metrics.paths.frechet_many`) over ``path_1px`` and the GT's.
    """
    p = scored_path(path, start)
    g = np.asarray(gt_path, dtype=np.float64)
    l_gt = path_length(g)
    p1 = resample_xy(p, 1.0)
    return FrameScore(
        frechet_px=discrete_frechet(p1, resample_xy(g, 1.0)) if with_frechet else np.nan,
        aad_deg=average_angle_difference(p, g),
        length_pct=100.0 * path_length(p) / l_gt if l_gt > 0 else np.nan,
        branch_pct=100.0 * n_layer / n_gt if n_gt > 0 else np.nan,
        heading_change_deg=heading_change_deg(p),
        path_1px=p1,
    )


METRICS = ("frechet_px", "aad_deg", "branch_pct", "branch_capped_pct", "ahead_frames", "length_pct")
#: Column titles as in the paper, and which value is best: "min", "max", or "near100" (a ratio
#: to GT, where 120 % is as wrong as 80 %; the paper bolds the highest, its values being < 100).
COLUMNS: dict[str, tuple[str, str]] = {
    "frechet_px": ("Frechet distance (px)", "min"),
    "aad_deg": ("Average angle difference (deg)", "min"),
    "branch_pct": ("Branch accuracy (%)", "near100"),
    "branch_capped_pct": ("Branch accuracy, capped (%)", "max"),
    "ahead_frames": ("Frames planned ahead (#)", "max"),
    "length_pct": ("Path length (%)", "near100"),
    "failure_pct": ("Failed plans (%)", "min"),
    "fps": ("Inference (FPS)", "max"),
}


def frames_ahead(
    turn_id: np.ndarray, layer_change: np.ndarray, gt_change: np.ndarray, gt_ok: np.ndarray, gt_turn_deg: float = 30.0
) -> tuple[float, float, int]:
    """Mean over turn events of the frames where the layer makes the GT path's turn.

    Returns (layer mean, GT upper-bound mean, number of events with a turning GT frame).
    """
    counts, bounds = [], []
    for event in np.unique(turn_id[turn_id >= 0]):
        rows = np.nonzero((turn_id == event) & gt_ok)[0]
        verdicts = [makes_the_turn(layer_change[r], gt_change[r], gt_turn_deg) for r in rows]
        turning = [v for v in verdicts if v is not None]
        if not turning:
            continue
        counts.append(sum(turning))
        bounds.append(len(turning))
    if not counts:
        return np.nan, np.nan, 0
    return float(np.mean(counts)), float(np.mean(bounds)), len(counts)


def aggregate(per_frame: dict[str, np.ndarray], rows: np.ndarray) -> dict[str, float]:
    """Table values of one layer over the frames ``rows`` (indices into the per-frame arrays)."""
    out: dict[str, float] = {}
    ok = per_frame["gt_ok"][rows]
    sel = rows[ok]
    for name in ("frechet_px", "aad_deg", "length_pct"):
        v = per_frame[name][sel]
        v = v[np.isfinite(v)]
        out[name] = float(v.mean()) if len(v) else np.nan
    b = per_frame["branch_pct"][rows]
    b = b[np.isfinite(b)]
    out["branch_pct"] = float(b.mean()) if len(b) else np.nan
    out["branch_capped_pct"] = float(np.minimum(b, 100.0).mean()) if len(b) else np.nan
    out["failure_pct"] = float(100.0 * (1 - per_frame["success"][rows].mean())) if len(rows) else np.nan
    out["frames"] = int(len(rows))
    return out
