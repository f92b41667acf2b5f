"""How good a predicted map is for a planner: the skeleton branches it finds and invents, beside
the pixel figures of :mod:`stages.core.map_quality` (class IoU on unseen pixels, speckle).

Used by ``occplan train``'s per-epoch validation (through the figures callback the training
pipeline hands it) and by the val diagnosis of ``occplan reproduce --ablations``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stages.core.geometry import BevGeometry
from stages.core.labels import from_compact
from stages.core.map_quality import speckle_per_km2, unseen_iou
from stages.planning.arms import Arms, match_arms


@dataclass(frozen=True)
class MapBranches:
    """The branch figures of N maps: the paper's skeleton branch counts and the road arms."""

    counts: np.ndarray  # (N,) int64, sum over junctions of (degree - 1)
    arms: list[Arms]


def map_branches(maps: np.ndarray, geom: BevGeometry, layer: str, gt: np.ndarray | None = None,
                 scans: np.ndarray | None = None) -> MapBranches:  # fmt: skip
    """Skeleton branch counts and road arms (as the planner finds them) of (N, H, W) compact
    maps; with ``gt`` (N, H, W) compact, arms whose exit GT does not know are flagged
    (:meth:`~stages.planning.arms.Arms.flag_unknown`); with ``scans`` (N, H, W) compact, what
    each scan saw as non-road stays an obstacle in a prediction's mask, as the planner's."""
    from stages.planning.frame import skeletonize_frame

    frames = [skeletonize_frame(from_compact(m), layer, geom, scan=None if scans is None else from_compact(scans[k]))
              for k, m in enumerate(maps)]  # fmt: skip
    arms = [fs.arms for fs in frames]
    if gt is not None:
        arms = [a.flag_unknown(from_compact(g)) for a, g in zip(arms, gt, strict=True)]
    return MapBranches(np.array([fs.graph.branch_count for fs in frames], np.int64), arms)


def branch_summary(b: MapBranches, gt: MapBranches) -> dict[str, float]:
    """Branch F1 of the arms matched to GT's (mean over frames, %), the paper's branch ratio
    (sum N / sum N_gt of skeleton counts, %) and the mean number of arms a frame.

    The ratio of sums, unlike the mean of per-frame ratios, is not dominated by frames with
    one GT branch; above 100 % the map invents branches, below it misses them.
    """
    n = len(b.arms)
    f1 = [match_arms(a, g).f1 for a, g in zip(b.arms, gt.arms, strict=True)]
    total_gt = float(np.sum(gt.counts))
    return {"branch_f1_pct": 100.0 * float(np.mean(f1)) if n else math.nan,
            "branch_ratio_pct": 100.0 * float(np.sum(b.counts)) / total_gt if total_gt else math.nan,
            "arms_per_frame": float(np.mean([len(a) for a in b.arms])) if n else math.nan}  # fmt: skip


def map_quality(
    pred: np.ndarray, x: np.ndarray, y: np.ndarray, geom: BevGeometry, n_known: int,
    gt_branches: MapBranches | None = None,
) -> dict[str, float]:  # fmt: skip
    """Every figure of the module for (N, H, W) compact prediction, scan and GT at ``geom``.

    ``gt_branches`` (the GT maps' :func:`map_branches`) can be passed in when the same GT is
    scored every epoch. Keys: those of :func:`unseen_iou`, ``road_islands_per_km2``,
    ``road_holes_per_km2``, ``branch_f1_pct``, ``branch_ratio_pct``, ``arms_per_frame``.
    """
    out = unseen_iou(pred, x, y, n_known)
    out["road_islands_per_km2"], out["road_holes_per_km2"] = speckle_per_km2(pred, geom.m_per_px)
    gt_b = map_branches(y, geom, "gt") if gt_branches is None else gt_branches
    out |= branch_summary(map_branches(pred, geom, "pred", gt=y, scans=x), gt_b)
    return out
