"""Read one KITTI-360 sequence and render its frames (the work behind ``occplan render``).

:class:`Kitti360Sequence` reads the calibration, poses, scan list and static windows and
chains velodyne -> world (``T_world_velo = T_world_pose @ T_pose_cam0 @ inv(T_velo_cam0)``).
:class:`FrameRenderer` turns one frame into its BEV pair:

* OL (``lidar``): the frame's scan, labelled from the aggregated map
  (:mod:`stages.render.label_transfer`), vegetation and sky dropped, rasterised;
* GT (``gt``): the aggregated map (static windows around the frame) rasterised around the
  same pose.

Both are ego-centred and heading-up (:mod:`stages.core.geometry`). A renderer keeps at most
``cache_windows`` static windows in memory, so memory does not grow with sequence length.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from stages.core.errors import InputError
from stages.core.geometry import BevGeometry, ego_from_sensor, invert_rigid, transform_points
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

    def fingerprint(self) -> str:
        """What a render's resumable parts depend on (:meth:`~stages.io.kitti360.SequencePaths.fingerprint`)."""
        return self.paths.fingerprint()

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
    """One static window in memory: a k-d tree for labels, and its points bucketed on a 2D grid."""

    tree: cKDTree
    labels: np.ndarray
    xyz_by_cell: np.ndarray  # points sorted by grid cell (row-major)
    labels_by_cell: np.ndarray
    cell_start: np.ndarray  # (rows * cols + 1,) CSR offsets
    grid_origin: np.ndarray  # (2,) world x, y of cell (0, 0)
    grid_shape: tuple[int, int]  # rows (y), cols (x)
    bbox: np.ndarray  # (4,) xmin, ymin, xmax, ymax

    CELL_M = 8.0

    @classmethod
    def build(cls, xyz: np.ndarray, labels: np.ndarray) -> _Window:
        lo = xyz[:, :2].min(axis=0) if len(xyz) else np.zeros(2)
        hi = xyz[:, :2].max(axis=0) if len(xyz) else np.zeros(2)
        cols = int((hi[0] - lo[0]) // cls.CELL_M) + 1
        rows = int((hi[1] - lo[1]) // cls.CELL_M) + 1
        cell = ((xyz[:, 1] - lo[1]) // cls.CELL_M).astype(np.int64) * cols + ((xyz[:, 0] - lo[0]) // cls.CELL_M).astype(
            np.int64
        )
        order = np.argsort(cell, kind="stable")
        start = np.zeros(rows * cols + 1, dtype=np.int64)
        np.cumsum(np.bincount(cell, minlength=rows * cols), out=start[1:])
        bbox = np.r_[lo, hi] if len(xyz) else np.array([np.inf, np.inf, -np.inf, -np.inf])
        tree = cKDTree(xyz, balanced_tree=False, compact_nodes=False)
        return cls(tree, labels, xyz[order], labels[order], start, lo, (rows, cols), bbox)

    def ranges_in(self, xmin: float, ymin: float, xmax: float, ymax: float) -> tuple[np.ndarray, np.ndarray]:
        """Index ranges of ``xyz_by_cell`` covering the world box (one range per grid row)."""
        rows, cols = self.grid_shape
        c0 = max(0, int((xmin - self.grid_origin[0]) // self.CELL_M))
        c1 = min(cols - 1, int((xmax - self.grid_origin[0]) // self.CELL_M))
        r0 = max(0, int((ymin - self.grid_origin[1]) // self.CELL_M))
        r1 = min(rows - 1, int((ymax - self.grid_origin[1]) // self.CELL_M))
        if c1 < c0 or r1 < r0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        r = np.arange(r0, r1 + 1)
        return self.cell_start[r * cols + c0], self.cell_start[r * cols + c1 + 1]


@dataclass(frozen=True)
class RenderConfig:
    """Options of the frame renderer.

    Attributes
    ----------
    label_radius_m
        a scan point takes the label of the nearest aggregated point within this.
    cache_windows
        static windows kept in memory at once (never fewer than one frame needs: a frame in the
        overlap of two windows needs both and their two neighbours; with 3 such frames
        reloaded a window every frame, 2.4x slower).
    """

    label_radius_m: float = 0.5
    cache_windows: int = 5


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

    def _load(self, w: int, keep: frozenset[int] = frozenset()) -> _Window:
        """Window ``w``, from the cache or the PLY; evicts the least recently used windows
        beyond ``cache_windows``, but none of ``keep`` (the windows the current frame needs)."""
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
        win = _Window.build(xyz, lab)
        self._bbox[w] = win.bbox
        self._cache[w] = win
        for old in [k for k in self._cache if k not in keep and k != w][
            : max(len(self._cache) - self.cfg.cache_windows, 0)
        ]:
            del self._cache[old]
        return win

    def windows_for(self, frame: int, centre_xy: np.ndarray) -> list[int]:
        """Windows whose frame range covers ``frame`` (first), then neighbours that reach into its view."""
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
        return out  # covering windows first: label transfer asks them first

    def render(
        self, frame: int, world_from_velo: np.ndarray, world_from_ego: np.ndarray, timings: dict | None = None
    ) -> RenderedFrame:
        """BEV pair of one frame. ``timings``, when given, accumulates seconds per step."""
        clock = [time.perf_counter()]

        def lap(step: str) -> None:
            now = time.perf_counter()
            if timings is not None:
                timings[step] = timings.get(step, 0.0) + now - clock[0]
            clock[0] = now

        scan = K.read_velodyne_bin(self.paths.velodyne_bin(frame))
        finite = np.all(np.isfinite(scan), axis=1)
        if not finite.all():
            scan = scan[finite]
        needed = self.windows_for(frame, world_from_ego[:2, 3])
        wins = [self._load(w, frozenset(needed)) for w in needed]
        lap("read")
        # One transform for the whole scan (velodyne -> level ego); world only for the queries.
        scan_ego = transform_points(invert_rigid(world_from_ego) @ world_from_velo, scan[:, :3])
        rep = one_per_cell(scan_ego, self.geom)
        query = transform_points(world_from_ego, scan_ego[rep])
        lap("transform")
        labels = nearest_labels(query, [w.tree for w in wins], [w.labels for w in wins], self.cfg.label_radius_m)
        lap("label")
        lidar = bev_from_points(scan_ego[rep], labels, self.geom)
        lap("raster_ol")
        # GT: the aggregated points of the grid cells under the (rotated) view square.
        c, s = abs(world_from_ego[0, 0]), abs(world_from_ego[1, 0])
        reach = self.geom.half_extent_m * (c + s) + 0.5
        cx, cy = world_from_ego[0, 3], world_from_ego[1, 3]
        canvas = BevCanvas(self.geom, world_from_ego)
        for w in wins:
            starts, stops = w.ranges_in(cx - reach, cy - reach, cx + reach, cy + reach)
            canvas.add(w.xyz_by_cell, w.labels_by_cell, starts, stops)
        lap("raster_gt")
        return RenderedFrame(lidar, canvas.image, len(scan), float(np.count_nonzero(labels)) / max(len(rep), 1))
