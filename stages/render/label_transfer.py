"""Label raw scan points from the aggregated static map (the paper's label projection).

KITTI-360 scans carry no labels. Each scan point takes the label of its nearest aggregated
point in the world frame if that point is within ``radius_m``, else it stays unlabeled (0).

Consecutive static windows overlap and hold the same surfaces, so a point whose match in
the first map (the window covering the frame) is already within ``settled_m`` (half the
default radius) is not looked up in the others.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree


def nearest_labels(
    query_xyz: np.ndarray,
    trees: Sequence[cKDTree],
    tree_labels: Sequence[np.ndarray],
    radius_m: float,
    settled_m: float = 0.25,
) -> np.ndarray:
    """Label of the nearest point over several maps (static windows), within ``radius_m``.

    Parameters
    ----------
    query_xyz
        (N, 3) float world coordinates, metres.
    trees
        a k-d tree per map.
    tree_labels
        (M_i,) uint8 labels of each tree's points.
    radius_m
        the distance threshold.
    settled_m
        matches this close in an earlier map are final.

    Returns
    -------
    (N,) uint8 labels, 0 where no map point lies within ``radius_m``.
    """
    n = len(query_xyz)
    best_d = np.full(n, np.inf)
    out = np.zeros(n, dtype=np.uint8)
    todo = np.arange(n)
    for tree, labels in zip(trees, tree_labels, strict=True):
        if len(todo) == 0:
            break
        d, i = tree.query(query_xyz[todo], k=1, distance_upper_bound=radius_m)
        better = d < best_d[todo]
        idx = todo[better]
        best_d[idx] = d[better]
        out[idx] = labels[i[better]]
        todo = todo[best_d[todo] > settled_m]
    return out
