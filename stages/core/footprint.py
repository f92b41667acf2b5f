"""The car's footprint against a drivable mask: the box, its sample points, and how deep a point
lies past the drivable area (docs/metrics.md, "Compliance").

The compliance rule (:mod:`stages.compliance`) and the risk mode's calibration
(:mod:`stages.planning.calibrate`) both judge the car's box with these, so the box, the
tolerance and the depth have one definition.

Definitions (px, py in pixels; theta in radians, 0 = image right, counter-clockwise on screen):

* **GT's drivable area** (:func:`gt_drivable`): the GT map's road pixels, as GT labels them
  (no closing, no hole filling: what the planner does to its own mask must not move the
  yardstick), united with the pixels GT does not know (unknown is not "off road").
* **The box** of a pose: :data:`CAR_LENGTH_M` x :data:`CAR_WIDTH_M`, centred on the pose and
  aligned with its heading, sampled on a grid of at most :data:`BOX_GRID_M` (edges included).
* **Depth** of a box point: its Euclidean distance to the union of the drivable pixels' squares
  (pixel edges, not centres).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from scipy.ndimage import distance_transform_edt

from stages.core import labels as L
from stages.core.geometry import CAR_LENGTH_M, CAR_WIDTH_M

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
