"""The closed loop's lidar (stages.sim.sensor) sees what synth + render wrote at the same poses."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from stages.io import kitti360 as K
from stages.io.frames import open_frames
from tests.conftest import TINY_GEOM, TINY_SPEC


def test_the_sim_scan_at_logged_poses_is_the_frames_scan(tiny_root: Path, tiny_frames: Path) -> None:
    from stages.sim.sensor import SimSensor

    sensor = SimSensor.of(TINY_SPEC)
    pose_ids, world_from_pose = K.read_poses(K.SequencePaths(tiny_root, 0).poses)
    with open_frames(tiny_frames) as f:
        frame_ids, lidar = f["frame"][...], f["lidar"][...]
    agree, known_both, known_either = 0, 0, 0
    for k in np.linspace(0, len(frame_ids) - 1, 6).astype(int):
        fid = int(frame_ids[k])
        pose = world_from_pose[int(np.searchsorted(pose_ids, fid))]
        sim = sensor.scan_bev(pose, TINY_GEOM, sensor.frame_seed(fid))
        logged = lidar[k]
        both = (sim > 0) & (logged > 0)
        known_both += int(both.sum())
        known_either += int(((sim > 0) | (logged > 0)).sum())
        agree += int((sim[both] == logged[both]).sum())
    # The same points fall in the same cells; only the labels' source differs (the ray's truth
    # against render's nearest aggregated point), and render leaves unlabelled what it cannot match.
    assert known_both / known_either > 0.9, (known_both, known_either)
    assert agree / known_both > 0.9, agree / known_both


def test_a_scan_from_another_pose_does_not_agree(tiny_root: Path, tiny_frames: Path) -> None:
    # The other side of the agreement test: the yardstick it uses can say "different".
    from stages.sim.sensor import SimSensor

    sensor = SimSensor.of(TINY_SPEC)
    pose_ids, world_from_pose = K.read_poses(K.SequencePaths(tiny_root, 0).poses)
    with open_frames(tiny_frames) as f:
        fid, logged = int(f["frame"][10]), f["lidar"][10]
    moved = world_from_pose[int(np.searchsorted(pose_ids, fid))].copy()
    moved[:3, 3] += moved[:3, 1] * 4.0  # 4 m along the pose frame's y axis: sideways
    sim = sensor.scan_bev(moved, TINY_GEOM, sensor.frame_seed(fid))
    both = (sim > 0) & (logged > 0)
    assert both.sum() / ((sim > 0) | (logged > 0)).sum() < 0.8
