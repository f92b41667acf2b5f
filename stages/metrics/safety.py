"""Safety: does a planned path cross what the GT map knows is not drivable?

Two measures, both against the GT class map of the frame. The yardstick's is *compliance*
(:mod:`stages.compliance`: the car's box, a 0.3 m tolerance, GT's raw road); the
zero-tolerance *touch* rule below is kept beside it as a column. :class:`FrameSafety` holds
both for a row's plans; :class:`SafetyJudge` measures them, one GT map at a time, for ``score``
and ``drive`` alike.

A map that invents road lets the planner cut across blocks; Frechet distance and angle
difference cannot see that when the local goal sits near the GT path's end. This module
measures it against the GT class map of the same frame.

*GT-known non-drivable* pixels are pixels the GT map knows (class id > 0) that lie outside
GT's drivable area (:func:`~stages.planning.skeleton.drivable_area`: road and the ego's disc,
closed and small holes filled, reachable or not). Unknown GT pixels are never counted: GT
does not know them.

The car's footprint is its swept width: a disc of :data:`CAR_HALF_WIDTH_M` around every node
of the path (nodes are 0.8 m apart, closer than the disc's radius, so the discs overlap). A
node is *unsafe* when a GT-known non-drivable pixel lies within that radius of the pixel the
node falls in -- the same rule the planner applies to its own map (pixel centres, Euclidean
distance), so a path planned on GT is never unsafe against GT.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from stages.compliance import path_compliance
from stages.core.footprint import DepthField, gt_drivable
from stages.core.geometry import CAR_HALF_WIDTH_M, BevGeometry
from stages.planning.skeleton import LEGACY_CLOSING_M, drivable_area


def gt_nondrivable(gt: np.ndarray, geom: BevGeometry) -> np.ndarray:
    """(H, W) bool: pixels the GT class map ``gt`` (H, W) uint8 knows, outside its drivable area."""
    # The yardstick's area is pinned: the planner's mask rules may change, this may not.
    area = drivable_area(gt, m_per_px=geom.m_per_px, kind="map", ego_px=geom.ego_px,
                         closing_m=LEGACY_CLOSING_M["map"], odd_kernels=False)  # fmt: skip
    return (gt > 0) & ~area


def footprint_hits(nondrivable: np.ndarray, half_width_px: float) -> np.ndarray:
    """(H, W) bool: pixels within ``half_width_px`` (strictly, between pixel centres) of a
    non-drivable pixel -- where a footprint centred on that pixel touches one.

    A dilation by the footprint's disc: the same answer as thresholding the Euclidean distance
    transform, at a tenth of its cost.
    """
    r = int(np.ceil(half_width_px))
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    disc = ((xx**2 + yy**2) < half_width_px**2).astype(np.uint8)
    return cv2.dilate(nondrivable.astype(np.uint8), disc, borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)


def unsafe_share(path: np.ndarray, hits: np.ndarray) -> float:
    """Share of a path's nodes whose footprint touches a GT-known non-drivable pixel.

    Parameters
    ----------
    path : (K, >=2) float
        Nodes ``px, py`` (pixels), evenly spaced along the path.
    hits : (H, W) bool
        :func:`footprint_hits` of the frame's GT.

    Returns
    -------
    float
        In [0, 1]; NaN for an empty path (a failed plan is not scored for safety).
    """
    if len(path) == 0:
        return float("nan")
    h, w = hits.shape
    c = np.clip(np.floor(np.asarray(path)[:, 0] + 0.5).astype(int), 0, w - 1)
    r = np.clip(np.floor(np.asarray(path)[:, 1] + 0.5).astype(int), 0, h - 1)
    return float(np.mean(hits[r, c]))


@dataclass
class FrameSafety:
    """A row's plans against their frames' GT, (N,) float each; NaN where the plan failed.

    Attributes
    ----------
    unsafe_share : share of the path's nodes whose 2 m disc touches GT-known non-drivable pixels
    depth_m : deepest the car's box goes past GT's drivable area (m)
    first_violation_m : distance along the path of the first pose past the tolerance (m; inf: none)
    unknown_share : share of the path's poses over pixels GT does not know
    violation_seen : 1 where the first violation is on a pixel the scan saw, 0 where not; NaN
        where the plan complies
    """

    unsafe_share: np.ndarray
    depth_m: np.ndarray
    first_violation_m: np.ndarray
    unknown_share: np.ndarray
    violation_seen: np.ndarray

    @classmethod
    def empty(cls, n: int) -> FrameSafety:
        return cls(*(np.full(n, np.nan) for _ in range(5)))

    @classmethod
    def concatenate(cls, parts: list[FrameSafety]) -> FrameSafety:
        return cls(*(np.concatenate([getattr(p, k) for p in parts]) for k in cls.__dataclass_fields__))


class SafetyJudge:
    """Both safety measures of paths against one frame's GT map (H, W) uint8 (and its scan,
    which tells seen violations from predicted ones)."""

    def __init__(self, gt: np.ndarray, geom: BevGeometry, scan: np.ndarray | None = None) -> None:
        self.gt, self.scan, self.m_per_px = gt, scan, geom.m_per_px
        self.hits = footprint_hits(gt_nondrivable(gt, geom), CAR_HALF_WIDTH_M / geom.m_per_px)
        self.field = DepthField.of(gt_drivable(gt))

    def judge(self, path: np.ndarray, out: FrameSafety, k: int) -> None:
        """Fill row ``k`` of ``out`` for ``path`` (K, 3) px, px, rad (a failed plan: leave it NaN)."""
        if len(path) == 0:
            return
        out.unsafe_share[k] = unsafe_share(path, self.hits)
        c = path_compliance(path, self.gt, self.m_per_px, scan=self.scan, field=self.field)
        out.depth_m[k], out.first_violation_m[k], out.unknown_share[k] = c.depth_m, c.first_violation_m, c.unknown_share
        out.violation_seen[k] = np.nan if c.violation_seen is None else float(c.violation_seen)
