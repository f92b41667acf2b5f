"""Read one KITTI-360 sequence and render its frames (the work behind ``occplan render``).

:class:`Kitti360Sequence` reads the calibration, poses, scan list and static windows and
chains velodyne -> world (``T_world_velo = T_world_pose @ T_pose_cam0 @ inv(T_velo_cam0)``).
:class:`FrameRenderer` turns one frame into its BEV pair:

* OL (``lidar``): the frame's scan, labelled from the aggregated map
  (:mod:`stages.render.label_transfer`), vegetation and sky dropped, rasterised;
* GT (``gt``): the aggregated map (static windows around the frame) rasterised around the
  same pose.

Both are ego-centred and heading-up (:mod:`stages.geometry`). A renderer keeps at most
``cache_windows`` static windows in memory, so memory does not grow with sequence length.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from stages.errors import InputError
from stages.geometry import BevGeometry, ego_from_sensor, invert_rigid, transform_points
from stages.io import kitti360 as K
from stages.render.bev import BevCanvas, bev_from_points, one_per_cell
from stages.render.label_transfer import nearest_labels


@dataclass
class FramePlan:
    """Frames that can be rendered, and those that cannot (with why)."""

    frames: np.ndarray  # (N,) int64, driving order
    world_from_velo: np.ndarray  # (N, 4, 4)
    world_from_ego: np.ndarray  # (N, 4, 4)
    no_pose: np.ndarray  # scans without a pose (skipped)
    no_scan: np.ndarray  # poses without a scan (skipped)


class Kitti360Sequence:
    """One sequence of a KITTI-360 copy (real or synthetic)."""

    def __init__(self, root: str | Path, seq: int) -> None:
        self.paths = K.SequencePaths(Path(root), seq)
        missing = self.paths.missing()
        if missing:
            raise InputError(
                Path(root),
                f"is not a KITTI-360 copy with sequence {seq}: missing "
                + ", ".join(str(p.relative_to(Path(root))) for p in missing)
                + " (without --root, occplan uses its built-in synthetic town)",
            )
        self.pose_from_cam0 = K.read_calib_cam_to_pose(self.paths.calib_cam_to_pose)["image_00"]
        self.velo_from_cam0 = K.read_calib_cam_to_velo(self.paths.calib_cam_to_velo)
        self.pose_frames, self.world_from_pose = K.read_poses(self.paths.poses)
        self.scan_frames = K.velodyne_frames(self.paths.velodyne_dir)
        self.windows = K.list_static_windows(self.paths.static_dir)

    def plan(self, first: int | None = None, last: int | None = None) -> FramePlan:
        """Frames with both a pose and a scan, optionally limited to ``first..last``."""
        lo = -np.inf if first is None else first
        hi = np.inf if last is None else last
        scans = self.scan_frames[(self.scan_frames >= lo) & (self.scan_frames <= hi)]
        sel = (self.pose_frames >= lo) & (self.pose_frames <= hi)
        pose_frames = self.pose_frames[sel]
        both = np.intersect1d(scans, pose_frames)
        keep = np.isin(pose_frames, both)
        wfv = K.world_from_velodyne(self.world_from_pose[sel][keep], self.pose_from_cam0, self.velo_from_cam0)
        return FramePlan(
            frames=both,
            world_from_velo=wfv,
            world_from_ego=ego_from_sensor(wfv),
            no_pose=np.setdiff1d(scans, pose_frames),
            no_scan=np.setdiff1d(pose_frames, scans),
        )


@dataclass
class _Window:
    tree: cKDTree
    labels: np.ndarray
    xyz_sorted_by_x: np.ndarray
    labels_sorted_by_x: np.ndarray
    bbox: np.ndarray  # (4,) xmin, ymin, xmax, ymax


@dataclass(frozen=True)
class RenderConfig:
    """Options of the frame renderer.

    Attributes:
        label_radius_m: a scan point takes the label of the nearest aggregated point within this.
        cache_windows: static windows kept in memory at once.
    """

    label_radius_m: float = 0.5
    cache_windows: int = 3


@dataclass
class RenderedFrame:
    lidar: np.ndarray  # (H, W) uint8
    gt: np.ndarray  # (H, W) uint8
    scan_points: int
    labelled_fraction: float


class FrameRenderer:
    """Renders frames of one sequence; holds a small cache of static windows."""

    def __init__(self, root: str | Path, seq: int, geom: BevGeometry, cfg: RenderConfig = RenderConfig()) -> None:  # noqa: B008
        self.paths = K.SequencePaths(Path(root), seq)
        self.windows = K.list_static_windows(self.paths.static_dir)
        self.geom = geom
        self.cfg = cfg
        self._cache: OrderedDict[int, _Window] = OrderedDict()
        self._bbox: dict[int, np.ndarray] = {}

    def _load(self, w: int) -> _Window:
        if w in self._cache:
            self._cache.move_to_end(w)
            return self._cache[w]
        fields = K.read_ply(self.windows[w].path, K.REQUIRED_STATIC_FIELDS)
        xyz = np.stack([fields["x"], fields["y"], fields["z"]], axis=1).astype(np.float64)
        sem = fields["semantic"]
        if np.any((sem < 0) | (sem > 255)):
            raise InputError(self.windows[w].path, "semantic labels outside 0..255")
        lab = sem.astype(np.uint8)
        if not np.all(np.isfinite(xyz)):
            raise InputError(self.windows[w].path, "holds NaN or infinite coordinates")
        order = np.argsort(xyz[:, 0], kind="stable")
        bbox = (
            np.r_[xyz[:, :2].min(axis=0), xyz[:, :2].max(axis=0)]
            if len(xyz)
            else np.array([np.inf, np.inf, -np.inf, -np.inf])
        )
        win = _Window(cKDTree(xyz, balanced_tree=False, compact_nodes=False), lab, xyz[order], lab[order], bbox)
        self._bbox[w] = bbox
        self._cache[w] = win
        while len(self._cache) > self.cfg.cache_windows:
            self._cache.popitem(last=False)
        return win

    def windows_for(self, frame: int, centre_xy: np.ndarray) -> list[int]:
        """Windows whose frame range covers ``frame``, plus neighbours that reach into its view."""
        covering = [i for i, w in enumerate(self.windows) if w.covers(frame)]
        if not covering:
            gaps = [min(abs(frame - w.start), abs(frame - w.end)) for w in self.windows]
            covering = [int(np.argmin(gaps))]
        reach = self.geom.half_extent_m * np.sqrt(2.0)
        out = list(covering)
        for nb in (min(covering) - 1, max(covering) + 1):
            if 0 <= nb < len(self.windows):
                bbox = self._bbox.get(nb)
                if bbox is None:
                    bbox = self._load(nb).bbox
                if (bbox[0] - reach <= centre_xy[0] <= bbox[2] + reach) and (
                    bbox[1] - reach <= centre_xy[1] <= bbox[3] + reach
                ):
                    out.append(nb)
        return sorted(out)

    def render(self, frame: int, world_from_velo: np.ndarray, world_from_ego: np.ndarray) -> RenderedFrame:
        """BEV pair of one frame."""
        scan = K.read_velodyne_bin(self.paths.velodyne_bin(frame))
        finite = np.all(np.isfinite(scan), axis=1)
        if not finite.all():
            scan = scan[finite]
        wins = [self._load(w) for w in self.windows_for(frame, world_from_ego[:2, 3])]
        scan_world = transform_points(world_from_velo, scan[:, :3])
        scan_ego = transform_points(invert_rigid(world_from_ego), scan_world)
        rep = one_per_cell(scan_ego, self.geom)
        labels = nearest_labels(
            scan_world[rep], [w.tree for w in wins], [w.labels for w in wins], self.cfg.label_radius_m
        )
        lidar = bev_from_points(scan_ego[rep], labels, self.geom)
        # GT: the aggregated points of each window within reach, found by x range (sorted).
        reach = self.geom.half_extent_m * np.sqrt(2.0) + 0.5
        cx = world_from_ego[0, 3]
        canvas = BevCanvas(self.geom, world_from_ego)
        for w in wins:
            a, b = np.searchsorted(w.xyz_sorted_by_x[:, 0], [cx - reach, cx + reach])
            canvas.add(w.xyz_sorted_by_x, w.labels_sorted_by_x, int(a), int(b))
        return RenderedFrame(lidar, canvas.image, len(scan), float(np.count_nonzero(labels)) / max(len(rep), 1))
