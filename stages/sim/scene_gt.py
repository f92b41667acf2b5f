"""Ground truth of a closed loop, rasterised from the town's scene at the car's pose.

The frames' GT is the BEV of the aggregated lidar map of the logged route: a pixel takes the
class of its highest point, leaving out vegetation and sky (``stages.render.bev``), and is
unknown where no ray of the log reached. The scene knows every surface, so here each pixel
takes the class of the highest surface over it under the same rule. That is the top of
a box (building, car, wall), of a cylinder (pole) or of a sphere, vegetation and sky left out,
and otherwise the ground raster's class (terrain off the raster, as the ray caster has it).
Nothing is unknown. Where the frames' GT knows a pixel, the two agree
(``tests/test_sim_sensor.py``).
"""

from __future__ import annotations

import numpy as np

from stages.core import labels as L
from stages.core.geometry import BevGeometry
from stages.synth.town import Scene

_DROPPED = np.zeros(256, bool)
_DROPPED[list(L.DROPPED_AT_RENDER)] = True


def pixel_samples_world(world_from_ego: np.ndarray, geom: BevGeometry, per_side: int) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, per_side ** 2) world x and y (m) of points spread evenly over each BEV pixel, for
    the level ego pose (4, 4)."""
    n = geom.size_px
    cx, cy = geom.ego_px
    offs = (np.arange(per_side) + 0.5) / per_side - 0.5
    du, dv = (a.ravel() for a in np.meshgrid(offs, offs))
    rows, cols = np.mgrid[0:n, 0:n].astype(np.float64)
    fwd = (cy - rows[..., None] - dv) * geom.m_per_px
    left = (cx - cols[..., None] - du) * geom.m_per_px
    t = np.asarray(world_from_ego, np.float64)
    return t[0, 3] + t[0, 0] * fwd + t[0, 1] * left, t[1, 3] + t[1, 0] * fwd + t[1, 1] * left


def scene_gt_bev(scene: Scene, world_from_ego: np.ndarray, geom: BevGeometry, per_side: int = 3) -> np.ndarray:
    """(H, W) uint8 KITTI-360 ids: the scene's top surface over each pixel (module docstring),
    sought at ``per_side`` x ``per_side`` points of the pixel, as a lidar point anywhere in the
    pixel would count in the frames' GT."""
    wx, wy = pixel_samples_world(world_from_ego, geom, per_side)
    gh, gw = scene.ground.shape
    gx = np.floor((wx - scene.ground_origin[0]) / scene.ground_res_m).astype(np.int64)
    gy = np.floor((wy - scene.ground_origin[1]) / scene.ground_res_m).astype(np.int64)
    on = (gx >= 0) & (gx < gw) & (gy >= 0) & (gy < gh)
    out = np.full(wx.shape, L.TERRAIN, np.uint8)
    out[on] = scene.ground[gy[on], gx[on]]
    out[_DROPPED[out]] = L.UNLABELED
    top = np.where(out == L.UNLABELED, -np.inf, 0.0)
    reach = geom.half_extent_m * np.sqrt(2.0)
    ox, oy = float(world_from_ego[0, 3]), float(world_from_ego[1, 3])

    def paint(inside: np.ndarray, z_top: float, label: int) -> None:
        hit = inside & (z_top > top)
        top[hit] = z_top
        out[hit] = label

    for b, lab in zip(scene.boxes, scene.box_labels, strict=True):
        cx_, cy_, c, s, hl, hw, _z0, z1 = (float(v) for v in b[:8])
        if _DROPPED[lab] or np.hypot(cx_ - ox, cy_ - oy) > reach + hl + hw:
            continue
        u = (wx - cx_) * c + (wy - cy_) * s
        v = -(wx - cx_) * s + (wy - cy_) * c
        paint((np.abs(u) <= hl) & (np.abs(v) <= hw), z1, int(lab))
    for cyl, lab in zip(scene.cylinders, scene.cylinder_labels, strict=True):
        cx_, cy_, r, _z0, z1 = (float(v) for v in cyl[:5])
        if _DROPPED[lab] or np.hypot(cx_ - ox, cy_ - oy) > reach + r:
            continue
        paint(np.hypot(wx - cx_, wy - cy_) <= r, z1, int(lab))
    for sp, lab in zip(scene.spheres, scene.sphere_labels, strict=True):
        cx_, cy_, cz, r = (float(v) for v in sp[:4])
        if _DROPPED[lab] or np.hypot(cx_ - ox, cy_ - oy) > reach + r:
            continue
        paint(np.hypot(wx - cx_, wy - cy_) <= r, cz + r, int(lab))
    best = np.argmax(top, axis=-1)  # the highest surface among the pixel's points
    return np.take_along_axis(out, best[..., None], axis=-1)[..., 0]
