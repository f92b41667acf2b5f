"""Non-learned fills of a scan: the floor that tells what learning adds.

``nearest``: every unknown pixel takes the class of the nearest pixel the scan saw, if that
pixel is within ``max_m``; farther pixels stay unknown. Within a few metres this is what
morphological closing of the classes does (it closes the lidar's ring gaps and small
shadows); it cannot invent a side street behind a building, which is what a model must learn.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import distance_transform_edt

from stages.core import labels as L

#: Default reach of the nearest fill (m); chosen on the val split (docs/models.md).
NEAREST_MAX_M = 3.0


def nearest_fill(scan: np.ndarray, m_per_px: float, max_m: float = NEAREST_MAX_M) -> tuple[np.ndarray, np.ndarray]:
    """Fill a scan's unknown pixels with the class of the nearest seen pixel within ``max_m``.

    Parameters
    ----------
    scan : (H, W) uint8
        KITTI-360 ids, 0 = unknown.
    m_per_px : float
        Metres per pixel.
    max_m : float
        Farthest a class is carried (m).

    Returns
    -------
    filled : (H, W) uint8
        KITTI-360 ids.
    road_prob : (H, W) float32
        1 where the filled map is road, else 0 (a fill has no uncertainty to offer).
    """
    known = scan > 0
    if not known.any():
        return scan.copy(), np.zeros(scan.shape, np.float32)
    dist, (rr, cc) = distance_transform_edt(~known, return_indices=True)
    filled = np.where(dist * m_per_px <= max_m, scan[rr, cc], 0).astype(np.uint8)
    return filled, np.isin(filled, L.DEFAULT_FREE_IDS).astype(np.float32)


FILLS = {"nearest": nearest_fill}
