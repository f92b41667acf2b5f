"""A KITTI-360-layout fixture written by hand (not by occplan's generator).

Scene (world frame, metres): the car drives north (+y) along x = 100 from y = 50, one frame
every 2 m; frame 2 has no pose. A road strip |x - 100| <= 4 m, sidewalks 4..6 m either
side, a building roof (z = 10) at x in [90, 94] (left of the car), y in [70, 75], and a
tree canopy (vegetation, z = 5) over the road at y in [58, 60].
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

FRAMES = [0, 1, 2, 3, 4]
NO_POSE = {2}
MOUNT_Z = 1.73


def _rot_z(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])


# cam0 -> velodyne and cam0 -> pose, KITTI-360-like axis conventions, written out by hand.
VELO_FROM_CAM0 = np.array([[0.0, 0.0, 1.0, 0.3], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, -0.1], [0, 0, 0, 1]])
POSE_FROM_VELO = np.array([[1.0, 0.0, 0.0, 0.1], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, -0.8], [0, 0, 0, 1]])
POSE_FROM_CAM0 = POSE_FROM_VELO @ VELO_FROM_CAM0


def world_from_pose(frame: int) -> np.ndarray:
    t = np.eye(4)
    # Heading north: the pose frame's x axis (forward) along world +y; y right, z down.
    t[:3, :3] = _rot_z(90.0) @ np.diag([1.0, -1.0, -1.0])
    velo_pos = np.array([100.0, 50.0 + 2.0 * frame, MOUNT_Z])
    t[:3, 3] = velo_pos - t[:3, :3] @ POSE_FROM_VELO[:3, 3]
    return t


def world_points() -> tuple[np.ndarray, np.ndarray]:
    xs, ys = np.meshgrid(np.arange(88.0, 112.0, 0.2), np.arange(40.0, 90.0, 0.2))
    xs, ys = xs.ravel(), ys.ravel()
    lateral = np.abs(xs - 100.0)
    lab = np.where(lateral <= 4.0, 7, np.where(lateral <= 6.0, 8, 22)).astype(np.int32)
    ground = np.stack([xs, ys, np.zeros_like(xs)], axis=1)
    bx, by = np.meshgrid(np.arange(90.0, 94.0, 0.2), np.arange(70.0, 75.0, 0.2))
    roof = np.stack([bx.ravel(), by.ravel(), np.full(bx.size, 10.0)], axis=1)
    tx, ty = np.meshgrid(np.arange(97.0, 103.0, 0.2), np.arange(58.0, 60.0, 0.2))
    canopy = np.stack([tx.ravel(), ty.ravel(), np.full(tx.size, 5.0)], axis=1)
    xyz = np.concatenate([ground, roof, canopy])
    labels = np.concatenate([lab, np.full(len(roof), 11), np.full(len(canopy), 21)]).astype(np.int32)
    return xyz, labels


def write_fixture(root: Path) -> Path:
    drive = "2013_05_28_drive_0000_sync"
    (root / "calibration").mkdir(parents=True)
    fmt = lambda m: " ".join(repr(float(v)) for v in m[:3, :4].ravel())  # noqa: E731
    (root / "calibration" / "calib_cam_to_pose.txt").write_text(
        f"image_00: {fmt(POSE_FROM_CAM0)}\nimage_01: {fmt(POSE_FROM_CAM0)}\n"
    )
    (root / "calibration" / "calib_cam_to_velo.txt").write_text(fmt(VELO_FROM_CAM0) + "\n")
    poses = root / "data_poses" / drive
    poses.mkdir(parents=True)
    (poses / "poses.txt").write_text("".join(f"{f} {fmt(world_from_pose(f))}\n" for f in FRAMES if f not in NO_POSE))
    xyz, labels = world_points()
    static = root / "data_3d_semantics" / "train" / drive / "static"
    static.mkdir(parents=True)
    names = ["x", "y", "z", "red", "green", "blue", "semantic", "instance", "visible", "confidence"]
    types = ["<f4", "<f4", "<f4", "u1", "u1", "u1", "<i4", "<i4", "u1", "<f4"]
    rec = np.zeros(len(xyz), dtype=list(zip(names, types, strict=True)))
    rec["x"], rec["y"], rec["z"] = xyz.T
    rec["semantic"] = labels
    rec["instance"] = labels * 1000
    rec["visible"] = 1
    rec["confidence"] = 1.0
    header = f"ply\nformat binary_little_endian 1.0\ncomment written by hand\nelement vertex {len(rec)}\n"
    header += "".join(
        f"property {t} {n}\n"
        for n, t in zip(names, ["float"] * 3 + ["uchar"] * 3 + ["int", "int", "uchar", "float"], strict=True)
    )
    header += "end_header\n"
    (static / "0000000000_0000000004.ply").write_bytes(header.encode() + rec.tobytes())
    velo = root / "data_3d_raw" / drive / "velodyne_points" / "data"
    velo.mkdir(parents=True)
    for f in FRAMES:
        t = world_from_pose(f) @ POSE_FROM_VELO
        near = np.linalg.norm(xyz[:, :2] - t[:2, 3], axis=1) < 25.0
        pts_w = xyz[near][::3]
        pts_w = np.concatenate([pts_w, [[100.0, t[1, 3] + 20.0, 30.0]]])  # a point with no map neighbour
        inv = np.linalg.inv(t)
        pts_v = pts_w @ inv[:3, :3].T + inv[:3, 3]
        scan = np.concatenate([pts_v, np.full((len(pts_v), 1), 0.5)], axis=1).astype("<f4")
        scan.tofile(velo / f"{f:010d}.bin")
    return root
