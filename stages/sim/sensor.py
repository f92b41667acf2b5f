"""The lidar of a closed loop: a sequence's town and sensor, cast from any pose the car reaches.

``synth`` casts its scans along a logged route and writes them; ``render`` then labels each
point by the nearest point of the aggregated map, which needs that route. A car that drives its
own plans leaves the route, so here each point keeps the label of the surface its ray hit (the
ray caster knows it). Everything else is ``synth``'s and ``render``'s: the same town
(``make_town`` of the sequence's spec and seed), the same drawn sensor (``draw_sensor``: dropout,
noise, dead beams, mount height and tilt), the same rig, and the same rasterisation (one point
per BEV cell, ``bev_from_points``, in the level ego frame of ``ego_from_sensor``). At a logged
pose with ``synth``'s seed for that frame the points are ``synth``'s own.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages.core.geometry import BevGeometry, ego_from_sensor, invert_rigid, transform_points
from stages.render.bev import bev_from_points, one_per_cell
from stages.synth.generate import SequenceSpec, draw_sensor, rig_calibration
from stages.synth.lidar import LidarConfig, SceneIndex, index_scene, simulate_scan
from stages.synth.town import Town, make_town


@dataclass(frozen=True)
class SimSensor:
    """A sequence's town and lidar."""

    town: Town
    index: SceneIndex
    lidar: LidarConfig
    pose_from_velo: np.ndarray  # (4, 4): the KITTI-360 pose frame from the velodyne's
    seed: int

    @classmethod
    def of(cls, spec: SequenceSpec) -> SimSensor:
        """The town and sensor ``synth`` generates for ``spec`` (``sequence_spec(seq)``)."""
        town = make_town(spec.town, spec.seed)
        lidar, rig = draw_sensor(spec, np.random.default_rng(spec.seed + 17))
        cams, velo_from_cam0 = rig_calibration(rig)
        return cls(town, index_scene(town.scene), lidar, cams["image_00"] @ np.linalg.inv(velo_from_cam0), spec.seed)

    def frame_seed(self, frame: int) -> int:
        """The ray noise's seed ``synth`` uses for frame ``frame``."""
        return self.seed * 100003 + frame

    def scan_bev(self, world_from_pose: np.ndarray, geom: BevGeometry, seed: int) -> np.ndarray:
        """(H, W) uint8 KITTI-360 ids: the scan from the car's pose ``world_from_pose`` (4, 4;
        KITTI-360's pose frame), each point labelled by what it hit; 0 where no point fell."""
        world_from_velo = np.asarray(world_from_pose, np.float64) @ self.pose_from_velo
        points, labels = simulate_scan(self.index, world_from_velo, self.lidar, seed)
        world_from_ego = ego_from_sensor(world_from_velo)
        xyz_ego = transform_points(invert_rigid(world_from_ego) @ world_from_velo, points[:, :3])
        keep = one_per_cell(xyz_ego, geom)
        return bev_from_points(xyz_ego[keep], labels[keep], geom)
