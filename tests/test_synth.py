import json
from dataclasses import replace

import numpy as np

from stages.core import labels as L
from stages.io import kitti360 as K
from stages.synth.generate import VoxelAccumulator, generate_sequence, marker_path, window_ranges
from stages.synth.lidar import LidarConfig, index_scene, simulate_scan
from stages.synth.town import STYLES, Scene, TownConfig, make_road_graph, make_route, make_town
from tests.conftest import TINY_SPEC


def _flat_scene(boxes=()):
    ground = np.full((400, 400), L.ROAD, dtype=np.uint8)
    b = np.array([(*bx, 0.0)[:9] for bx, _ in boxes], dtype=np.float64).reshape(-1, 9)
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
    town = make_town(TownConfig(grid_nodes=(5, 5)), seed=1000)
    g, sc = town.graph, town.scene
    degrees = np.array([g.degree(n) for n in range(len(g.nodes))])
    assert (degrees == 1).any() and (degrees == 3).any() and (degrees == 4).any()
    assert {s.style for s in g.streets} == {"inner-city", "suburb"}  # "mixed": per street
    for st in g.streets:  # every street within its style's ranges
        style = STYLES[st.style]
        assert style.road_width_m[0] <= st.width_m <= style.road_width_m[1]
        assert style.sidewalk_m[0] <= st.sidewalk_m <= style.sidewalk_m[1]
    # Parked cars line most curbs: vehicles whose long side runs along a street, near its curb.
    vehicles = np.isin(sc.box_labels, (L.CAR, L.TRUCK)) & (sc.boxes[:, 6] == 0.0)
    parked_sides = sum(st.parking[0] + st.parking[1] for st in g.streets)
    assert parked_sides >= 1.2 * len(g.streets)
    assert vehicles.sum() > 3 * parked_sides  # several vehicles per parking lane
    lengths = 2 * sc.boxes[vehicles, 4]
    assert (lengths > 4.9).any() and (lengths > 6.5).any() and np.median(lengths) < 4.9  # vans, trucks, mostly cars
    # Facades: buildings have windows the lidar sees through, and balconies above the sidewalk.
    buildings = sc.box_labels == L.BUILDING
    assert (sc.boxes[buildings, 8] > 0).mean() > 0.5 and (sc.boxes[buildings, 6] > 2.0).any()
    heights = sc.boxes[buildings & (sc.boxes[:, 6] == 0), 7]
    assert heights.min() >= 6.0 and heights.max() <= 22.0
    present = set(sc.box_labels.tolist()) | set(sc.cylinder_labels.tolist()) | set(sc.sphere_labels.tolist())
    assert {L.BUILDING, L.WALL, L.FENCE, L.POLE, L.TRAFFIC_SIGN, L.VEGETATION, L.CAR, L.TRUCK} <= present
    ground, counts = np.unique(sc.ground, return_counts=True)
    share = dict(zip(ground.tolist(), counts / counts.sum(), strict=True))
    assert {L.ROAD, L.SIDEWALK, L.GROUND, L.VEGETATION} <= set(share)
    assert share.get(L.TERRAIN, 0.0) < 0.01  # little bare terrain: gardens are vegetation


def test_styles_differ_the_way_their_names_say():
    inner = make_town(TownConfig(grid_nodes=(4, 4), style="inner-city"), seed=7)
    suburb = make_town(TownConfig(grid_nodes=(4, 4), style="suburb"), seed=7)
    assert {s.style for s in inner.graph.streets} == {"inner-city"}
    assert np.mean(inner.graph.widths_m) > np.mean(suburb.graph.widths_m)
    assert np.mean([s.setback_m for s in suburb.graph.streets]) > np.mean([s.setback_m for s in inner.graph.streets])
    cars = lambda t: int((t.scene.box_labels == L.CAR).sum())  # noqa: E731
    assert cars(inner) > cars(suburb)


def test_route_keeps_clear_of_parked_cars():
    town = make_town(TownConfig(grid_nodes=(4, 4), style="inner-city"), seed=3)
    route = make_route(town.graph, 800.0, np.random.default_rng(0))
    b = town.scene.boxes[np.isin(town.scene.box_labels, (L.CAR, L.TRUCK))]
    rel = route.xy[::2, None, :] - b[None, :, :2]
    lx = rel[..., 0] * b[None, :, 2] + rel[..., 1] * b[None, :, 3]  # in each vehicle's own frame
    ly = -rel[..., 0] * b[None, :, 3] + rel[..., 1] * b[None, :, 2]
    d = np.hypot(np.maximum(np.abs(lx) - b[None, :, 4], 0), np.maximum(np.abs(ly) - b[None, :, 5], 0))
    assert d.min() > 1.0  # the ego's centre stays more than its half-width (0.9 m) from every parked vehicle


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
    acc = VoxelAccumulator(0.5, capacity=8)  # small: it must grow (and keep what it had)
    pts = np.array([[0.1, 0.1, 0.1], [0.2, 0.2, 0.2], [0.7, 0.1, 0.1], [-0.1, 0.0, 0.0]], np.float32)
    acc.add(np.eye(4), pts, np.array([7, 8, 9, 10], np.uint8))
    acc.add(np.eye(4), pts + 0.01, np.array([1, 1, 1, 1], np.uint8))
    shifted = np.eye(4)
    shifted[0, 3] = 10.0  # the same points seen from a pose 10 m along x: new voxels, in the world frame
    acc.add(shifted, pts, np.array([2, 2, 2, 2], np.uint8))
    xyz, lab = acc.result()
    assert lab.tolist() == [7, 9, 10, 2, 2, 2]  # first seen, in order
    assert np.allclose(xyz[3], [10.1, 0.1, 0.1])
    rng = np.random.default_rng(0)
    many = rng.uniform(0, 20, (5000, 3)).astype(np.float32)
    acc = VoxelAccumulator(0.5, capacity=16)
    acc.add(np.eye(4), many, np.ones(5000, np.uint8))
    voxels = {tuple(v) for v in np.floor(many / 0.5).astype(int).tolist()}
    assert acc.result()[0].shape == (len(voxels), 3)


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
    sensor = json.loads(marker_path(tiny_root, 0).read_text())["sensor"]["lidar"]
    assert 1.65 <= sensor["mount_height_m"] <= 1.85  # drawn from the seed (domain randomisation) ...
    assert np.allclose(wfv[:, 2, 3], sensor["mount_height_m"], atol=0.01)  # ... and in the calibration files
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
    # And a different seed is a different town (the comparison above could not pass by accident).
    third = tmp_path / "other_seed"
    generate_sequence(third, 0, replace(TINY_SPEC, seed=TINY_SPEC.seed + 1))
    assert K.SequencePaths(third, 0).poses.read_bytes() != a.poses.read_bytes()


def test_generation_does_not_depend_on_the_thread_count(tiny_root, tmp_path):
    """``reproduce`` generates towns side by side on one numba thread each: the files must be
    those of a generation on every core (the ray caster runs in parallel over columns)."""
    import numba

    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        generate_sequence(tmp_path / "one", 0, TINY_SPEC)
    finally:
        numba.set_num_threads(threads)
    a, b = K.SequencePaths(tiny_root, 0), K.SequencePaths(tmp_path / "one", 0)
    scans = sorted(a.velodyne_dir.iterdir())
    assert scans and [p.name for p in scans] == [p.name for p in sorted(b.velodyne_dir.iterdir())]
    assert all(p.read_bytes() == (b.velodyne_dir / p.name).read_bytes() for p in scans)
    wa, wb = K.list_static_windows(a.static_dir), K.list_static_windows(b.static_dir)
    assert [w.path.read_bytes() for w in wa] == [w.path.read_bytes() for w in wb]
