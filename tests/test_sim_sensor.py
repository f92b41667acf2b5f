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


def test_the_scene_s_gt_agrees_with_the_frames_gt_where_the_log_knows_it(tiny_frames: Path) -> None:
    from stages.sim.scene_gt import scene_gt_bev
    from stages.sim.sensor import SimSensor

    sensor = SimSensor.of(TINY_SPEC)
    with open_frames(tiny_frames) as f:
        poses, gt = f["pose"][...], f["gt"][...]
    same = known = scene_knows = 0
    for k in np.linspace(0, len(gt) - 1, 6).astype(int):
        scene = scene_gt_bev(sensor.town.scene, poses[k], TINY_GEOM)
        logged = gt[k] > 0
        known += int(logged.sum())
        scene_knows += int((scene[logged] > 0).sum())
        same += int((scene[logged] == gt[k][logged]).sum())
        assert (scene > 0).sum() > logged.sum()  # the scene knows more than the log
    assert scene_knows / known > 0.95
    assert same / known > 0.88, same / known  # edges of 0.8 m pixels differ; classes do not
    moved = poses[10].copy()
    moved[:2, 3] += 4.0 * moved[:2, 1]  # 4 m to the ego's left: the check can say "different"
    scene = scene_gt_bev(sensor.town.scene, moved, TINY_GEOM)
    logged = gt[10] > 0
    assert (scene[logged] == gt[10][logged]).mean() < 0.8
