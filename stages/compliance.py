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

from dataclasses import dataclass

import numpy as np

from stages.core import labels as L
from stages.core.footprint import (
    POSE_STEP_M,
    TOLERANCE_M,
    DepthField,
    box_offsets_px,
    box_points_px,
    gt_drivable,
    pose_depths_px,
)
from stages.core.geometry import resample_path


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
