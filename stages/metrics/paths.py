"""Path metrics: discrete Frechet distance, average angle difference, length, resampling, turning.

Paths are (N, 2) or (N, 3) float arrays of ``px, py[, theta]`` (pixels, radians).
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True)
def _frechet(p, q):  # noqa: ANN001, ANN202
    # max and min commute with the square root: work on squared distances, take one root.
    n, m = p.shape[0], q.shape[0]
    prev = np.empty(m)
    cur = np.empty(m)
    for i in range(n):
        px, py = p[i, 0], p[i, 1]
        for j in range(m):
            dx = px - q[j, 0]
            dy = py - q[j, 1]
            d = dx * dx + dy * dy
            if i == 0 and j == 0:
                cur[j] = d
            elif i == 0:
                cur[j] = max(cur[j - 1], d)
            elif j == 0:
                cur[j] = max(prev[0], d)
            else:
                cur[j] = max(min(prev[j], prev[j - 1], cur[j - 1]), d)
        prev, cur = cur, prev
    return math.sqrt(prev[m - 1])


@numba.njit(cache=True, parallel=True)
def _frechet_many(pv, po, qv, qo):  # noqa: ANN001, ANN202
    out = np.empty(po.shape[0] - 1)
    for k in numba.prange(po.shape[0] - 1):
        out[k] = _frechet(pv[po[k] : po[k + 1]], qv[qo[k] : qo[k + 1]])
    return out


def frechet_many(ps: list[np.ndarray], qs: list[np.ndarray]) -> np.ndarray:
    """:func:`discrete_frechet` of many curve pairs at once, in parallel (K,) float64."""
    if len(ps) != len(qs):
        raise ValueError("frechet_many needs as many p curves as q curves")
    if not ps:
        return np.zeros(0)
    if any(len(p) == 0 for p in ps) or any(len(q) == 0 for q in qs):
        raise ValueError("frechet_many needs non-empty curves")

    def pack(curves: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        offsets = np.zeros(len(curves) + 1, dtype=np.int64)
        np.cumsum([len(c) for c in curves], out=offsets[1:])
        return np.ascontiguousarray(np.concatenate([np.asarray(c, dtype=np.float64)[:, :2] for c in curves])), offsets

    return _frechet_many(*pack(ps), *pack(qs))


def discrete_frechet(p: np.ndarray, q: np.ndarray) -> float:
    """Exact discrete Frechet distance (Eiter & Mannila 1994) between two polylines' vertices.

    Dynamic programme over the (N, M) coupling table, one row at a time (O(N M) time, O(M)
    memory, no recursion). Units are those of the inputs (pixels here).

    Parameters
    ----------
    p
        (N, >=2) vertices; only the first two columns are used.
    q
        (M, >=2) vertices.
    """
    p = np.ascontiguousarray(np.asarray(p, dtype=np.float64)[:, :2])
    q = np.ascontiguousarray(np.asarray(q, dtype=np.float64)[:, :2])
    if len(p) == 0 or len(q) == 0:
        raise ValueError("discrete_frechet needs two non-empty curves")
    return float(_frechet(p, q))


@numba.njit(cache=True)
def _length(xy):  # noqa: ANN001, ANN202
    total = 0.0
    for i in range(1, xy.shape[0]):
        total += math.hypot(xy[i, 0] - xy[i - 1, 0], xy[i, 1] - xy[i - 1, 1])
    return total


def path_length(path: np.ndarray) -> float:
    """Sum of node-to-node L2 distances (pixels)."""
    path = np.asarray(path, dtype=np.float64)
    if len(path) < 2:
        return 0.0
    return float(_length(np.ascontiguousarray(path[:, :2])))


@numba.njit(cache=True)
def _resample_xy(xy, spacing):  # noqa: ANN001, ANN202
    n = xy.shape[0]
    s = np.zeros(n)
    for i in range(1, n):
        s[i] = s[i - 1] + math.hypot(xy[i, 0] - xy[i - 1, 0], xy[i, 1] - xy[i - 1, 1])
    total = s[n - 1]
    k = int(math.floor(total / spacing))  # samples at 0, spacing, ..., k * spacing
    out = np.empty((k + 1 + (1 if total - k * spacing > 1e-9 else 0), 2))  # and the end
    j = 0
    for i in range(out.shape[0]):
        t = min(i * spacing, total)
        while j < n - 2 and s[j + 1] < t:
            j += 1
        seg = s[j + 1] - s[j]
        a = (t - s[j]) / seg if seg > 0 else 0.0
        out[i, 0] = xy[j, 0] + a * (xy[j + 1, 0] - xy[j, 0])
        out[i, 1] = xy[j, 1] + a * (xy[j + 1, 1] - xy[j, 1])
    return out


def resample_xy(path: np.ndarray, spacing: float = 1.0) -> np.ndarray:
    """Positions (K, 2) every ``spacing`` along a path (N, >=2), both ends kept (compiled)."""
    xy = np.ascontiguousarray(np.asarray(path, dtype=np.float64)[:, :2])
    if len(xy) < 2 or path_length(xy) <= 0:
        return xy[:1].copy()
    return _resample_xy(xy, float(spacing))


def average_angle_difference(path: np.ndarray, gt_path: np.ndarray) -> float:
    """The paper's Eq. 5: mean over the path's nodes of |theta - theta_gt| (degrees, wrapped),
    theta_gt being the heading of the xy-closest GT node.

    Parameters
    ----------
    path
        (N, 3) px, py, theta (rad).
    gt_path
        (M, 3) px, py, theta (rad).
    """
    path = np.ascontiguousarray(np.asarray(path, dtype=np.float64))
    gt = np.ascontiguousarray(np.asarray(gt_path, dtype=np.float64))
    if len(path) == 0 or len(gt) == 0:
        raise ValueError("average_angle_difference needs two non-empty paths")
    return float(_aad(path, gt))


@numba.njit(cache=True)
def _aad(path, gt):  # noqa: ANN001, ANN202
    total = 0.0
    for i in range(path.shape[0]):
        best, k = np.inf, 0
        for j in range(gt.shape[0]):
            d = (path[i, 0] - gt[j, 0]) ** 2 + (path[i, 1] - gt[j, 1]) ** 2
            if d < best:
                best, k = d, j
        diff = math.degrees(path[i, 2] - gt[k, 2])
        total += abs((diff + 180.0) % 360.0 - 180.0)
    return total / path.shape[0]


def heading_change_deg(path: np.ndarray) -> float:
    """Net heading change from the first to the last node (degrees, CCW positive = left)."""
    path = np.asarray(path, dtype=np.float64)
    if len(path) < 2:
        return 0.0
    return float(np.degrees(_net_turn(np.ascontiguousarray(path[:, 2]))))


@numba.njit(cache=True)
def _net_turn(th):  # noqa: ANN001, ANN202
    total = 0.0
    for i in range(1, th.shape[0]):
        d = th[i] - th[i - 1]
        total += (d + math.pi) % (2.0 * math.pi) - math.pi
    return total
