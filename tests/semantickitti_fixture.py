"""A small SemanticKITTI sequence written by hand to the dataset's byte layout.

A straight street along world x (road 7 m wide, sidewalks, building walls), a side road leaving
to the left at x = 60 m, a parked car at the kerb and a car driving the other way (moving-car,
252). The sensor drives 1 m per scan along the street; each scan holds the labelled points
within :data:`SCAN_RADIUS_M` of it (no occlusion: a hand-made scan, not a ray cast), so the
side road is in the aggregated map long before a scan reaches it. ``Tr`` is KITTI's axis swap
with an offset, so a reader that forgets ``inv(Tr) . P_i . Tr`` puts every point in the wrong
place. Independent of the synthetic town's writer: every byte is written here.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: velodyne -> left camera (KITTI's axes: camera z forward, x right, y down).
TR = np.array([[0.0, -1.0, 0.0, -0.01], [0.0, 0.0, -1.0, -0.07], [1.0, 0.0, 0.0, -0.27], [0.0, 0.0, 0.0, 1.0]])
SEQ = 8
SCANS = 40
SCAN_RADIUS_M = 22.0
SENSOR_HEIGHT_M = 1.73
SIDE_ROAD_X_M = 60.0
PARKED_CAR_X_M = 30.0
STEP_M = 0.3


def _grid(x0: float, x1: float, y0: float, y1: float, z: float) -> np.ndarray:
    xs, ys = np.meshgrid(np.arange(x0, x1, STEP_M), np.arange(y0, y1, STEP_M))
    return np.column_stack([xs.ravel(), ys.ravel(), np.full(xs.size, z)])


def _box(x0: float, x1: float, y0: float, y1: float, z1: float) -> np.ndarray:
    """Points on the top of a box (what a BEV sees of it)."""
    return _grid(x0, x1, y0, y1, z1)


def world_points(moving_car_x_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) world points and (N,) raw SemanticKITTI ids of the street, its moving car at x."""
    parts = [
        (_grid(-30, 110, -3.5, 3.5, 0.0), 40),  # road
        (_grid(SIDE_ROAD_X_M - 3.5, SIDE_ROAD_X_M + 3.5, 3.5, 40, 0.0), 40),  # the side road, to the left
        (_grid(-30, SIDE_ROAD_X_M - 3.5, 3.5, 6.0, 0.15), 48),  # sidewalk, left, before the side road
        (_grid(SIDE_ROAD_X_M + 3.5, 110, 3.5, 6.0, 0.15), 48),  # and after it
        (_grid(-30, 110, -6.0, -3.5, 0.15), 48),  # sidewalk, right
        (_box(-30, SIDE_ROAD_X_M - 6.0, 6.0, 12.0, 8.0), 50),  # buildings, left
        (_box(SIDE_ROAD_X_M + 6.0, 110, 6.0, 12.0, 8.0), 50),
        (_box(-30, 110, -12.0, -6.0, 8.0), 50),  # buildings, right
        (_box(PARKED_CAR_X_M, PARKED_CAR_X_M + 4.4, -3.3, -1.5, 1.5), 10),  # a parked car
        (_box(moving_car_x_m, moving_car_x_m + 4.4, 0.6, 2.4, 1.5), 252),  # the oncoming car
    ]
    xyz = np.concatenate([p for p, _ in parts])
    ids = np.concatenate([np.full(len(p), lab, np.uint32) for p, lab in parts])
    return xyz, ids


def sensor_pose(k: int) -> np.ndarray:
    """The velodyne's pose of scan ``k`` in the world: 1 m a scan along x, 1.73 m up."""
    t = np.eye(4)
    t[:3, 3] = [float(k), 0.0, SENSOR_HEIGHT_M]
    return t


def moving_car_x(k: int) -> float:
    return 70.0 - 1.5 * k


def write_sequence(root: Path, scans: int = SCANS) -> Path:
    """Write ``sequences/08/`` below ``root``; returns ``root``."""
    folder = root / "sequences" / f"{SEQ:02d}"
    (folder / "velodyne").mkdir(parents=True)
    (folder / "labels").mkdir()
    first_velo = sensor_pose(0)
    camera_lines = []
    for k in range(scans):
        xyz, ids = world_points(moving_car_x(k))
        velo = sensor_pose(k)
        near = np.hypot(xyz[:, 0] - velo[0, 3], xyz[:, 1] - velo[1, 3]) <= SCAN_RADIUS_M
        local = (np.linalg.inv(velo) @ np.c_[xyz[near], np.ones(near.sum())].T).T[:, :3]
        points = np.c_[local, np.full(len(local), 0.5)].astype("<f4")
        (folder / "velodyne" / f"{k:06d}.bin").write_bytes(points.tobytes())
        instance = np.where(ids[near] == 252, 2, np.where(ids[near] == 10, 1, 0)).astype(np.uint32)
        (folder / "labels" / f"{k:06d}.label").write_bytes(((instance << 16) | ids[near]).astype("<u4").tobytes())
        # The left camera's pose relative to the first frame's camera: Tr . V0^-1 . V_k . Tr^-1.
        cam = TR @ np.linalg.inv(first_velo) @ velo @ np.linalg.inv(TR)
        camera_lines.append(" ".join(f"{v:.12e}" for v in cam[:3].ravel()))
    (folder / "poses.txt").write_text("\n".join(camera_lines) + "\n", encoding="ascii")
    p = "7.188560e+02 0.000000e+00 6.071928e+02 0.000000e+00 0.000000e+00 7.188560e+02 1.852157e+02 " \
        "0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00"  # fmt: skip
    calib = [f"P{i}: {p}" for i in range(4)] + ["Tr: " + " ".join(f"{v:.12e}" for v in TR[:3].ravel())]
    (folder / "calib.txt").write_text("\n".join(calib) + "\n", encoding="ascii")
    return root
