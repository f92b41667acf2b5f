"""BEV geometry: the one place that converts between the ego frame and image pixels.

Conventions (docs/artifacts.md, "BEV geometry"):

* ego frame: metres, +x forward, +y left, +z up, origin at the lidar;
* image: ``(row, col)`` indexing; continuous pixel coordinates ``(px, py)`` with
  ``px = col`` and ``py = row`` at pixel centres (scikit-image's convention);
* heading-up: ego +x points up the image (decreasing row), ego +y points left;
* the ego sits at ``ego_px = (size_px / 2, size_px / 2)`` (px, py);
* planner angles ``theta`` are radians, 0 = image right (+col), counter-clockwise
  positive as seen on screen, so the ego heading is ``theta = pi / 2``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: The car (m): a mid-size car's box, the footprint the yardstick checks and the planner covers.
CAR_LENGTH_M = 4.5
CAR_WIDTH_M = 1.9
#: Half the width of the car whose swept footprint the zero-tolerance safety check and the
#: speckle size use (m): a 2 m wide car.
CAR_HALF_WIDTH_M = 1.0

ORIENTATION = "heading-up"


@dataclass(frozen=True)
class BevGeometry:
    """A square ego-centred, heading-up BEV window.

    Attributes
    ----------
    size_px
        image side in pixels (H = W = size_px).
    m_per_px
        metres per pixel.
    """

    size_px: int = 256
    m_per_px: float = 0.4

    def __post_init__(self) -> None:
        if self.size_px < 8 or self.size_px > 8192:
            raise ValueError(f"size_px must be in 8..8192, got {self.size_px}")
        if not (0.01 <= self.m_per_px <= 10.0):
            raise ValueError(f"m_per_px must be in 0.01..10, got {self.m_per_px}")

    @property
    def ego_px(self) -> tuple[float, float]:
        """Ego position in continuous pixel coordinates (px, py)."""
        return (self.size_px / 2.0, self.size_px / 2.0)

    @property
    def half_extent_m(self) -> float:
        """Half the side of the window in metres."""
        return self.size_px * self.m_per_px / 2.0

    def ego_to_px(self, xy_m: np.ndarray) -> np.ndarray:
        """Ego-frame metres (..., 2) [x fwd, y left] -> continuous pixels (..., 2) [px, py]."""
        xy_m = np.asarray(xy_m, dtype=np.float64)
        cx, cy = self.ego_px
        px = cx - xy_m[..., 1] / self.m_per_px
        py = cy - xy_m[..., 0] / self.m_per_px
        return np.stack([px, py], axis=-1)

    def px_to_ego(self, pxy: np.ndarray) -> np.ndarray:
        """Continuous pixels (..., 2) [px, py] -> ego-frame metres (..., 2) [x fwd, y left]."""
        pxy = np.asarray(pxy, dtype=np.float64)
        cx, cy = self.ego_px
        x = (cy - pxy[..., 1]) * self.m_per_px
        y = (cx - pxy[..., 0]) * self.m_per_px
        return np.stack([x, y], axis=-1)

    def inside(self, pxy: np.ndarray, margin_px: float = 0.0) -> np.ndarray:
        """Whether continuous pixels (..., 2) lie in the image, ``margin_px`` from its border."""
        pxy = np.asarray(pxy, dtype=np.float64)
        lo = -0.5 + margin_px
        hi = self.size_px - 0.5 - margin_px
        return np.all((pxy >= lo) & (pxy <= hi), axis=-1)

    def attrs(self) -> dict[str, object]:
        """The BEV attributes every artifact carries (docs/artifacts.md)."""
        return {
            "m_per_px": float(self.m_per_px),
            "size_px": int(self.size_px),
            "ego_px": np.asarray(self.ego_px, dtype=np.float64),
            "orientation": ORIENTATION,
        }


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap radians to [-pi, pi)."""
    return (np.asarray(a) + math.pi) % (2.0 * math.pi) - math.pi


def yaw_of(rotation: np.ndarray) -> np.ndarray:
    """Yaw (rad, about world +z) of the x axis of rotation matrices (..., 3, 3)."""
    rotation = np.asarray(rotation)
    return np.arctan2(rotation[..., 1, 0], rotation[..., 0, 0])


def ego_from_sensor(world_from_sensor: np.ndarray) -> np.ndarray:
    """Level ego frames from sensor poses: keep position and yaw, drop roll and pitch.

    Parameters
    ----------
    world_from_sensor
        (..., 4, 4) float rigid transforms (sensor +x = forward, +z = up).

    Returns
    -------
    (..., 4, 4) float64 world_from_ego transforms, rotation about world +z only.
    """
    t = np.asarray(world_from_sensor, dtype=np.float64)
    yaw = yaw_of(t[..., :3, :3])
    out = np.zeros(t.shape, dtype=np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    out[..., 0, 0] = c
    out[..., 0, 1] = -s
    out[..., 1, 0] = s
    out[..., 1, 1] = c
    out[..., 2, 2] = 1.0
    out[..., 3, 3] = 1.0
    out[..., :3, 3] = t[..., :3, 3]
    return out


def transform_points(t: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    """Apply a 4x4 rigid transform to points (N, 3); returns float64 (N, 3)."""
    t = np.asarray(t, dtype=np.float64)
    xyz = np.asarray(xyz, dtype=np.float64)
    return xyz @ t[:3, :3].T + t[:3, 3]


def invert_rigid(t: np.ndarray) -> np.ndarray:
    """Inverse of 4x4 rigid transforms (..., 4, 4)."""
    t = np.asarray(t, dtype=np.float64)
    out = np.zeros_like(t)
    r_t = np.swapaxes(t[..., :3, :3], -1, -2)
    out[..., :3, :3] = r_t
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", r_t, t[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def resample_path(path: np.ndarray, spacing: float) -> np.ndarray:
    """Poses every ``spacing`` along a path, both ends kept.

    Parameters
    ----------
    path : (N, 3) float
        ``x, y, theta`` (any length unit, radians); consecutive headings may wrap.
    spacing : float
        Distance between output poses, in the unit of ``x, y``.

    Returns
    -------
    (K, 3) float64
        Positions interpolated along the arc length, headings interpolated unwrapped (so
        they may leave [-pi, pi)). A path of zero length gives its first pose alone.
    """
    path = np.asarray(path, dtype=np.float64).reshape(-1, 3)
    if len(path) < 2:
        return path.copy()
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path[:, :2], axis=0).T))])
    if s[-1] <= 0:
        return path[:1].copy()
    q = np.arange(0.0, s[-1], spacing)
    if s[-1] - q[-1] > 1e-9:
        q = np.append(q, s[-1])
    th = np.unwrap(path[:, 2])
    return np.stack([np.interp(q, s, path[:, 0]), np.interp(q, s, path[:, 1]), np.interp(q, s, th)], axis=1)


def path_to_other_frame(path: np.ndarray, geom: BevGeometry, other_from_this: np.ndarray) -> np.ndarray:
    """A planner path (K, 3) ``px, py, theta`` of one frame's BEV, in another frame's BEV.

    Parameters
    ----------
    path : (K, 3) float
        Pixels and radians in this frame's image.
    geom : BevGeometry
        The window both frames share.
    other_from_this : (4, 4) float
        The rigid transform from this frame's level ego frame to the other's
        (``inv(world_from_other) @ world_from_this``).

    Returns
    -------
    (K, 3) float64
        The same poses in the other frame's image (theta shifted by the yaw change).
    """
    path = np.asarray(path, dtype=np.float64).reshape(-1, 3)
    ego = geom.px_to_ego(path[:, :2])
    moved = transform_points(other_from_this, np.c_[ego, np.zeros(len(ego))])[:, :2]
    dyaw = math.atan2(other_from_this[1, 0], other_from_this[0, 0])
    return np.c_[geom.ego_to_px(moved), wrap_angle(path[:, 2] + dyaw)]
