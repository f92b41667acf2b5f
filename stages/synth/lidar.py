"""A simulated Velodyne HDL-64E that ray casts against a :class:`~stages.synth.town.Scene`.

64 beams from +2.0 deg to -24.9 deg (upper block of 32 from +2.0 to -8.33 deg, lower block
of 32 from -8.83 to -24.9 deg, as on the real sensor), a configurable azimuth step, about
120 m range, Gaussian range noise and random dropout. Each ray returns its first hit among
the ground plane, boxes, cylinders and spheres, so occlusion, the ring pattern on the ground
and the loss of density with range come from geometry, not from a rule.

The hot loop is compiled with numba and runs in parallel over azimuth columns. Objects are
found through a uniform 2D grid (cells of ``cell_m``) walked with a DDA along each ray.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from stages.synth.town import Scene


@dataclass(frozen=True)
class LidarConfig:
    """HDL-64E model.

    Attributes
    ----------
    azimuth_res_deg
        azimuth step; 0.1728 deg is the real sensor at 10 Hz (2083 columns).
    max_range_m
        farthest return.
    min_range_m
        returns closer than this are dropped (the car body).
    range_noise_m
        standard deviation of the Gaussian range noise.
    dropout
        probability that a return is lost.
    mount_height_m
        lidar height above the ground (the rig's calibration places the sensor; this records it).
    dead_beams
        indices (0 = top) of beams that return nothing, as a worn sensor's do.
    """

    azimuth_res_deg: float = 0.1728
    max_range_m: float = 120.0
    min_range_m: float = 2.5
    range_noise_m: float = 0.02
    dropout: float = 0.05
    mount_height_m: float = 1.73
    dead_beams: tuple[int, ...] = ()

    def elevations_deg(self) -> np.ndarray:
        """The 64 beam elevations, top to bottom (deg)."""
        return np.concatenate([np.linspace(2.0, -8.33, 32), np.linspace(-8.83, -24.9, 32)])

    def n_azimuth(self) -> int:
        return int(round(360.0 / self.azimuth_res_deg))


@dataclass
class SceneIndex:
    """The scene packed for the compiled ray caster (see :func:`index_scene`)."""

    scene: Scene
    cell_m: float
    grid_origin: np.ndarray  # (2,)
    grid_shape: tuple[int, int]  # (ny, nx)
    cell_start: np.ndarray  # (ny*nx + 1,) int64 CSR offsets
    cell_items: np.ndarray  # (M,) int64: kind * 2**32 + index; kind 0 box, 1 cylinder, 2 sphere


def _footprints(scene: Scene) -> list[tuple[int, int, float, float, float, float]]:
    out = []
    for i, (cx, cy, c, s, hl, hw, _z0, _z1, _room) in enumerate(scene.boxes):
        ex = abs(c) * hl + abs(s) * hw
        ey = abs(s) * hl + abs(c) * hw
        out.append((0, i, cx - ex, cy - ey, cx + ex, cy + ey))
    for i, (cx, cy, r, _z0, _z1) in enumerate(scene.cylinders):
        out.append((1, i, cx - r, cy - r, cx + r, cy + r))
    for i, (cx, cy, _cz, r) in enumerate(scene.spheres):
        out.append((2, i, cx - r, cy - r, cx + r, cy + r))
    return out


def index_scene(scene: Scene, cell_m: float = 4.0) -> SceneIndex:
    """Bucket every primitive into the 2D grid cells its footprint overlaps."""
    h, w = scene.ground.shape
    origin = np.array(scene.ground_origin, dtype=np.float64)
    nx = int(math.ceil(w * scene.ground_res_m / cell_m)) + 1
    ny = int(math.ceil(h * scene.ground_res_m / cell_m)) + 1
    buckets: list[list[int]] = [[] for _ in range(nx * ny)]
    for kind, i, x0, y0, x1, y1 in _footprints(scene):
        c0 = max(0, int((x0 - origin[0]) // cell_m))
        c1 = min(nx - 1, int((x1 - origin[0]) // cell_m))
        r0 = max(0, int((y0 - origin[1]) // cell_m))
        r1 = min(ny - 1, int((y1 - origin[1]) // cell_m))
        for r in range(r0, r1 + 1):
            for c in range(c0, c1 + 1):
                buckets[r * nx + c].append(kind * 2**32 + i)
    start = np.zeros(nx * ny + 1, dtype=np.int64)
    np.cumsum([len(bk) for bk in buckets], out=start[1:])
    items = np.array([it for bk in buckets for it in bk], dtype=np.int64)
    return SceneIndex(scene, cell_m, origin, (ny, nx), start, items)


@numba.njit(cache=True, inline="always")
def _room_depth(u, z, room_m):  # noqa: ANN001, ANN202
    """How far a ray entering a facade at (``u`` along the wall, height ``z``) travels before it
    meets something inside: 0 for wall, else 0.6..``room_m`` m for a window (deterministic in
    the position, so every pose sees the same rooms behind the same windows).

    Windows 1.5 m wide every 2.7 m; the ground floor glazed from 0.7 to 2.5 m (shop fronts),
    upper floors every 3.1 m from 3.2 m, glazed from 0.9 to 2.3 m above the floor.
    """
    bay = math.floor(u / 2.7)
    if u / 2.7 - bay >= 0.55 or z < 0.7:
        return 0.0
    if z >= 2.5:
        if z < 3.2:
            return 0.0
        floor_z = (z - 3.2) % 3.1
        if floor_z < 0.9 or floor_z > 2.3:
            return 0.0
    level = math.floor((z + 0.4) / 3.1)
    h = (np.int64(bay) * np.int64(73856093)) ^ (np.int64(level) * np.int64(19349663))
    h = (h * np.int64(-7046029254386353131)) >> 40
    return 0.6 + (h & 1023) / 1023.0 * (room_m - 0.6)


@numba.njit(cache=True, inline="always")
def _hit_box(ox, oy, oz, dx, dy, dz, b):  # noqa: ANN001, ANN202
    """Distance to an oriented vertical box (slab method); a box with a room depth (column 8,
    buildings) lets rays through its windows into the rooms behind (:func:`_room_depth`)."""
    cx, cy, c, s, hl, hw, z0, z1, room = b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7], b[8]
    lx = (ox - cx) * c + (oy - cy) * s
    ly = -(ox - cx) * s + (oy - cy) * c
    ldx = dx * c + dy * s
    ldy = -dx * s + dy * c
    tmin = -1e30
    tmax = 1e30
    for lo, hi, o, d in ((-hl, hl, lx, ldx), (-hw, hw, ly, ldy), (z0, z1, oz, dz)):
        if abs(d) < 1e-12:
            if o < lo or o > hi:
                return 1e30
        else:
            t1 = (lo - o) / d
            t2 = (hi - o) / d
            if t1 > t2:
                t1, t2 = t2, t1
            tmin = max(tmin, t1)
            tmax = min(tmax, t2)
            if tmin > tmax:
                return 1e30
    if tmin <= 0.0:
        return 1e30
    if room > 0.0:
        ex, ey, ez = lx + tmin * ldx, ly + tmin * ldy, oz + tmin * dz
        if ez < z1 - 1e-6:  # a wall, not the roof: along it, u runs over the other axis
            u = ey + hw if abs(abs(ex) - hl) < abs(abs(ey) - hw) else ex + hl
            extra = _room_depth(u, ez - z0, room)
            if extra > 0.0:
                return min(tmin + extra, tmax - 1e-3)
    return tmin


@numba.njit(cache=True, inline="always")
def _hit_cylinder(ox, oy, oz, dx, dy, dz, cyl):  # noqa: ANN001, ANN202
    cx, cy, r, z0, z1 = cyl[0], cyl[1], cyl[2], cyl[3], cyl[4]
    best = 1e30
    px = ox - cx
    py = oy - cy
    a = dx * dx + dy * dy
    if a > 1e-12:
        bq = px * dx + py * dy
        cq = px * px + py * py - r * r
        disc = bq * bq - a * cq
        if disc >= 0.0:
            t = (-bq - math.sqrt(disc)) / a
            if t > 0.0:
                z = oz + t * dz
                if z0 <= z <= z1:
                    best = t
    if abs(dz) > 1e-12:
        t = (z1 - oz) / dz
        if 0.0 < t < best:
            hx = px + t * dx
            hy = py + t * dy
            if hx * hx + hy * hy <= r * r:
                best = t
    return best


@numba.njit(cache=True, inline="always")
def _hit_sphere(ox, oy, oz, dx, dy, dz, sp):  # noqa: ANN001, ANN202
    px = ox - sp[0]
    py = oy - sp[1]
    pz = oz - sp[2]
    bq = px * dx + py * dy + pz * dz
    cq = px * px + py * py + pz * pz - sp[3] * sp[3]
    disc = bq * bq - cq
    if disc < 0.0:
        return 1e30
    t = -bq - math.sqrt(disc)
    return t if t > 0.0 else 1e30


@numba.njit(cache=True, inline="always")
def _ground_hit(ox, oy, oz, dx, dy, dz, t_best, ground, g_origin, g_res):  # noqa: ANN001, ANN202
    """Distance and label where the ray meets the plane z = 0, if nearer than ``t_best``."""
    if dz >= -1e-9:
        return t_best, np.uint8(0)
    tg = -oz / dz
    if tg >= t_best:
        return t_best, np.uint8(0)
    gh, gw = ground.shape
    gx = int((ox + tg * dx - g_origin[0]) / g_res)
    gy = int((oy + tg * dy - g_origin[1]) / g_res)
    lab = ground[gy, gx] if (0 <= gx < gw and 0 <= gy < gh) else np.uint8(22)
    return tg, lab


@numba.njit(cache=True, inline="always")
def _item_hit(ox, oy, oz, dx, dy, dz, item, boxes, cyls, sph):  # noqa: ANN001, ANN202
    kind = item >> 32
    idx = item & 0xFFFFFFFF
    if kind == 0:
        return _hit_box(ox, oy, oz, dx, dy, dz, boxes[idx])
    if kind == 1:
        return _hit_cylinder(ox, oy, oz, dx, dy, dz, cyls[idx])
    return _hit_sphere(ox, oy, oz, dx, dy, dz, sph[idx])


@numba.njit(cache=True, inline="always")
def _objects_hit(ox, oy, oz, dx, dy, dz, t_best, lab, scene_arrays, grid):  # noqa: ANN001, ANN202
    """The nearest primitive the ray hits before ``t_best``: a DDA walk over the 2D grid cells
    the ray crosses, testing the primitives bucketed in each (:func:`index_scene`)."""
    boxes, box_lab, cyls, cyl_lab, sph, sph_lab = scene_arrays
    cell_m, grid_origin, ny, nx, cell_start, cell_items = grid
    fx = (ox - grid_origin[0]) / cell_m
    fy = (oy - grid_origin[1]) / cell_m
    cx = int(math.floor(fx))
    cy = int(math.floor(fy))
    step_x = 1 if dx > 0 else -1
    step_y = 1 if dy > 0 else -1
    inv_x = abs(cell_m / dx) if abs(dx) > 1e-12 else 1e30
    inv_y = abs(cell_m / dy) if abs(dy) > 1e-12 else 1e30
    t_x = ((cx + 1 - fx) if dx > 0 else (fx - cx)) * inv_x
    t_y = ((cy + 1 - fy) if dy > 0 else (fy - cy)) * inv_y
    if math.sqrt(dx * dx + dy * dy) < 1e-9:  # straight up or down: only the start cell
        t_x = 1e30
        t_y = 1e30
    t_cell = 0.0
    while t_cell < t_best:
        if 0 <= cx < nx and 0 <= cy < ny:
            c = cy * nx + cx
            for k in range(cell_start[c], cell_start[c + 1]):
                item = cell_items[k]
                t = _item_hit(ox, oy, oz, dx, dy, dz, item, boxes, cyls, sph)
                if t < t_best:
                    t_best = t
                    kind, idx = item >> 32, item & 0xFFFFFFFF
                    lab = box_lab[idx] if kind == 0 else (cyl_lab[idx] if kind == 1 else sph_lab[idx])
        elif (cx < 0 and dx <= 0) or (cx >= nx and dx >= 0) or (cy < 0 and dy <= 0) or (cy >= ny and dy >= 0):
            break  # outside the grid and moving away from it
        if t_x < t_y:
            t_cell = t_x
            t_x += inv_x
            cx += step_x
        else:
            t_cell = t_y
            t_y += inv_y
            cy += step_y
    return t_best, lab


@numba.njit(cache=True, parallel=True)
def _cast(origin, rot, elev_rad, n_az, ranges, noise, dropout, seed, scene_arrays, ground, g_origin, g_res, grid,  # noqa: ANN001, ANN202
          intensity):  # fmt: skip
    """Every ray of one scan, in parallel over azimuth columns: the first hit among the ground
    and the primitives, its label, Gaussian range noise, random dropout, and an intensity
    from the class (``intensity[label]``) with noise.

    Returns (n_az, n_el, 4) float32 points x, y, z, intensity in the sensor frame, their
    labels and a validity mask.
    """
    max_range, min_range = ranges
    n_el = elev_rad.shape[0]
    out_xyz = np.empty((n_az, n_el, 4), np.float32)
    out_lab = np.zeros((n_az, n_el), np.uint8)
    out_ok = np.zeros((n_az, n_el), np.bool_)
    ox, oy, oz = origin[0], origin[1], origin[2]
    cos_el, sin_el = np.cos(elev_rad), np.sin(elev_rad)  # once a scan, not once a ray
    for a in numba.prange(n_az):
        np.random.seed(seed * 7919 + a)
        az = 2.0 * math.pi * a / n_az
        cos_az, sin_az = math.cos(az), math.sin(az)
        for e in range(n_el):
            vx, vy, vz = cos_el[e] * cos_az, cos_el[e] * sin_az, sin_el[e]
            dx = rot[0, 0] * vx + rot[0, 1] * vy + rot[0, 2] * vz
            dy = rot[1, 0] * vx + rot[1, 1] * vy + rot[1, 2] * vz
            dz = rot[2, 0] * vx + rot[2, 1] * vy + rot[2, 2] * vz
            t_best, lab = _ground_hit(ox, oy, oz, dx, dy, dz, max_range, ground, g_origin, g_res)
            t_best, lab = _objects_hit(ox, oy, oz, dx, dy, dz, t_best, lab, scene_arrays, grid)
            if t_best >= max_range or t_best < min_range or np.random.random() < dropout:
                continue
            r = t_best + noise * np.random.standard_normal()
            out_xyz[a, e, 0] = vx * r
            out_xyz[a, e, 1] = vy * r
            out_xyz[a, e, 2] = vz * r
            out_xyz[a, e, 3] = min(max(intensity[lab] + 0.03 * np.random.standard_normal(), 0.0), 1.0)
            out_lab[a, e] = lab
            out_ok[a, e] = True
    return out_xyz, out_lab, out_ok


_INTENSITY = np.full(256, 0.3, dtype=np.float32)
_INTENSITY[[7, 8, 9, 6]] = (0.12, 0.2, 0.18, 0.15)
_INTENSITY[[11, 12, 13]] = (0.35, 0.3, 0.25)
_INTENSITY[[17, 20]] = (0.5, 0.9)
_INTENSITY[[21, 22]] = (0.28, 0.22)
_INTENSITY[[26, 27]] = (0.6, 0.55)


def simulate_scan(
    index: SceneIndex, world_from_velo: np.ndarray, cfg: LidarConfig, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """One 360-degree scan from the sensor pose ``world_from_velo`` (4, 4).

    Returns
    -------
    points
        (N, 4) float32 x, y, z (m, velodyne frame), intensity in [0, 1].
    labels
        (N,) uint8 KITTI-360 ids of what each ray hit (the simulator's truth).
    """
    sc = index.scene
    elev = np.delete(np.radians(cfg.elevations_deg()), list(cfg.dead_beams))
    scene_arrays = (sc.boxes, sc.box_labels, sc.cylinders, sc.cylinder_labels, sc.spheres, sc.sphere_labels)
    grid = (index.cell_m, index.grid_origin, index.grid_shape[0], index.grid_shape[1], index.cell_start,
            index.cell_items)  # fmt: skip
    xyz, lab, ok = _cast(
        np.ascontiguousarray(world_from_velo[:3, 3], dtype=np.float64),
        np.ascontiguousarray(world_from_velo[:3, :3], dtype=np.float64),
        elev, cfg.n_azimuth(), (cfg.max_range_m, cfg.min_range_m), cfg.range_noise_m, cfg.dropout, seed,
        scene_arrays, sc.ground, np.asarray(sc.ground_origin, dtype=np.float64), sc.ground_res_m, grid, _INTENSITY,
    )  # fmt: skip
    return xyz[ok], lab[ok]
