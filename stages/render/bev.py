"""Rasterise labelled points into a heading-up BEV image: a pixel takes its highest point's class.

Unlabeled points and the classes of :data:`stages.core.labels.DROPPED_AT_RENDER` (vegetation,
sky) are left out, so what lies beneath them shows. The ego frame is level (yaw only), so
world -> ego is a 2D rotation plus a height offset; the compiled kernel applies it while it
rasterises, without building transformed copies of large point clouds.
"""

from __future__ import annotations

import numba
import numpy as np

from stages.core import labels as L
from stages.core.geometry import BevGeometry

_KEEP = np.ones(256, dtype=np.bool_)
_KEEP[L.UNLABELED] = False
_KEEP[list(L.DROPPED_AT_RENDER)] = False


@numba.njit(cache=True)
def _raster(xyz, lab, starts, stops, c, s, tx, ty, tz, inv_m, cx, cy, keep, out, zbuf):  # noqa: ANN202, PLR0913
    size = out.shape[0]
    for k in range(starts.shape[0]):
        _raster_range(xyz, lab, starts[k], stops[k], c, s, tx, ty, tz, inv_m, cx, cy, keep, out, zbuf, size)


@numba.njit(cache=True, inline="always")
def _raster_range(xyz, lab, start, stop, c, s, tx, ty, tz, inv_m, cx, cy, keep, out, zbuf, size):  # noqa: ANN202
    for i in range(start, stop):
        if not keep[lab[i]]:
            continue
        dx = xyz[i, 0] - tx
        dy = xyz[i, 1] - ty
        x = c * dx + s * dy  # ego forward
        y = -s * dx + c * dy  # ego left
        col = int(np.floor(cx - y * inv_m + 0.5))
        row = int(np.floor(cy - x * inv_m + 0.5))
        if 0 <= row < size and 0 <= col < size:
            z = xyz[i, 2] - tz
            if z > zbuf[row, col]:
                zbuf[row, col] = z
                out[row, col] = lab[i]


class BevCanvas:
    """An image being rasterised from one or more point sets around one ego pose.

    Parameters
    ----------
    geom
        the BEV window.
    world_from_ego
        (4, 4) level ego pose; identity when points are already in the ego frame.
    """

    def __init__(self, geom: BevGeometry, world_from_ego: np.ndarray | None = None) -> None:
        self.geom = geom
        t = np.eye(4) if world_from_ego is None else np.asarray(world_from_ego, dtype=np.float64)
        self._c, self._s = float(t[0, 0]), float(t[1, 0])
        self._t = (float(t[0, 3]), float(t[1, 3]), float(t[2, 3]))
        self.image = np.zeros((geom.size_px, geom.size_px), dtype=np.uint8)
        self._zbuf = np.full((geom.size_px, geom.size_px), -np.inf, dtype=np.float64)

    def add(
        self, xyz: np.ndarray, labels: np.ndarray, starts: np.ndarray | None = None, stops: np.ndarray | None = None
    ) -> None:
        """Rasterise points (N, 3) with labels (N,) uint8 into the image.

        ``starts``/``stops`` restrict it to the index ranges ``xyz[starts[k]:stops[k]]``
        (all points when omitted).
        """
        xyz = np.ascontiguousarray(xyz)
        labels = np.ascontiguousarray(labels, dtype=np.uint8)
        if starts is None or stops is None:
            starts, stops = np.zeros(1, np.int64), np.array([len(xyz)], np.int64)
        cx, cy = self.geom.ego_px
        inv_m = 1.0 / self.geom.m_per_px
        args = (self._c, self._s, *self._t, inv_m, cx, cy, _KEEP, self.image, self._zbuf)
        _raster(xyz, labels, np.asarray(starts, np.int64), np.asarray(stops, np.int64), *args)


def bev_from_points(xyz_ego: np.ndarray, labels: np.ndarray, geom: BevGeometry) -> np.ndarray:
    """BEV class image of labelled points.

    Parameters
    ----------
    xyz_ego
        (N, 3) float, metres in the level ego frame (x fwd, y left, z up).
    labels
        (N,) uint8 KITTI-360 ids.
    geom
        the BEV window.

    Returns
    -------
    (size_px, size_px) uint8 KITTI-360 ids; 0 where no point fell (unknown).
    """
    canvas = BevCanvas(geom)
    canvas.add(np.asarray(xyz_ego, dtype=np.float64), labels)
    return canvas.image


@numba.njit(cache=True)
def _first_per_cell(rows, cols, zbin, size, n_bins):  # noqa: ANN202
    seen = np.zeros(size * size * n_bins, np.bool_)
    out = np.empty(rows.shape[0], np.int64)
    k = 0
    for i in range(rows.shape[0]):
        r, c = rows[i], cols[i]
        if 0 <= r < size and 0 <= c < size:
            key = (r * size + c) * n_bins + zbin[i]
            if not seen[key]:
                seen[key] = True
                out[k] = i
                k += 1
    return out[:k]


def one_per_cell(xyz_ego: np.ndarray, geom: BevGeometry, z_bin_m: float = 0.25, z_range_m: float = 16.0) -> np.ndarray:
    """Indices of one point per (BEV pixel, height bin) among the points inside the window.

    Labelling only these representatives gives the same image as labelling every point
    (points that share a pixel and a height bin lie on the same surface) at a fraction of
    the nearest-neighbour queries. Heights are binned from -z_range_m / 4 to
    3 z_range_m / 4 around the ego and clipped beyond.
    """
    pxy = geom.ego_to_px(xyz_ego[:, :2])
    col = np.floor(pxy[:, 0] + 0.5).astype(np.int64)
    row = np.floor(pxy[:, 1] + 0.5).astype(np.int64)
    n_bins = int(z_range_m / z_bin_m)
    zb = np.clip(np.floor((xyz_ego[:, 2] + z_range_m / 4) / z_bin_m).astype(np.int64), 0, n_bins - 1)
    return _first_per_cell(row, col, zb, geom.size_px, n_bins)
