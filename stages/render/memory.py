"""Scan memory: the scans of about the last second, carried by the car's own odometry into the
current ego frame, fill what the current scan does not see.

A lidar on the roof sees nothing within its minimum range (the blind ring around the car), and
a parked car hides the kerb behind it until the car has passed. A moment ago the car saw both.
:class:`ScanMemory` keeps one remembered BEV and the age of each of its pixels; at every scan:

1. the remembered BEV is carried into the new ego frame: each pixel centre of the new frame is
   moved by ``prev_from_now = inv(world_from_ego_prev) @ world_from_ego_now`` (the odometry;
   the level ego frames of :func:`~stages.core.geometry.ego_from_sensor`) and takes the label of
   the remembered pixel it lands in (nearest neighbour), its age grown by the time since;
2. the fused BEV is the new scan where it saw something (a label other than 0), else the
   remembered label while its age is at most ``window_s``;
3. a seen obstacle stays one: where the memory holds an obstacle class
   (:data:`~stages.core.labels.IS_OBSTACLE`) within the window and the new scan says something
   that is not an obstacle, the obstacle is kept, with its age. Memory never paints road over
   what was seen as an obstacle;
4. the fused BEV, with age 0 where the new scan saw, is what is remembered.

Pure numpy on (H, W) uint8 KITTI-360 ids; no file knows of it. ``occplan sim`` and ``occplan
drive`` take ``--scan-memory-s`` (0: off, the default).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from stages.core import labels as L
from stages.core.geometry import BevGeometry

#: About one second of scans (s): a car at 8 m/s has moved 8 m, past its 2.5 m blind ring.
DEFAULT_WINDOW_S = 1.0
#: KITTI-360's lidar rate (Hz): a frame id's time in a log.
FRAME_RATE_HZ = 10.0
#: A gap of more than this many frame ids starts the memory (and a log replay's plan) again.
MAX_GAP_FRAMES = 3


@functools.lru_cache(maxsize=4)
def _pixel_centres_ego(geom: BevGeometry) -> np.ndarray:
    """(H * W, 2) the ego-frame metres of every pixel centre, row by row (read-only)."""
    n = geom.size_px
    ys, xs = np.mgrid[0:n, 0:n]
    out = geom.px_to_ego(np.stack([xs.ravel(), ys.ravel()], axis=1).astype(np.float64))
    out.flags.writeable = False
    return out


def carry_bev(bev: np.ndarray, age_s: np.ndarray, prev_from_now: np.ndarray,
              geom: BevGeometry) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """(labels (H, W) uint8, ages (H, W) float32) of a remembered BEV seen from the new ego pose:
    each new pixel takes the remembered pixel its centre lands in (``prev_from_now`` (4, 4), the
    previous ego frame from the new one); 0 and an infinite age where it lands outside."""
    n = geom.size_px
    ego_now = _pixel_centres_ego(geom)
    t = np.asarray(prev_from_now, np.float64)
    ego_prev = ego_now @ t[:2, :2].T + t[:2, 3]
    px = geom.ego_to_px(ego_prev)
    c = np.floor(px[:, 0] + 0.5).astype(np.int64)
    r = np.floor(px[:, 1] + 0.5).astype(np.int64)
    inside = (r >= 0) & (r < n) & (c >= 0) & (c < n)
    labels = np.zeros(n * n, np.uint8)
    ages = np.full(n * n, np.inf, np.float32)
    labels[inside] = bev[r[inside], c[inside]]
    ages[inside] = age_s[r[inside], c[inside]]
    return labels.reshape(n, n), ages.reshape(n, n)


def fuse_scan(scan: np.ndarray, remembered: np.ndarray, age_s: np.ndarray,
              window_s: float) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """(fused labels, their ages) of a scan (H, W) and the memory carried into its frame (steps
    2-4 of the module docstring)."""
    fresh = age_s <= window_s
    seen = scan != L.UNLABELED
    fused = np.where(seen, scan, np.where(fresh, remembered, L.UNLABELED)).astype(np.uint8)
    age = np.where(seen, 0.0, np.where(fresh, age_s, np.inf)).astype(np.float32)
    sticky = fresh & L.IS_OBSTACLE[remembered] & seen & ~L.IS_OBSTACLE[scan]
    fused[sticky] = remembered[sticky]
    age[sticky] = age_s[sticky]
    return fused, age


@dataclass
class ScanMemory:
    """The memory of one drive (module docstring); :meth:`update` at every scan, in order."""

    geom: BevGeometry
    window_s: float = DEFAULT_WINDOW_S
    _labels: np.ndarray | None = field(default=None, repr=False)
    _age: np.ndarray | None = field(default=None, repr=False)
    _world_from_ego: np.ndarray | None = field(default=None, repr=False)
    _t_s: float = 0.0

    def reset(self) -> None:
        """Forget everything (a new drive, or a jump in one)."""
        self._labels = self._age = self._world_from_ego = None

    def update(self, scan: np.ndarray, world_from_ego: np.ndarray, t_s: float) -> np.ndarray:
        """(H, W) uint8: the scan (H, W) at pose ``world_from_ego`` (4, 4) and time ``t_s`` (s),
        filled from memory; the memory then holds it."""
        wfe = np.asarray(world_from_ego, np.float64)
        if self._labels is None or self._age is None or self._world_from_ego is None or t_s < self._t_s:
            fused = np.asarray(scan, np.uint8).copy()
            age = np.where(fused != L.UNLABELED, 0.0, np.inf).astype(np.float32)
        else:
            prev_from_now = np.linalg.inv(self._world_from_ego) @ wfe
            carried, carried_age = carry_bev(self._labels, self._age, prev_from_now, self.geom)
            fused, age = fuse_scan(np.asarray(scan, np.uint8), carried, carried_age + (t_s - self._t_s),
                                   self.window_s)  # fmt: skip
        self._labels, self._age, self._world_from_ego, self._t_s = fused, age, wfe, t_s
        return fused
