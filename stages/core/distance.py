"""Euclidean distance transform of a mask: scipy's numbers at OpenCV's speed.

The planner's safe sets, its clearance cost and the calibration's distance bands all take the
distance from each pixel to the nearest background pixel. :func:`scipy.ndimage.distance_transform_edt`
gives it in float64; OpenCV's ``DIST_MASK_PRECISE`` transform (Felzenszwalb and Huttenlocher's
exact algorithm) gives the same distances 6-7x faster, rounded to float32. Every distance on the
pixel grid is the square root of a whole number ``n = dx**2 + dy**2``; a correctly rounded
float32 root keeps ``d**2`` within ``n * 2**-23`` of ``n``, under 0.5 for any image side up to
:data:`MAX_SIDE_PX` (``n <= 2 * side**2``), so ``sqrt(rint(d32**2))`` is scipy's float64 value
bit for bit: a threshold such as ``clearance >= margin_px`` decides every pixel as
before (``tests/test_distance.py`` checks it against scipy).
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.ndimage import distance_transform_edt

#: Larger masks go to scipy: beyond it float32's root no longer pins down ``n`` (module docstring).
MAX_SIDE_PX = 1024


def euclidean_distance_px(mask: np.ndarray) -> np.ndarray:
    """(H, W) float64: distance (px) from each pixel of ``mask`` (H, W) bool to the nearest
    False pixel, 0 on False pixels; :func:`scipy.ndimage.distance_transform_edt`'s result.

    A mask without a False pixel has no defined distance; scipy's own answer (the distance to a
    point just outside the first row) is returned for it, so callers see no change there either.
    """
    m = np.asarray(mask, dtype=bool)
    if m.ndim != 2 or m.all() or max(m.shape) > MAX_SIDE_PX:
        return np.asarray(distance_transform_edt(m), dtype=np.float64)
    d32 = cv2.distanceTransform(m.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    d = d32.astype(np.float64)
    return np.sqrt(np.rint(d * d))


def nearest_within(mask: np.ndarray, rows: np.ndarray, cols: np.ndarray, within_px: float) -> tuple[np.ndarray, ...]:
    """For each query pixel ``(rows[i], cols[i])``: its distance (px, float64) to the nearest True
    pixel of ``mask`` (H, W) bool, and that pixel's row and column, where it lies within
    ``within_px``; distance ``inf`` and row, column -1 where none does.

    Each query looks only at the square of ``ceil(within_px) + 2`` px around it, which holds every
    pixel at least as near as one within ``within_px``, so the answer is what
    ``distance_transform_edt(~mask, return_indices=True)`` of the whole image gives there, ties
    included (``tests/test_distance.py``), at a few queries' cost instead of the image's.
    """
    m = np.asarray(mask, dtype=bool)
    k = int(np.ceil(within_px)) + 2
    n = len(rows)
    dist, near_r, near_c = np.full(n, np.inf), np.full(n, -1), np.full(n, -1)
    for i, (r, c) in enumerate(zip(np.asarray(rows, int), np.asarray(cols, int), strict=True)):
        r0, c0 = max(r - k, 0), max(c - k, 0)
        win = ~m[r0 : r + k + 1, c0 : c + k + 1]
        if win.all():
            continue
        d, (wr, wc) = distance_transform_edt(win, return_indices=True)
        if d[r - r0, c - c0] <= within_px:
            dist[i], near_r[i], near_c[i] = d[r - r0, c - c0], wr[r - r0, c - c0] + r0, wc[r - r0, c - c0] + c0
    return dist, near_r, near_c
