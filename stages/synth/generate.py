"""Generate one synthetic sequence in KITTI-360's on-disk layout.

The generator drives a simulated HDL-64E along a lane-following route through a
procedural town and writes exactly the files ``occplan render`` reads from a real copy:
both calibration files, ``poses.txt`` (with some frames missing, as in KITTI-360), one
``.bin`` scan per frame and the labelled static windows (``{start:010d}_{end:010d}.ply``,
about 200 m of driving each, consecutive windows overlapping about 10 m, voxel-downsampled).

A sequence is written into a staging folder and moved into place when complete, then a
marker ``.occplan-synth/<drive>.json`` records its parameters; a sequence without its
marker is not trusted.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numba
import numpy as np

from stages.core import labels as L
from stages.io import kitti360 as K
from stages.io.artifacts import write_text_atomic
from stages.synth.lidar import LidarConfig, SceneIndex, index_scene, simulate_scan
from stages.synth.town import TownConfig, frame_positions, make_route, make_town

SYNTH_FORMAT_VERSION = 2


@dataclass(frozen=True)
class SensorRanges:
    """Ranges (low, high) the sensor of a sequence is drawn from (domain randomisation).

    Attributes
    ----------
    mount_height_m : (float, float)
        Lidar above the ground (KITTI-360: ~1.73 m).
    tilt_deg : float
        Roll and pitch of the lidar on its mount are drawn from +-tilt_deg (written into the
        calibration, which render must undo).
    dead_beams : (int, int)
        How many of the 64 beams return nothing in this sequence.
    dropout : (float, float)
        Chance a return is lost.
    range_noise_m : (float, float)
        Standard deviation of the range noise.
    """

    mount_height_m: tuple[float, float] = (1.65, 1.85)
    tilt_deg: float = 0.6
    dead_beams: tuple[int, int] = (0, 3)
    dropout: tuple[float, float] = (0.02, 0.10)
    range_noise_m: tuple[float, float] = (0.01, 0.04)


@dataclass(frozen=True)
class SequenceSpec:
    """What to generate for one sequence.

    The default frame counts of sequences 0, 2 and 3 are about the paper's Table 3 totals
    (10,483 / 11,227 / 988 images; 0 and 2 are 5 % longer so that their test splits hold at
    least 2,000 frames after the frames without a pose), each in its own town; sequence 9 is
    the held-out town, from a seed no training sequence uses. With ``sensor`` set, the lidar's height, tilt, dead beams,
    dropout and noise are drawn from the seed (``lidar`` gives the rest). The static windows
    accumulate every ``map_every``-th scan (scans are 1 m apart: the map hardly changes, and
    accumulating is half the generator's time).
    """

    n_frames: int
    town: TownConfig = field(default_factory=TownConfig)
    seed: int = 0
    lidar: LidarConfig = field(default_factory=LidarConfig)
    sensor: SensorRanges | None = field(default_factory=SensorRanges)
    voxel_m: float = 0.15
    map_every: int = 2
    window_m: float = 200.0
    window_overlap_m: float = 10.0
    missing_pose_fraction: float = 0.015


DEFAULT_SEQUENCES: dict[int, SequenceSpec] = {
    0: SequenceSpec(11000, TownConfig(grid_nodes=(10, 10)), seed=1000),
    2: SequenceSpec(11800, TownConfig(grid_nodes=(11, 10), block_m=(55.0, 100.0), curve_prob=0.35), seed=2002),
    3: SequenceSpec(988, TownConfig(grid_nodes=(4, 4), block_m=(50.0, 80.0)), seed=3003),
    9: SequenceSpec(1200, TownConfig(grid_nodes=(6, 6)), seed=9009),
}


def default_spec(seq: int, style: str | None = None) -> SequenceSpec:
    """The embedded default for a sequence (other sequences get a mid-size town of their own
    seed); ``style`` replaces its town style (:data:`~stages.synth.town.TOWN_STYLES`)."""
    spec = DEFAULT_SEQUENCES.get(seq, SequenceSpec(1000, TownConfig(grid_nodes=(6, 6)), seed=1000 + 1001 * seq))
    return replace(spec, town=replace(spec.town, style=style)) if style is not None else spec


def sequence_spec(
    seq: int, *, frames: int | None = None, seed: int | None = None, azimuth_res_deg: float | None = None,
    style: str | None = None,
) -> SequenceSpec:  # fmt: skip
    """The sequence ``synth`` (and ``render``, ``reproduce``) generates for ``seq``: the embedded
    default (:func:`default_spec`) with the user's overrides (None keeps the default's)."""
    spec = default_spec(seq, style=style)
    if frames is not None:
        spec = replace(spec, n_frames=frames)
    if seed is not None:
        spec = replace(spec, seed=seed)
    if azimuth_res_deg is not None:
        spec = replace(spec, lidar=replace(spec.lidar, azimuth_res_deg=azimuth_res_deg))
    return spec


# --------------------------------------------------------------- the sensor rig


def _rot(axis: str, deg: float) -> np.ndarray:
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    m = {
        "x": [[1, 0, 0], [0, c, -s], [0, s, c]],
        "y": [[c, 0, s], [0, 1, 0], [-s, 0, c]],
        "z": [[c, -s, 0], [s, c, 0], [0, 0, 1]],
    }
    return np.array(m[axis], dtype=np.float64)


def _rigid(r: np.ndarray, t: tuple[float, float, float]) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = r
    out[:3, 3] = t
    return out


#: IMU/pose frame as in KITTI-360: x forward, y right, z down; mounted 0.93 m above the ground.
POSE_HEIGHT_M = 0.93
_POSE_AXES = np.diag([1.0, -1.0, -1.0])
# cam0 (x right, y down, z forward) in the velodyne frame.
_VELO_AXES_FROM_CAM = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
VELO_FROM_CAM0 = _rigid(_rot("z", -0.25) @ _VELO_AXES_FROM_CAM @ _rot("x", 0.2), (0.27, -0.01, -0.08))


def pose_from_velo(mount_height_m: float = 1.73, roll_deg: float = 0.3, pitch_deg: float = -0.4) -> np.ndarray:
    """The Velodyne (x fwd, y left, z up) in the pose frame: ``mount_height_m`` above the ground,
    slightly tilted, as a real calibration is; the render must chain the files to undo it."""
    tilt = _rot("x", roll_deg) @ _rot("y", pitch_deg) @ _rot("z", 0.6)
    return _rigid(_POSE_AXES @ tilt, (0.06, 0.0, -(mount_height_m - POSE_HEIGHT_M)))


#: The rig of the fixed (not randomised) sensor: 1.73 m, 0.3 / -0.4 deg.
POSE_FROM_VELO = pose_from_velo()


def rig_calibration(pose_from_velo_: np.ndarray = POSE_FROM_VELO) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """``calib_cam_to_pose`` (image_00..03) and ``calib_cam_to_velo`` of the synthetic car."""
    pose_from_cam0 = pose_from_velo_ @ VELO_FROM_CAM0
    cams = {
        "image_00": pose_from_cam0,
        "image_01": pose_from_cam0 @ _rigid(np.eye(3), (0.60, 0.0, 0.0)),  # stereo partner, 60 cm right
        "image_02": pose_from_cam0 @ _rigid(_rot("y", -90.0), (-0.40, 0.0, 0.50)),  # left fisheye
        "image_03": pose_from_cam0 @ _rigid(_rot("y", 90.0), (1.00, 0.0, 0.50)),  # right fisheye
    }
    return cams, VELO_FROM_CAM0


def draw_sensor(spec: SequenceSpec, rng: np.random.Generator) -> tuple[LidarConfig, np.ndarray]:
    """The lidar settings and its ``pose_from_velo`` for a sequence: drawn from ``spec.sensor``
    (domain randomisation) or the fixed rig when it is None."""
    if spec.sensor is None:
        return spec.lidar, POSE_FROM_VELO
    r = spec.sensor
    u = lambda lo_hi: float(rng.uniform(*lo_hi))  # noqa: E731
    dead = tuple(sorted(int(b) for b in rng.choice(64, size=int(rng.integers(r.dead_beams[0], r.dead_beams[1] + 1)),
                                                   replace=False)))  # fmt: skip
    lidar = replace(spec.lidar, dropout=u(r.dropout), range_noise_m=u(r.range_noise_m), dead_beams=dead,
                    mount_height_m=u(r.mount_height_m))  # fmt: skip
    tilt = rng.uniform(-r.tilt_deg, r.tilt_deg, 2)
    return lidar, pose_from_velo(lidar.mount_height_m, float(tilt[0]), float(tilt[1]))


def world_from_pose(xy: np.ndarray, yaw_rad: np.ndarray) -> np.ndarray:
    """IMU poses (K, 4, 4) of a car at ground positions (K, 2) with headings (K,)."""
    out = np.zeros((len(xy), 4, 4))
    for i, (p, yaw) in enumerate(zip(xy, yaw_rad, strict=True)):
        out[i] = _rigid(_rot("z", math.degrees(yaw)) @ _POSE_AXES, (p[0], p[1], POSE_HEIGHT_M))
    return out


# --------------------------------------------------------------- windows and voxels


def window_ranges(s_m: np.ndarray, window_m: float, overlap_m: float) -> list[tuple[int, int]]:
    """Frame ranges [start, end] covering ``window_m`` of driving, consecutive ones sharing ``overlap_m``."""
    n = len(s_m)
    out = []
    start = 0
    while True:
        end = int(np.searchsorted(s_m, s_m[start] + window_m, side="right")) - 1
        end = max(end, start)
        if end >= n - 1 or s_m[-1] - s_m[end] < overlap_m:
            out.append((start, n - 1))
            return out
        out.append((start, end))
        start = int(np.searchsorted(s_m, s_m[end] - overlap_m, side="left"))
        start = max(start, out[-1][0] + 1)


@numba.njit(cache=True)
def _voxel_insert(slot_key, xyz_out, lab_out, n, world_from_sensor, pts, labels, voxel_m):  # noqa: ANN001, ANN202
    """Transform ``pts`` to the world and keep each one whose voxel is new (open addressing,
    linear probing, key 0 = empty: real keys have their high bits set); returns the new number
    of kept points. Memory-bound: one random access per point into the table."""
    mask = slot_key.shape[0] - 1
    r = world_from_sensor
    for i in range(pts.shape[0]):
        x, y, z = pts[i, 0], pts[i, 1], pts[i, 2]
        wx = r[0, 0] * x + r[0, 1] * y + r[0, 2] * z + r[0, 3]
        wy = r[1, 0] * x + r[1, 1] * y + r[1, 2] * z + r[1, 3]
        wz = r[2, 0] * x + r[2, 1] * y + r[2, 2] * z + r[2, 3]
        vx = np.int64(math.floor(wx / voxel_m)) + (1 << 20)
        vy = np.int64(math.floor(wy / voxel_m)) + (1 << 20)
        vz = np.int64(math.floor(wz / voxel_m)) + (1 << 20)
        key = (vx << 42) | (vy << 21) | vz
        slot = ((key * np.int64(-7046029254386353131)) >> 20) & mask  # multiplicative hashing
        while True:
            k = slot_key[slot]
            if k == key:
                break
            if k == 0:
                slot_key[slot] = key
                xyz_out[n, 0], xyz_out[n, 1], xyz_out[n, 2] = wx, wy, wz
                lab_out[n] = labels[i]
                n += 1
                break
            slot = (slot + 1) & mask
    return n


class VoxelAccumulator:
    """Keeps one labelled world point per voxel of ``voxel_m`` (the first seen), in a compiled
    hash set of voxels that doubles when it is half full."""

    def __init__(self, voxel_m: float, capacity: int = 1 << 22) -> None:
        self.voxel_m = voxel_m
        self._alloc(capacity)
        self.n = 0

    def _alloc(self, capacity: int) -> None:
        self.slot_key = np.zeros(capacity, np.int64)
        self.xyz = np.zeros((capacity // 2 + 1, 3), np.float32)
        self.lab = np.zeros(capacity // 2 + 1, np.uint8)

    def add(self, world_from_sensor: np.ndarray, pts_sensor: np.ndarray, labels: np.ndarray) -> None:
        """Add a scan's points (N, >=3) given in the sensor frame, with their labels (N,)."""
        while self.n + len(pts_sensor) > len(self.slot_key) // 2:
            xyz, lab = self.result()
            self._alloc(2 * len(self.slot_key))
            self.n = _voxel_insert(self.slot_key, self.xyz, self.lab, 0, np.eye(4), xyz, lab, self.voxel_m)
        pose = np.ascontiguousarray(world_from_sensor, np.float64)
        self.n = _voxel_insert(self.slot_key, self.xyz, self.lab, self.n, pose, pts_sensor, labels, self.voxel_m)

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        """(M, 3) float32 world points and (M,) uint8 labels, in the order first seen."""
        return self.xyz[: self.n].copy(), self.lab[: self.n].copy()


def _static_fields(xyz: np.ndarray, lab: np.ndarray, rng: np.random.Generator) -> dict[str, np.ndarray]:
    rgb = L.PALETTE[lab].astype(np.int16) + rng.integers(-12, 13, (len(lab), 3))
    rgb = np.clip(rgb, 0, 255).astype(np.uint8)
    return {
        "x": xyz[:, 0],
        "y": xyz[:, 1],
        "z": xyz[:, 2],
        "red": rgb[:, 0],
        "green": rgb[:, 1],
        "blue": rgb[:, 2],
        "semantic": lab.astype(np.int32),
        "instance": lab.astype(np.int32) * 1000,
        "visible": np.ones(len(lab), np.uint8),
        "confidence": np.clip(rng.normal(0.9, 0.05, len(lab)), 0.0, 1.0).astype(np.float32),
    }


# --------------------------------------------------------------- the generator


@dataclass
class SynthSummary:
    seq: int
    frames: int
    frames_without_pose: int
    windows: int
    points_per_scan: float
    route_m: float
    seconds: float


def marker_path(root: Path, seq: int) -> Path:
    return Path(root) / ".occplan-synth" / f"{K.drive_name(seq)}.json"


def is_complete(root: Path, seq: int) -> bool:
    """Whether a finished synthetic sequence of the current format is at ``root``."""
    m = marker_path(root, seq)
    if not m.exists():
        return False
    try:
        info = json.loads(m.read_text())
    except (OSError, json.JSONDecodeError):
        return False
    return info.get("format_version") == SYNTH_FORMAT_VERSION and not K.SequencePaths(Path(root), seq).missing()


@dataclass
class SimulatedDrive:
    """A sequence's town, sensor and route, drawn from its spec: what every layout writes from.
    ``rng`` has drawn the route; the KITTI-360 writer draws its missing poses from it next."""

    rng: np.random.Generator
    index: SceneIndex  # the scene's ray-casting index
    lidar: LidarConfig
    s_frames: np.ndarray  # (N,) route position of each frame (m)
    world_from_pose: np.ndarray  # (N, 4, 4) the car's pose (KITTI-360's pose/IMU frame)
    cams: dict[str, np.ndarray]
    velo_from_cam0: np.ndarray
    pose_from_velo: np.ndarray
    rig: np.ndarray  # the lidar's mount as drawn (pose <- velodyne)

    def world_from_velo(self, frame: int) -> np.ndarray:
        return self.world_from_pose[frame] @ self.pose_from_velo


def simulated_drive(spec: SequenceSpec) -> SimulatedDrive:
    """The town, sensor and route of ``spec`` (deterministic in its seed)."""
    rng = np.random.default_rng(spec.seed)
    town = make_town(spec.town, spec.seed)
    index = index_scene(town.scene)
    lidar, rig = draw_sensor(spec, np.random.default_rng(spec.seed + 17))
    need_m = spec.n_frames * 1.05 + 80.0
    route = make_route(town.graph, need_m, rng, straight_prob=spec.town.route_straight_prob)
    s_frames = frame_positions(route, spec.n_frames)
    xy = np.stack([np.interp(s_frames, route.s_m, route.xy[:, i]) for i in range(2)], axis=1)
    yaw = np.interp(s_frames, route.s_m, np.unwrap(route.heading_rad))
    cams, velo_from_cam0 = rig_calibration(rig)
    pose_from_velo = cams["image_00"] @ np.linalg.inv(velo_from_cam0)
    return SimulatedDrive(rng, index, lidar, s_frames, world_from_pose(xy, yaw), cams, velo_from_cam0, pose_from_velo,
                          rig)  # fmt: skip


def generate_sequence(
    root: str | Path, seq: int, spec: SequenceSpec, progress: Callable[[int, int], None] | None = None
) -> SynthSummary:
    """Write sequence ``seq`` of the synthetic town below ``root`` (replacing an old copy)."""
    t0 = time.perf_counter()
    root = Path(root)
    drive = K.drive_name(seq)
    stage = root / f".synth-partial-{drive}"
    if stage.exists():
        shutil.rmtree(stage)
    paths = K.SequencePaths(stage, seq)
    d = simulated_drive(spec)
    rng, index, lidar, s_frames, poses = d.rng, d.index, d.lidar, d.s_frames, d.world_from_pose
    cams, velo_from_cam0, pose_from_velo = d.cams, d.velo_from_cam0, d.pose_from_velo

    # KITTI-360 lacks poses for the first frames and for short gaps; so does the synthetic town.
    has_pose = np.ones(spec.n_frames, dtype=bool)
    has_pose[: min(3, spec.n_frames - 1)] = False
    n_gaps = int(spec.missing_pose_fraction * spec.n_frames / 2.5)
    for start in rng.integers(3, max(spec.n_frames - 4, 4), size=n_gaps):
        has_pose[start : start + int(rng.integers(1, 5))] = False
    windows = window_ranges(s_frames, spec.window_m, spec.window_overlap_m)

    paths.velodyne_dir.mkdir(parents=True, exist_ok=True)
    paths.static_dir.mkdir(parents=True, exist_ok=True)
    K.write_calibration(stage, cams, velo_from_cam0)
    K.write_poses(paths.poses, np.nonzero(has_pose)[0], poses[has_pose])
    open_acc: dict[int, VoxelAccumulator] = {}
    n_points = 0
    next_window = 0
    for f in range(spec.n_frames):
        world_from_velo = poses[f] @ pose_from_velo
        pts, lab = simulate_scan(index, world_from_velo, lidar, seed=spec.seed * 100003 + f)
        K.write_velodyne_bin(paths.velodyne_bin(f), pts)
        n_points += len(pts)
        while next_window < len(windows) and windows[next_window][0] <= f:
            open_acc[next_window] = VoxelAccumulator(spec.voxel_m)
            next_window += 1
        if has_pose[f] and f % spec.map_every == 0:
            for acc in open_acc.values():
                acc.add(world_from_velo, pts, lab)
        for w in [w for w in open_acc if windows[w][1] == f]:
            xyz_w, lab_w = open_acc.pop(w).result()
            start, end = windows[w]
            K.write_static_ply(paths.static_dir / f"{start:010d}_{end:010d}.ply", _static_fields(xyz_w, lab_w, rng))
        if progress is not None:
            progress(f + 1, spec.n_frames)

    # Move the finished sequence into place, then mark it complete.
    final = K.SequencePaths(root, seq)
    for src, dst in (
        (paths.poses.parent, final.poses.parent),
        (paths.velodyne_dir.parents[1], final.velodyne_dir.parents[1]),
        (paths.static_dir.parent, final.static_dir.parent),
    ):
        if dst.exists():
            shutil.rmtree(dst)
        dst.parent.mkdir(parents=True, exist_ok=True)
        os.replace(src, dst)
    for name in ("calib_cam_to_pose.txt", "calib_cam_to_velo.txt"):
        final.calib_cam_to_pose.parent.mkdir(parents=True, exist_ok=True)
        os.replace(stage / "calibration" / name, final.calib_cam_to_pose.parent / name)
    shutil.rmtree(stage)
    summary = SynthSummary(
        seq,
        spec.n_frames,
        int((~has_pose).sum()),
        len(windows),
        n_points / spec.n_frames,
        float(s_frames[-1]),
        time.perf_counter() - t0,
    )
    m = marker_path(root, seq)
    info = {"format_version": SYNTH_FORMAT_VERSION, "spec": asdict(spec), "summary": asdict(summary),
            "sensor": {"lidar": asdict(lidar), "pose_from_velo": d.rig.tolist()}}  # fmt: skip
    write_text_atomic(m, json.dumps(info, indent=1, default=str))
    return summary


def semantickitti_marker_path(root: Path, seq: int) -> Path:
    return Path(root) / ".occplan-synth" / f"semantickitti_{seq:02d}.json"


def generate_semantickitti_sequence(
    root: str | Path, seq: int, spec: SequenceSpec, progress: Callable[[int, int], None] | None = None
) -> SynthSummary:
    """Write sequence ``seq`` of the synthetic town below ``root`` in SemanticKITTI's layout
    (:mod:`stages.io.semantickitti`): the same drive, scans and per-point labels as the
    KITTI-360 layout's (:func:`generate_sequence` of the same spec), each scan's labels in its
    ``.label`` (SemanticKITTI's raw ids), a pose for every scan (the left camera's, relative to
    the first frame's: ``Tr . inv(V_0) . V_i . inv(Tr)``) and ``Tr`` the rig's own
    velodyne -> camera transform, which is not the identity."""
    from stages.io import semantickitti as SK

    t0 = time.perf_counter()
    root = Path(root)
    final = SK.SequencePaths(root, seq)
    stage = root / f".synth-partial-semantickitti-{seq:02d}"
    if stage.exists():
        shutil.rmtree(stage)
    paths = SK.SequencePaths(stage, seq)
    paths.velodyne_dir.mkdir(parents=True)
    paths.labels_dir.mkdir()
    d = simulated_drive(spec)
    velo_to_cam = np.linalg.inv(d.velo_from_cam0)
    first = np.linalg.inv(d.world_from_velo(0))
    camera_poses = []
    n_points = 0
    for f in range(spec.n_frames):
        world_from_velo = d.world_from_velo(f)
        pts, lab = simulate_scan(d.index, world_from_velo, d.lidar, seed=spec.seed * 100003 + f)
        SK.write_velodyne_bin(paths.scan(f), pts)
        SK.write_labels(paths.label(f), L.ID_TO_SEMANTICKITTI[lab])
        camera_poses.append(velo_to_cam @ first @ world_from_velo @ np.linalg.inv(velo_to_cam))
        n_points += len(pts)
        if progress is not None:
            progress(f + 1, spec.n_frames)
    SK.write_poses(paths.poses, np.stack(camera_poses))
    SK.write_calib(paths.calib, velo_to_cam)
    if final.folder.exists():
        shutil.rmtree(final.folder)
    final.folder.parent.mkdir(parents=True, exist_ok=True)
    os.replace(paths.folder, final.folder)
    shutil.rmtree(stage)
    summary = SynthSummary(seq, spec.n_frames, 0, 0, n_points / spec.n_frames, float(d.s_frames[-1]),
                           time.perf_counter() - t0)  # fmt: skip
    write_text_atomic(semantickitti_marker_path(root, seq),
                      json.dumps({"format_version": SYNTH_FORMAT_VERSION, "spec": asdict(spec),
                                  "summary": asdict(summary)}, indent=1, default=str))  # fmt: skip
    return summary
