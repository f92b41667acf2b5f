"""Read one SemanticKITTI sequence and render its frames (``occplan render --dataset semantickitti``).

SemanticKITTI labels every scan itself (:mod:`stages.io.semantickitti`), so no label transfer
is needed:

* OL (``lidar``): the frame's own scan and labels, mapped onto occplan's classes
  (:data:`stages.core.labels.SEMANTICKITTI_TO_ID`); a moving object is an obstacle of its class
  (a moving car is a car); vegetation and sky dropped as for KITTI-360; rasterised.
* GT (``gt``): the labelled scans of the :attr:`SemanticKittiConfig.window_frames` frames on
  either side, in the world frame, moving classes left out (a car that drove by is not part
  of the map), rasterised around the frame's pose.

Poses chain as the dataset documents: the velodyne's pose is ``inv(Tr) . P_i . Tr``.
"""

from __future__ import annotations

import hashlib
import os
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stages.core import labels as L
from stages.core.errors import InputError
from stages.core.geometry import BevGeometry, ego_from_sensor, invert_rigid, transform_points
from stages.io import semantickitti as S
from stages.render.bev import BevCanvas, bev_from_points, one_per_cell
from stages.render.sequence import FramePlan, RenderedFrame


@dataclass(frozen=True)
class SemanticKittiConfig:
    """Options of the SemanticKITTI renderer.

    Attributes
    ----------
    window_frames
        scans on either side of a frame aggregated into its GT (SemanticKITTI records at
        10 Hz: 100 scans is about 10 s of driving either way, enough to map the view square
        of 51.2 m in front and behind at urban speeds).
    every
        of those, every ``every``-th scan (neighbouring scans overlap almost entirely).
    cache_scans
        labelled scans kept in memory at once.
    """

    window_frames: int = 100
    every: int = 2
    cache_scans: int = 256


class SemanticKittiSequence:
    """One sequence of a SemanticKITTI copy: its scans, poses and calibration, checked."""

    def __init__(self, root: str | Path, seq: int) -> None:
        self.paths = S.SequencePaths(Path(root), seq)
        if not self.paths.folder.is_dir():
            raise InputError(Path(root), f"is not a SemanticKITTI copy with sequence {seq:02d}: no "
                             f"sequences/{seq:02d}/ folder")  # fmt: skip
        self.frames = S.scan_frames(self.paths)
        self.calib = S.read_calib(self.paths.calib)
        self.camera_poses = S.read_poses(self.paths.poses, n_scans=len(self.frames))
        if not self.paths.labels_dir.is_dir():
            raise InputError(self.paths.labels_dir, f"no such folder: sequence {seq:02d} has no labels (SemanticKITTI "
                             "labels sequences 00-10)")  # fmt: skip

    def plan(self, first: int | None = None, last: int | None = None) -> FramePlan:
        """Every scan (each has a pose), optionally limited to ``first..last``."""
        keep = np.ones(len(self.frames), bool)
        if first is not None:
            keep &= self.frames >= first
        if last is not None:
            keep &= self.frames <= last
        world_from_velo = S.velodyne_poses(self.camera_poses, self.calib["Tr"])[keep]
        empty = np.zeros(0, np.int64)
        return FramePlan(self.frames[keep], world_from_velo, ego_from_sensor(world_from_velo), empty, empty)

    def fingerprint(self) -> str:
        """A cheap identity of the sequence's files, as KITTI-360's: SHA-256 of the calibration and
        poses, plus name, size and mtime of every scan and label file (stat only, no reading).
        Finished render ranges are reused only while it is unchanged."""
        h = hashlib.sha256()
        for p in (self.paths.calib, self.paths.poses):
            h.update(p.name.encode() + hashlib.sha256(p.read_bytes()).digest())
        for folder in (self.paths.velodyne_dir, self.paths.labels_dir):
            with os.scandir(folder) as entries:
                for e in sorted(entries, key=lambda e: e.name):
                    st = e.stat()
                    h.update(f"{e.name}:{st.st_size}:{st.st_mtime_ns};".encode())
        return h.hexdigest()


def mapped_labels(path: Path, semantic: np.ndarray) -> np.ndarray:
    """(N,) uint8 occplan class ids of a scan's raw SemanticKITTI ids; an id the dataset does not
    define is refused naming the ``.label`` file."""
    known = L.SEMANTICKITTI_KNOWN[semantic]
    if not known.all():
        raise InputError(path, f"holds the label id {int(semantic[~known][0])}, which SemanticKITTI does not define")
    return L.SEMANTICKITTI_TO_ID[semantic]


class SemanticKittiRenderer:
    """Renders frames of one sequence; keeps the labelled scans of the window in world coordinates."""

    def __init__(self, root: str | Path, seq: int, geom: BevGeometry,
                 cfg: SemanticKittiConfig = SemanticKittiConfig()) -> None:  # noqa: B008  # fmt: skip
        self.sequence = SemanticKittiSequence(root, seq)
        self.world_from_velo = S.velodyne_poses(self.sequence.camera_poses, self.sequence.calib["Tr"])
        self.geom = geom
        self.cfg = cfg
        self._cache: OrderedDict[int, tuple[np.ndarray, np.ndarray]] = OrderedDict()

    def _scan(self, frame: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(N, 3) velodyne points, (N,) occplan ids and (N,) moving flags of one scan."""
        paths = self.sequence.paths
        pts = S.read_velodyne_bin(paths.scan(frame))
        sem, _ = S.read_labels(paths.label(frame), n_points=len(pts))
        return pts[:, :3].astype(np.float64), mapped_labels(paths.label(frame), sem), sem >= L.SEMANTICKITTI_MOVING

    def _static_world(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """The static points of scan ``frame`` in the world frame, and their ids (cached)."""
        if frame in self._cache:
            self._cache.move_to_end(frame)
            return self._cache[frame]
        xyz, ids, moving = self._scan(frame)
        keep = ~moving & ~np.isin(ids, L.DROPPED_AT_RENDER) & (ids != L.UNLABELED)
        world = transform_points(self.world_from_velo[frame], xyz[keep])
        self._cache[frame] = (world, ids[keep])
        while len(self._cache) > self.cfg.cache_scans:
            self._cache.popitem(last=False)
        return self._cache[frame]

    def window(self, frame: int) -> list[int]:
        """The scans aggregated into frame ``frame``'s GT."""
        n = len(self.sequence.frames)
        lo, hi = max(0, frame - self.cfg.window_frames), min(n - 1, frame + self.cfg.window_frames)
        return sorted({*range(lo, hi + 1, self.cfg.every), frame})

    def render(self, frame: int, world_from_velo: np.ndarray, world_from_ego: np.ndarray,
               timings: dict | None = None) -> RenderedFrame:  # fmt: skip
        """BEV pair of one frame (``timings`` is accepted for the KITTI-360 renderer's interface)."""
        xyz, ids, _ = self._scan(frame)
        keep = ~np.isin(ids, L.DROPPED_AT_RENDER)
        scan_ego = transform_points(invert_rigid(world_from_ego) @ world_from_velo, xyz[keep])
        rep = one_per_cell(scan_ego, self.geom)
        rep_ids = ids[keep][rep]
        lidar = bev_from_points(scan_ego[rep], rep_ids, self.geom)
        canvas = BevCanvas(self.geom, world_from_ego)
        for k in self.window(frame):
            canvas.add(*self._static_world(k))  # the raster skips what falls outside the view (no copy here)
        labelled = float(np.count_nonzero(rep_ids)) / max(len(rep), 1)
        return RenderedFrame(lidar, canvas.image, len(xyz), labelled)
