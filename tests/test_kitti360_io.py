import numpy as np
import pytest

from stages.core.errors import InputError
from stages.io import kitti360 as K
from tests.handmade import POSE_FROM_CAM0, VELO_FROM_CAM0, world_from_pose, write_fixture


def test_bin_round_trip_and_bad_size(tmp_path):
    pts = np.random.default_rng(0).normal(size=(10, 4)).astype(np.float32)
    p = tmp_path / "0000000000.bin"
    K.write_velodyne_bin(p, pts)
    assert p.stat().st_size == 160
    assert np.array_equal(K.read_velodyne_bin(p), pts)
    p.write_bytes(p.read_bytes()[:-3])
    with pytest.raises(InputError, match="not a multiple of 16"):
        K.read_velodyne_bin(p)


def test_ply_writer_is_kitti360_byte_layout(tmp_path):
    p = tmp_path / "0000000000_0000000010.ply"
    n = 7
    arrays = {name: np.arange(n) for name, _ in K.STATIC_PLY_FIELDS}
    K.write_static_ply(p, arrays)
    raw = p.read_bytes()
    header, _, body = raw.partition(b"end_header\n")
    lines = header.decode().splitlines()
    assert lines[:3] == ["ply", "format binary_little_endian 1.0", f"element vertex {n}"]
    assert lines[3:] == [f"property {t} {name}" for name, t in K.STATIC_PLY_FIELDS]
    assert len(body) == 28 * n
    back = K.read_ply(p, tuple(name for name, _ in K.STATIC_PLY_FIELDS))
    assert back["semantic"].dtype == np.int32 and list(back["semantic"]) == list(range(n))


def test_ply_missing_field_and_truncation(tmp_path):
    p = tmp_path / "w.ply"
    p.write_bytes(
        b"ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
        + b"\0" * 24
    )
    with pytest.raises(InputError, match="lacks required field.*semantic"):
        K.read_ply(p)
    q = tmp_path / "t.ply"
    q.write_bytes(
        b"ply\nformat binary_little_endian 1.0\nelement vertex 5\nproperty float x\nproperty float y\nproperty float z\nproperty int semantic\nend_header\n"
        + b"\0" * 16
    )
    with pytest.raises(InputError, match="truncated"):
        K.read_ply(q)
    r = tmp_path / "a.ply"
    r.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 0\nend_header\n")
    with pytest.raises(InputError, match="binary_little_endian"):
        K.read_ply(r)
    s = tmp_path / "n.ply"
    s.write_bytes(b"not a ply")
    with pytest.raises(InputError, match="not a PLY"):
        K.read_ply(s)


def test_ply_big_endian_and_other_order(tmp_path):
    p = tmp_path / "b.ply"
    rec = np.zeros(3, dtype=[("semantic", ">i4"), ("z", ">f4"), ("y", ">f4"), ("x", ">f4")])
    rec["semantic"] = [7, 8, 11]
    rec["x"] = [1.5, 2.5, 3.5]
    header = b"ply\nformat binary_big_endian 1.0\nelement vertex 3\nproperty int semantic\nproperty float z\nproperty float y\nproperty float x\nend_header\n"
    p.write_bytes(header + rec.tobytes())
    back = K.read_ply(p)
    assert list(back["semantic"]) == [7, 8, 11] and list(back["x"]) == [1.5, 2.5, 3.5]


def test_poses_parse_and_errors(tmp_path):
    p = tmp_path / "poses.txt"
    p.write_text("3 1 0 0 5 0 1 0 6 0 0 1 7\n\n9 1 0 0 1 0 1 0 2 0 0 1 3\n")
    frames, t = K.read_poses(p)
    assert list(frames) == [3, 9] and t.shape == (2, 4, 4) and t[0, 0, 3] == 5 and t[1, 3, 3] == 1
    p.write_text("3 1 0 0 5 0 1 0 6 0 0 1\n")
    with pytest.raises(InputError, match="line 1 has 12 numbers"):
        K.read_poses(p)
    p.write_text("3 1 0 0 nan 0 1 0 6 0 0 1 7\n")
    with pytest.raises(InputError, match="NaN"):
        K.read_poses(p)
    p.write_text("5 1 0 0 5 0 1 0 6 0 0 1 7\n4 1 0 0 5 0 1 0 6 0 0 1 7\n")
    with pytest.raises(InputError, match="increasing"):
        K.read_poses(p)
    p.write_text("")
    with pytest.raises(InputError, match="no poses"):
        K.read_poses(p)


def test_calibration_and_chain_on_handmade_fixture(tmp_path):
    root = write_fixture(tmp_path / "K")
    paths = K.SequencePaths(root, 0)
    assert paths.missing() == []
    cams = K.read_calib_cam_to_pose(paths.calib_cam_to_pose)
    assert np.allclose(cams["image_00"], POSE_FROM_CAM0)
    velo = K.read_calib_cam_to_velo(paths.calib_cam_to_velo)
    assert np.allclose(velo, VELO_FROM_CAM0)
    frames, wfp = K.read_poses(paths.poses)
    assert list(frames) == [0, 1, 3, 4]
    wfv = K.world_from_velodyne(wfp, cams["image_00"], velo)
    assert np.allclose(wfv[:, :3, 3], [[100, 50 + 2 * f, 1.73] for f in (0, 1, 3, 4)])
    assert np.allclose(wfv[0, :3, 0], [0, 1, 0])  # velodyne forward = world north
    assert list(K.velodyne_frames(paths.velodyne_dir)) == [0, 1, 2, 3, 4]
    (windows,) = K.list_static_windows(paths.static_dir)
    assert (windows.start, windows.end) == (0, 4)
    assert np.allclose(world_from_pose(0)[:3, :3] @ np.array([1, 0, 0]), [0, 1, 0])


def test_bad_calibration_lines(tmp_path):
    p = tmp_path / "calib_cam_to_pose.txt"
    p.write_text("image_01: 1 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(InputError, match="image_00"):
        K.read_calib_cam_to_pose(p)
    p.write_text("image_00 1 0 0\n")
    with pytest.raises(InputError, match="line 1"):
        K.read_calib_cam_to_pose(p)
    q = tmp_path / "calib_cam_to_velo.txt"
    q.write_text("1 2 3\n")
    with pytest.raises(InputError, match="12"):
        K.read_calib_cam_to_velo(q)
