import math

import numpy as np

from stages import labels as L
from stages.io import kitti360 as K
from stages.synth.generate import VoxelAccumulator, generate_sequence, window_ranges
from stages.synth.lidar import LidarConfig, index_scene, simulate_scan
from stages.synth.town import Scene, TownConfig, make_road_graph, make_town
from tests.conftest import TINY_SPEC


def _flat_scene(boxes=()):
    ground = np.full((400, 400), L.ROAD, dtype=np.uint8)
    b = np.array([bx for bx, _ in boxes], dtype=np.float64).reshape(-1, 8)
    lab = np.array([lb for _, lb in boxes], dtype=np.uint8)
    return Scene(
        b,
        lab,
        np.zeros((0, 5)),
        np.zeros(0, np.uint8),
        np.zeros((0, 4)),
        np.zeros(0, np.uint8),
        ground,
        (-100.0, -100.0),
        0.5,
    )


def _pose(x=0.0, y=0.0, z=1.73):
    t = np.eye(4)
    t[:3, 3] = (x, y, z)
    return t


def test_ground_rings_follow_beam_elevations():
    cfg = LidarConfig(azimuth_res_deg=1.0, dropout=0.0, range_noise_m=0.0)
    pts, lab = simulate_scan(index_scene(_flat_scene()), _pose(), cfg, seed=0)
    assert (lab == L.ROAD).all()
    r = np.hypot(pts[:, 0], pts[:, 1])
    elev = np.radians(cfg.elevations_deg())
    expected = 1.73 / np.tan(-elev[elev < -np.radians(1.0)])
    expected = expected[(expected > cfg.min_range_m) & (expected < 100)]
    for e in expected[::8]:
        assert np.min(np.abs(r - e)) < 1e-3 * e + 1e-3
    assert np.allclose(pts[:, 2], -1.73, atol=1e-4)
    # Density falls with range: ring spacing grows.
    assert np.sum(r < 10) > np.sum((r > 30) & (r < 40))


def test_a_wall_occludes_what_is_behind_it():
    wall = ((10.0, 0.0, 1.0, 0.0, 0.2, 5.0, 0.0, 3.0), L.WALL)  # 10 m ahead, 10 m wide, 3 m high
    cfg = LidarConfig(azimuth_res_deg=0.5, dropout=0.0, range_noise_m=0.0)
    pts, lab = simulate_scan(index_scene(_flat_scene([wall])), _pose(), cfg, seed=0)
    hits = pts[lab == L.WALL]
    assert len(hits) > 50 and np.allclose(hits[:, 0], 9.8, atol=1e-3)
    behind = (pts[:, 0] > 10.5) & (np.abs(pts[:, 1]) < 3.0) & (lab == L.ROAD)
    assert behind.sum() == 0
    beside = (pts[:, 0] > 10.5) & (np.abs(pts[:, 1]) > 8.0) & (lab == L.ROAD)
    assert beside.sum() > 0


def test_scan_size_and_dropout():
    town = make_town(TownConfig(grid_nodes=(3, 3)), seed=1)
    idx = index_scene(town.scene)
    node = town.graph.nodes[4]
    full = LidarConfig()
    pts, _ = simulate_scan(idx, _pose(node[0], node[1]), full, seed=0)
    assert full.n_azimuth() == 2083 and len(full.elevations_deg()) == 64
    assert 60_000 < len(pts) < 64 * 2083 and pts.dtype == np.float32 and pts.shape[1] == 4
    assert np.all((pts[:, 3] >= 0) & (pts[:, 3] <= 1))
    r = np.linalg.norm(pts[:, :3], axis=1)
    assert r.max() <= full.max_range_m + 0.2
    nodrop, _ = simulate_scan(idx, _pose(node[0], node[1]), LidarConfig(dropout=0.0), seed=0)
    assert 0.9 * len(nodrop) < len(pts) < 0.99 * len(nodrop)


def test_town_has_what_the_issue_asks_for():
    cfg = TownConfig()
    town = make_town(cfg, seed=1000)
    g = town.graph
    degrees = np.array([g.degree(n) for n in range(len(g.nodes))])
    assert (degrees == 1).any() and (degrees == 3).any() and (degrees == 4).any()
    assert min(g.widths_m) >= 6.0 and max(g.widths_m) <= 12.0

    def bulge(p):
        d, r = p[-1] - p[0], p - p[0]
        return np.max(np.abs(d[0] * r[:, 1] - d[1] * r[:, 0])) / np.hypot(*d)

    curved = [p for p in g.polylines if bulge(p) > 3.0]
    assert curved
    present = (
        set(town.scene.box_labels.tolist())
        | set(town.scene.cylinder_labels.tolist())
        | set(town.scene.sphere_labels.tolist())
    )
    assert {L.BUILDING, L.WALL, L.FENCE, L.POLE, L.TRAFFIC_SIGN, L.VEGETATION, L.CAR} <= present
    heights = town.scene.boxes[town.scene.box_labels == L.BUILDING][:, 7]
    assert heights.min() >= 6.0 and heights.max() <= 25.0
    ground = set(np.unique(town.scene.ground).tolist())
    assert {L.ROAD, L.SIDEWALK, L.TERRAIN, L.PARKING} <= ground


def test_graph_is_deterministic():
    a = make_road_graph(TownConfig(), np.random.default_rng(3))
    b = make_road_graph(TownConfig(), np.random.default_rng(3))
    assert a.edges == b.edges and all(np.array_equal(p, q) for p, q in zip(a.polylines, b.polylines, strict=True))


def test_window_ranges_overlap_and_cover():
    s = np.arange(0, 1000.0, 1.0)
    w = window_ranges(s, 200.0, 10.0)
    assert w[0][0] == 0 and w[-1][1] == 999
    for (a0, a1), (b0, _b1) in zip(w, w[1:], strict=False):
        assert 8.0 <= s[a1] - s[b0] <= 12.0 and b0 > a0
        assert 195 <= s[a1] - s[a0] <= 201


def test_voxel_accumulator_keeps_one_point_per_voxel():
    acc = VoxelAccumulator(0.5)
    pts = np.array([[0.1, 0.1, 0.1], [0.2, 0.2, 0.2], [0.7, 0.1, 0.1], [-0.1, 0.0, 0.0]])
    acc.add(pts, np.array([7, 8, 9, 10], np.uint8))
    acc.add(pts + 0.01, np.array([1, 1, 1, 1], np.uint8))
    xyz, lab = acc.result()
    assert len(xyz) == 3 and sorted(lab.tolist()) == [7, 9, 10]


def test_generated_layout(tiny_root):
    p = K.SequencePaths(tiny_root, 0)
    assert p.missing() == []
    frames, poses = K.read_poses(p.poses)
    scans = K.velodyne_frames(p.velodyne_dir)
    assert len(scans) == TINY_SPEC.n_frames and len(frames) < len(scans) and 0 not in frames
    assert len(K.read_velodyne_bin(p.velodyne_bin(5))) > 1000
    windows = K.list_static_windows(p.static_dir)
    assert len(windows) >= 2 and windows[0].start == 0 and windows[-1].end == TINY_SPEC.n_frames - 1
    assert all(b.start <= a.end for a, b in zip(windows, windows[1:], strict=False))
    fields = K.read_ply(windows[0].path, tuple(n for n, _ in K.STATIC_PLY_FIELDS))
    assert (
        fields["x"].dtype == np.float32 and fields["semantic"].dtype == np.int32 and fields["visible"].dtype == np.uint8
    )
    assert (fields["instance"] // 1000 == fields["semantic"]).all()
    cams = K.read_calib_cam_to_pose(p.calib_cam_to_pose)
    assert set(cams) == {"image_00", "image_01", "image_02", "image_03"}
    wfv = K.world_from_velodyne(poses, cams["image_00"], K.read_calib_cam_to_velo(p.calib_cam_to_velo))
    assert np.allclose(wfv[:, 2, 3], 1.73, atol=0.01)  # the lidar rides 1.73 m above the ground
    tilt = np.degrees(np.arccos(np.clip(wfv[:, 2, 2], -1, 1)))
    assert (tilt < 1.0).all() and (tilt > 0.05).all()  # a real calibration is never exactly level


def test_generation_is_deterministic(tiny_root, tmp_path):
    other = tmp_path / "again"
    generate_sequence(other, 0, TINY_SPEC)
    a, b = K.SequencePaths(tiny_root, 0), K.SequencePaths(other, 0)
    assert a.poses.read_bytes() == b.poses.read_bytes()
    assert a.velodyne_bin(7).read_bytes() == b.velodyne_bin(7).read_bytes()
    wa, wb = K.list_static_windows(a.static_dir), K.list_static_windows(b.static_dir)
    assert [w.path.name for w in wa] == [w.path.name for w in wb]
    assert wa[0].path.read_bytes() == wb[0].path.read_bytes()
    assert math.isclose(1.0, 1.0)
