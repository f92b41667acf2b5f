"""The town as rasters a closed loop can query fast: what is on top, where a car may drive, what
it would hit.

Everything here is a raster on the scene's ground grid (``Scene.ground``: ``ground_res_m``, 0.1 m
in the towns, row 0 southmost), built once per town:

* **top** (label and height): the scene's GT rule of :mod:`stages.sim.scene_gt` at each cell,
  the highest surface (box, cylinder or sphere top; vegetation and sky left out), else the ground's
  class. It is pose-independent, so the scene's GT BEV at any pose is a lookup
  (:meth:`SceneRaster.gt_bev`); :func:`~stages.sim.scene_gt.scene_gt_bev` stays the exact
  reference and a test holds the two together.
* **off-road depth** (m, clipped at :data:`DEPTH_CLIP_M`): the distance of a cell to the nearest
  road cell of the ground (``ROAD``, the yardstick's drivable class), 0 on the road. Parked cars
  stand on road: they are obstacles, not off-road.
* **obstacles** (label, 0 = none): every primitive, of any class, whose vertical extent meets the
  car's body, :data:`BODY_Z_M` above the ground: a wall, a hedge, a parked car, a pole, a tree
  trunk; not a sign plate 2.5 m up. A sphere (a canopy) counts where it reaches below the body's
  top, with its slice at that height.

A pose's box (:data:`~stages.core.geometry.CAR_LENGTH_M` x :data:`~stages.core.geometry.CAR_WIDTH_M`,
centred on the pose) is sampled every :data:`BOX_GRID_M`, edges included, and looked up. Cells are
0.1 m, so a depth is known to within 0.07 m and a pole of 0.1 m radius covers at least one cell
under any box grid point spacing of 0.1 m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stages.core import labels as L
from stages.core.distance import euclidean_distance_px
from stages.core.geometry import CAR_LENGTH_M, CAR_WIDTH_M, BevGeometry
from stages.sim.scene_gt import pixel_samples_world
from stages.synth.town import Scene

#: The car's body above the ground (m): what a primitive must reach into to be hit.
BODY_Z_M = (0.15, 1.6)
#: Off-road depths beyond this are stored as this (m): only "more than the tolerance" matters.
DEPTH_CLIP_M = 2.5
#: Spacing of the points sampled in the car's box (m).
BOX_GRID_M = 0.1

_DROPPED = np.zeros(256, bool)
_DROPPED[list(L.DROPPED_AT_RENDER)] = True


def box_offsets_m(length_m: float = CAR_LENGTH_M, width_m: float = CAR_WIDTH_M,
                  grid_m: float = BOX_GRID_M) -> np.ndarray:  # fmt: skip
    """(P, 2) points of a box centred at the origin, heading +x, every ``grid_m`` or less, edges included."""
    u = np.linspace(-length_m / 2, length_m / 2, int(math.ceil(length_m / grid_m)) + 1)
    v = np.linspace(-width_m / 2, width_m / 2, int(math.ceil(width_m / grid_m)) + 1)
    uu, vv = np.meshgrid(u, v)
    return np.stack([uu.ravel(), vv.ravel()], axis=1)


@dataclass(frozen=True)
class BoxCheck:
    """What a car's box at each of K poses meets: its deepest point past the road (m) and the
    label of the first obstacle it overlaps (0: none)."""

    depth_m: np.ndarray  # (K,) float32
    obstacle: np.ndarray  # (K,) uint8 KITTI-360 id


@dataclass(frozen=True)
class SceneRaster:
    """The rasters of the module docstring, on the ground grid of one scene."""

    top_label: np.ndarray  # (H, W) uint8
    top_z: np.ndarray  # (H, W) float32, -inf where only vegetation or sky would be on top
    depth_cm: np.ndarray  # (H, W) uint8: off-road depth in cm, clipped
    obstacle: np.ndarray  # (H, W) uint8 label of what the body would hit, 0 = nothing
    origin: tuple[float, float]
    res_m: float

    @classmethod
    def of(cls, scene: Scene) -> SceneRaster:
        """Rasterise ``scene`` (a few seconds for a 570 m town at 0.1 m)."""
        res, (ox, oy) = float(scene.ground_res_m), (float(scene.ground_origin[0]), float(scene.ground_origin[1]))
        label = scene.ground.copy()
        label[_DROPPED[label]] = L.UNLABELED
        top = np.where(label == L.UNLABELED, -np.inf, 0.0).astype(np.float32)
        obstacle = np.zeros(label.shape, np.uint8)
        h, w = label.shape

        def window(cx: float, cy: float, r: float) -> tuple[slice, slice, np.ndarray, np.ndarray] | None:
            c0, c1 = max(0, int((cx - r - ox) / res)), min(w, int((cx + r - ox) / res) + 2)
            r0, r1 = max(0, int((cy - r - oy) / res)), min(h, int((cy + r - oy) / res) + 2)
            if c0 >= c1 or r0 >= r1:
                return None
            xs = ox + (np.arange(c0, c1) + 0.5) * res
            ys = oy + (np.arange(r0, r1) + 0.5) * res
            return slice(r0, r1), slice(c0, c1), xs[None, :], ys[:, None]

        def paint(rs: slice, cs: slice, inside: np.ndarray, z_top: float, lab: int, body: bool) -> None:
            if not _DROPPED[lab]:
                t, lb = top[rs, cs], label[rs, cs]
                hit = inside & (z_top > t)
                t[hit], lb[hit] = z_top, lab
            if body:
                ob = obstacle[rs, cs]
                ob[inside & (ob == 0)] = lab

        z_lo, z_hi = BODY_Z_M
        for b, lab in zip(scene.boxes, scene.box_labels, strict=True):
            cx, cy, c, s, hl, hw, z0, z1 = (float(v) for v in b[:8])
            win = window(cx, cy, math.hypot(hl, hw))
            if win is None:
                continue
            rs, cs, xs, ys = win
            u, v = (xs - cx) * c + (ys - cy) * s, -(xs - cx) * s + (ys - cy) * c
            paint(rs, cs, (np.abs(u) <= hl) & (np.abs(v) <= hw), z1, int(lab), z0 < z_hi and z1 > z_lo)
        for cyl, lab in zip(scene.cylinders, scene.cylinder_labels, strict=True):
            cx, cy, r, z0, z1 = (float(v) for v in cyl[:5])
            win = window(cx, cy, r)
            if win is None:
                continue
            rs, cs, xs, ys = win
            paint(rs, cs, np.hypot(xs - cx, ys - cy) <= r, z1, int(lab), z0 < z_hi and z1 > z_lo)
        for sp, lab in zip(scene.spheres, scene.sphere_labels, strict=True):
            cx, cy, cz, r = (float(v) for v in sp[:4])
            win = window(cx, cy, r)
            if win is None:
                continue
            rs, cs, xs, ys = win
            d = np.hypot(xs - cx, ys - cy)
            paint(rs, cs, d <= r, cz + r, int(lab), False)
            if cz - r < z_hi:  # a low sphere: its slice at the body's top (or its equator below it)
                dz = max(0.0, cz - z_hi)
                r_body = math.sqrt(max(r * r - dz * dz, 0.0))
                ob = obstacle[rs, cs]
                ob[(d <= r_body) & (ob == 0)] = lab
        off_road = scene.ground != L.ROAD
        depth = euclidean_distance_px(off_road) * res if (~off_road).any() else np.full(label.shape, np.inf)
        depth_cm = np.round(np.minimum(depth, DEPTH_CLIP_M) * 100).astype(np.uint8)
        return cls(label, top, depth_cm, obstacle, (ox, oy), res)

    def cells(self, x_m: np.ndarray, y_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(row, col, inside) of world points (any shape); outside the raster: row = col = 0."""
        h, w = self.top_label.shape
        c = np.floor((np.asarray(x_m) - self.origin[0]) / self.res_m).astype(np.int64)
        r = np.floor((np.asarray(y_m) - self.origin[1]) / self.res_m).astype(np.int64)
        inside = (r >= 0) & (r < h) & (c >= 0) & (c < w)
        return np.where(inside, r, 0), np.where(inside, c, 0), inside

    def check_boxes(self, poses: np.ndarray, offsets_m: np.ndarray | None = None) -> BoxCheck:
        """The car's box at poses (K, 3) ``x_m, y_m, heading_rad`` against the road and the obstacles.
        Off the raster counts as off-road by :data:`DEPTH_CLIP_M` and free of obstacles."""
        p = np.asarray(poses, np.float64).reshape(-1, 3)
        off = box_offsets_m() if offsets_m is None else offsets_m
        c, s = np.cos(p[:, 2])[:, None], np.sin(p[:, 2])[:, None]
        x = p[:, 0:1] + c * off[None, :, 0] - s * off[None, :, 1]
        y = p[:, 1:2] + s * off[None, :, 0] + c * off[None, :, 1]
        r, col, inside = self.cells(x, y)
        depth = np.where(inside, self.depth_cm[r, col] / 100.0, DEPTH_CLIP_M).max(axis=1).astype(np.float32)
        hit = np.where(inside, self.obstacle[r, col], 0)
        first = np.argmax(hit > 0, axis=1)
        return BoxCheck(depth, hit[np.arange(len(p)), first].astype(np.uint8))

    def gt_bev(self, world_from_ego: np.ndarray, geom: BevGeometry, per_side: int = 3) -> np.ndarray:
        """(H, W) uint8 KITTI-360 ids: :func:`~stages.sim.scene_gt.scene_gt_bev` by lookup (the
        highest of the pixel's ``per_side`` ** 2 samples' top surfaces)."""
        wx, wy = pixel_samples_world(world_from_ego, geom, per_side)
        r, c, inside = self.cells(wx, wy)
        lab = np.where(inside, self.top_label[r, c], L.TERRAIN).astype(np.uint8)
        z = np.where(inside, self.top_z[r, c], 0.0)
        best = np.argmax(z, axis=-1)
        return np.take_along_axis(lab, best[..., None], axis=-1)[..., 0]
