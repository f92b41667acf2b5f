"""Drivable-area compliance of the car's box, with a tolerance (the yardstick of issue 23).

The zero-tolerance rule of :mod:`stages.metrics.safety` calls a plan unsafe when one pixel of a
disc around one node touches one GT non-drivable pixel; closed-loop benchmarks instead check
the car's *oriented box* against the drivable area and allow a small tolerance (nuPlan: 0.3 m),
then report how far the box left it. This module computes that, for one path against one GT
map; :class:`~stages.metrics.safety.SafetyJudge` makes it the safety columns of ``occplan score``
and ``occplan drive``.

Definitions (px, py in pixels; theta in radians, 0 = image right, counter-clockwise on screen):

* **GT's drivable area** (:func:`gt_drivable`): the GT map's road pixels, as GT labels them
  (no closing, no hole filling: what the planner does to its own mask must not move the
  yardstick), united with the pixels GT does not know (unknown is not "off road"; its share of
  the path is reported on its own).
* **The box** of a pose: :data:`CAR_LENGTH_M` x :data:`CAR_WIDTH_M`, centred on the pose and
  aligned with its heading, sampled on a grid of at most :data:`BOX_GRID_M` (edges included).
* **Poses** every :data:`POSE_STEP_M` or less along the path (nodes are 0.8 m apart: a wall one
  pixel thick between two nodes must not slip through).
* **Depth** of a box point: its Euclidean distance to the union of the drivable pixels' squares
  (pixel edges, not centres: a box whose edge enters the first ring of non-drivable pixels by
  less than a pixel has a depth below one pixel). A pose is non-compliant when its box's
  deepest point is more than :data:`TOLERANCE_M` past the drivable area.

A known limit of any depth tolerance: an obstacle thinner than twice the tolerance (a one-pixel
wall or fence, 0.4 m) has no point deeper than 0.2 m, so a box may cross it and comply
(``tests/test_compliance.py`` shows it); two pixels (0.8 m) are caught.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from scipy.ndimage import distance_transform_edt

from stages import labels as L
from stages.geometry import CAR_LENGTH_M, CAR_WIDTH_M, resample_path

#: How far past the drivable area a box may reach and still comply (m; nuPlan's figure).
TOLERANCE_M = 0.3
#: Largest gap between the poses checked along a path (m).
POSE_STEP_M = 0.4
#: Largest gap between the points sampled in a box (m).
BOX_GRID_M = 0.2
#: GT classes a car may drive on.
GT_DRIVABLE_IDS: tuple[int, ...] = (L.ROAD,)


def gt_drivable(gt: np.ndarray) -> np.ndarray:
    """(H, W) bool: GT road pixels and the pixels GT does not know (class 0)."""
    return np.isin(gt, GT_DRIVABLE_IDS) | (gt == L.UNLABELED)


@dataclass(frozen=True)
class DepthField:
    """Distance of any point to the drivable pixels' squares, for one map."""

    nearest_r: np.ndarray  # (H, W) int: row of the nearest drivable pixel centre
    nearest_c: np.ndarray  # (H, W) int: its column
    drivable: np.ndarray  # (H, W) bool

    @classmethod
    def of(cls, drivable: np.ndarray) -> DepthField:
        """The field of a drivable mask (H, W) bool (nothing drivable: every depth is infinite)."""
        if not drivable.any():
            h, w = drivable.shape
            return cls(np.full((h, w), -1), np.full((h, w), -1), drivable)
        _, (rr, cc) = distance_transform_edt(~drivable, return_indices=True)
        return cls(rr, cc, drivable)

    def depth_px(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Depth (px) of points ``(x, y)`` (any shape): 0 on a drivable pixel; points outside the
        image are as deep as the image border's nearest pixel (the map says nothing there).

        Candidates are the drivable pixels nearest (by centre) to the point's pixel and to its
        eight neighbours; the depth is the distance to the nearest of their squares (for a point
        in a one-pixel wall, the square on its own side, not a tie broken to the far side).
        """
        h, w = self.drivable.shape
        x = np.clip(np.asarray(x, dtype=np.float64), -0.5, w - 0.5)
        y = np.clip(np.asarray(y, dtype=np.float64), -0.5, h - 0.5)
        if self.nearest_r[0, 0] < 0:
            return np.full(np.shape(x), np.inf)
        return _depths_px(x.ravel(), y.ravel(), self.nearest_r, self.nearest_c, self.drivable).reshape(x.shape)


@numba.njit(cache=True)
def _depths_px(x, y, nearest_r, nearest_c, drivable):  # noqa: ANN001, ANN202
    """:meth:`DepthField.depth_px` of 1-D clipped points, compiled: most box points lie on a
    drivable pixel and stop at the first lookup (a score's box checks were ~60 % of its time)."""
    h, w = drivable.shape
    out = np.empty(x.size)
    for k in range(x.size):
        c = min(max(int(np.floor(x[k] + 0.5)), 0), w - 1)
        r = min(max(int(np.floor(y[k] + 0.5)), 0), h - 1)
        if drivable[r, c]:
            out[k] = 0.0
            continue
        best = np.inf
        for dr in range(-1, 2):
            rr = min(max(r + dr, 0), h - 1)
            for dc in range(-1, 2):
                cc = min(max(c + dc, 0), w - 1)
                d = math.hypot(max(abs(x[k] - nearest_c[rr, cc]) - 0.5, 0.0),
                               max(abs(y[k] - nearest_r[rr, cc]) - 0.5, 0.0))  # fmt: skip
                best = min(best, d)
        out[k] = best
    return out


def box_offsets_px(m_per_px: float, length_m: float = CAR_LENGTH_M, width_m: float = CAR_WIDTH_M,
                   grid_m: float = BOX_GRID_M) -> np.ndarray:  # fmt: skip
    """(Q, 2) points of the box in its own frame (along, across), px; edges included."""
    along = np.linspace(-length_m / 2, length_m / 2, int(np.ceil(length_m / grid_m)) + 1)
    across = np.linspace(-width_m / 2, width_m / 2, int(np.ceil(width_m / grid_m)) + 1)
    a, b = np.meshgrid(along, across, indexing="ij")
    return np.stack([a.ravel(), b.ravel()], axis=1) / m_per_px


def box_points_px(poses: np.ndarray, offsets_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(x, y), each (P, Q): the box points ``offsets_px`` (Q, 2) placed at poses ``(px, py, theta)``."""
    cos, sin = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
    # Heading theta points (cos, -sin) in pixels (image y grows downwards); "left" is (-sin, -cos).
    x = poses[:, :1] + offsets_px[None, :, 0] * cos - offsets_px[None, :, 1] * sin
    y = poses[:, 1:2] - offsets_px[None, :, 0] * sin - offsets_px[None, :, 1] * cos
    return x, y


def pose_depths_px(poses: np.ndarray, field: DepthField, offsets_px: np.ndarray) -> np.ndarray:
    """(P,) deepest point (px) of the box at each pose ``(px, py, theta)``."""
    if len(poses) == 0:
        return np.zeros(0)
    return field.depth_px(*box_points_px(poses, offsets_px)).max(axis=1)


@dataclass(frozen=True)
class Compliance:
    """A path's box against GT's drivable area.

    Attributes
    ----------
    depth_m : float
        Deepest any box along the path goes past the drivable area (m); 0 inside it.
    compliant : bool
        ``depth_m <= TOLERANCE_M``.
    first_violation_m : float
        Distance along the path (m) of the first pose past the tolerance; inf when compliant.
    unknown_share : float
        Share of the path's poses whose centre lies on a pixel GT does not know.
    violation_seen : bool or None
        Whether the pixel under the deepest point of the first violation was seen by the scan
        (class > 0 in it); None when compliant or no scan was given.
    """

    depth_m: float
    compliant: bool
    first_violation_m: float
    unknown_share: float
    violation_seen: bool | None

    def compliant_within(self, m: float) -> bool:
        """Whether the part of the path the car drives in its first ``m`` metres complies."""
        return self.first_violation_m > m


def path_compliance(path_px: np.ndarray, gt: np.ndarray, m_per_px: float, *, scan: np.ndarray | None = None,
                    field: DepthField | None = None, tolerance_m: float = TOLERANCE_M) -> Compliance:  # fmt: skip
    """The compliance of the car's box along ``path_px`` (K, 3) against GT class map ``gt`` (H, W).

    ``field`` may be passed when many paths are checked against one map (:meth:`DepthField.of`
    of :func:`gt_drivable`). A path of no pose is compliant (a failed plan: its failure is
    counted elsewhere, never as safety).
    """
    path = np.asarray(path_px, dtype=np.float64).reshape(-1, 3)
    if len(path) == 0:
        return Compliance(0.0, True, float("inf"), 0.0, None)
    field = field if field is not None else DepthField.of(gt_drivable(gt))
    poses = resample_path(path, POSE_STEP_M / m_per_px)
    offsets = box_offsets_px(m_per_px)
    depths = pose_depths_px(poses, field, offsets) * m_per_px
    s_m = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(poses[:, :2], axis=0).T))]) * m_per_px
    h, w = gt.shape
    c = np.clip(np.floor(poses[:, 0] + 0.5).astype(int), 0, w - 1)
    r = np.clip(np.floor(poses[:, 1] + 0.5).astype(int), 0, h - 1)
    unknown = float(np.mean(gt[r, c] == L.UNLABELED))
    bad = np.nonzero(depths > tolerance_m)[0]
    if len(bad) == 0:
        return Compliance(float(depths.max()), True, float("inf"), unknown, None)
    first = int(bad[0])
    seen = None
    if scan is not None:
        xs, ys = box_points_px(poses[first : first + 1], offsets)
        x, y = xs[0], ys[0]
        k = int(np.argmax(field.depth_px(x, y)))
        seen = bool(
            scan[int(np.clip(np.floor(y[k] + 0.5), 0, h - 1)), int(np.clip(np.floor(x[k] + 0.5), 0, w - 1))] > 0
        )
    return Compliance(float(depths.max()), False, float(s_m[first]), unknown, seen)
