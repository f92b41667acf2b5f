"""Path metrics: discrete Frechet distance, average angle difference, length, resampling, turning.

Paths are (N, 2) or (N, 3) float arrays of ``px, py[, theta]`` (pixels, radians).
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True)
def _frechet(p, q):  # noqa: ANN001, ANN202
    n, m = p.shape[0], q.shape[0]
    prev = np.empty(m)
    cur = np.empty(m)
    for i in range(n):
        for j in range(m):
            d = math.hypot(p[i, 0] - q[j, 0], p[i, 1] - q[j, 1])
            if i == 0 and j == 0:
                cur[j] = d
            elif i == 0:
                cur[j] = max(cur[j - 1], d)
            elif j == 0:
                cur[j] = max(prev[0], d)
            else:
                cur[j] = max(min(prev[j], prev[j - 1], cur[j - 1]), d)
        prev, cur = cur, prev
    return prev[m - 1]


def discrete_frechet(p: np.ndarray, q: np.ndarray) -> float:
    """Exact discrete Frechet distance (Eiter & Mannila 1994) between two polylines' vertices.

    Dynamic programme over the (N, M) coupling table, one row at a time (O(N M) time, O(M)
    memory, no recursion). Units are those of the inputs (pixels here).

    Args:
        p: (N, >=2) vertices; only the first two columns are used.
        q: (M, >=2) vertices.
    """
    p = np.ascontiguousarray(np.asarray(p, dtype=np.float64)[:, :2])
    q = np.ascontiguousarray(np.asarray(q, dtype=np.float64)[:, :2])
    if len(p) == 0 or len(q) == 0:
        raise ValueError("discrete_frechet needs two non-empty curves")
    return float(_frechet(p, q))


def path_length(path: np.ndarray) -> float:
    """Sum of node-to-node L2 distances (pixels)."""
    path = np.asarray(path, dtype=np.float64)
    if len(path) < 2:
        return 0.0
    return float(np.sum(np.hypot(*np.diff(path[:, :2], axis=0).T)))


def resample(path: np.ndarray, spacing: float = 1.0) -> np.ndarray:
    """Resample a path (N, 2 or 3) to even ``spacing`` along its length, keeping both ends.

    Headings (column 2) are interpolated unwrapped. A single point stays a single point.
    """
    path = np.asarray(path, dtype=np.float64)
    if len(path) < 2:
        return path.copy()
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path[:, :2], axis=0).T))])
    if s[-1] <= 0:
        return path[:1].copy()
    q = np.arange(0.0, s[-1], spacing)
    if s[-1] - q[-1] > 1e-9:
        q = np.append(q, s[-1])
    cols = [np.interp(q, s, path[:, 0]), np.interp(q, s, path[:, 1])]
    if path.shape[1] > 2:
        cols.append(np.interp(q, s, np.unwrap(path[:, 2])))
    return np.stack(cols, axis=1)


def wrap_deg(a: np.ndarray) -> np.ndarray:
    """Wrap degrees to [-180, 180)."""
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


def average_angle_difference(path: np.ndarray, gt_path: np.ndarray) -> float:
    """The paper's Eq. 5: mean over the path's nodes of |theta - theta_gt| (degrees, wrapped),
    theta_gt being the heading of the xy-closest GT node.

    Args:
        path: (N, 3) px, py, theta (rad).
        gt_path: (M, 3) px, py, theta (rad).
    """
    path = np.asarray(path, dtype=np.float64)
    gt = np.asarray(gt_path, dtype=np.float64)
    if len(path) == 0 or len(gt) == 0:
        raise ValueError("average_angle_difference needs two non-empty paths")
    d2 = (path[:, None, 0] - gt[None, :, 0]) ** 2 + (path[:, None, 1] - gt[None, :, 1]) ** 2
    nearest = np.argmin(d2, axis=1)
    diff = wrap_deg(np.degrees(path[:, 2] - gt[nearest, 2]))
    return float(np.mean(np.abs(diff)))


def heading_change_deg(path: np.ndarray) -> float:
    """Net heading change from the first to the last node (degrees, CCW positive = left)."""
    path = np.asarray(path, dtype=np.float64)
    if len(path) < 2:
        return 0.0
    return float(np.degrees(np.unwrap(path[:, 2])[-1] - path[0, 2]))


def makes_the_turn(path_change_deg: float, gt_change_deg: float, gt_turn_deg: float = 30.0) -> bool | None:
    """Whether a path already makes the GT path's turn: same direction and at least half of its
    heading change. None when the GT path does not turn (|change| < ``gt_turn_deg``)."""
    if abs(gt_change_deg) < gt_turn_deg:
        return None
    return bool(np.sign(path_change_deg) == np.sign(gt_change_deg) and abs(path_change_deg) >= 0.5 * abs(gt_change_deg))
