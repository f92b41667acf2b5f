import numpy as np

from stages.core.geometry import BevGeometry
from stages.io.frames import open_frames
from stages.pipelines.render import render_sequence
from stages.render.bev import bev_from_points
from tests.handmade import write_fixture

GEOM = BevGeometry(size_px=64, m_per_px=1.0)  # ego at (32, 32); 1 px = 1 m


def _px(forward_m, left_m):
    col = int(np.floor(32 - left_m + 0.5))
    row = int(np.floor(32 - forward_m + 0.5))
    return row, col


def test_handmade_fixture_renders_correctly(tmp_path):
    root = write_fixture(tmp_path / "K")
    out = tmp_path / "frames.h5"
    summary = render_sequence(root, 0, out, geom=GEOM)
    assert summary.frames == 4 and summary.skipped_no_pose == 1  # frame 2 has no pose
    with open_frames(out) as f:
        assert list(f["frame"][...]) == [0, 1, 3, 4]
        gt, lidar = f["gt"][0], f["lidar"][0]  # car at (100, 50) heading north
        assert np.allclose(f["pose"][0][:3, 3], [100, 50, 1.73])
        # Road ahead, sidewalk at 5 m to each side, terrain beyond.
        assert gt[_px(5, 0)] == 7 and gt[_px(5, 5)] == 8 and gt[_px(5, -5)] == 8 and gt[_px(5, 9)] == 22
        # Building roof 20-25 m ahead, 6-10 m to the left (world x 90-94 is west = left).
        assert gt[_px(22, 8)] == 11 and gt[_px(22, -8)] == 22 and lidar[_px(22, -8)] == 22
        # Vegetation canopy 8-10 m ahead is dropped: the road beneath shows.
        assert gt[_px(9, 0)] == 7
        # The scan is labelled from the map: the same classes where it has points.
        assert lidar[_px(5, 0)] == 7 and lidar[_px(5, 5)] == 8
        assert lidar[_px(22, 8)] == 11
        # Away from class borders (where equal-height points tie) OL and GT agree.
        pad = np.pad(gt, 1, mode="edge")
        uniform = np.all(
            [pad[1 + dr : 65 + dr, 1 + dc : 65 + dc] == gt for dr in (-1, 0, 1) for dc in (-1, 0, 1)], axis=0
        )
        known = (lidar > 0) & uniform
        assert known.sum() > 200 and (lidar[known] == gt[known]).all()
        # Beyond the scan's 25 m reach the OL is unknown, the GT is not.
        assert lidar[_px(29, 0)] == 0 and gt[_px(29, 0)] == 7
        # No turn on a straight drive: every frame is easy, goal straight ahead, clipped to the view.
        assert (f["turn_id"][...] == -1).all() and (f["difficulty"][...] == 0).all()
        goal = f["goal_px"][0]
        assert abs(goal[0] - 32) < 1.0 and goal[1] < 32


def test_highest_point_wins_and_dropped_classes_vanish():
    g = BevGeometry(size_px=16, m_per_px=1.0)
    xyz = np.array([[0, 0, 0.0], [0, 0, 2.0], [3, 0, 0.0], [3, 0, 5.0], [-2, 0, 0.0], [-2, 0, 1.0]])
    lab = np.array([7, 26, 7, 21, 8, 0], dtype=np.uint8)
    img = bev_from_points(xyz, lab, g)
    assert img[8, 8] == 26  # car above road
    assert img[5, 8] == 7  # vegetation above road is dropped
    assert img[10, 8] == 8  # unlabeled above sidewalk is dropped
    assert img.sum() == 26 + 7 + 8


def test_synthetic_frames_are_consistent(tiny_frames):
    with open_frames(tiny_frames) as f:
        lidar, gt = f["lidar"][...], f["gt"][...]
        n = len(lidar)
        assert n > 20
        # The scan sees less than the aggregated map, and agrees with it where it sees.
        assert (lidar > 0).mean() < (gt > 0).mean()
        known = (lidar > 0) & (gt > 0)
        assert (lidar[known] == gt[known]).mean() > 0.9
        # The ego stands on the road in the GT.
        c = f.attrs["size_px"] // 2
        assert (gt[:, c - 1 : c + 2, c - 1 : c + 2] == 7).any(axis=(1, 2)).mean() > 0.9
        assert set(np.unique(f["split"][...])) <= {0, 1, 2, 255}
        assert 21 not in np.unique(gt) and 23 not in np.unique(gt)


def test_workers_do_not_change_results(tiny_root, tiny_frames, tmp_path):
    from tests.conftest import TINY_GEOM

    out = tmp_path / "w2.h5"
    render_sequence(tiny_root, 0, out, geom=TINY_GEOM, workers=2, source="synthetic")
    with open_frames(out) as a, open_frames(tiny_frames) as b:
        for name in ("lidar", "gt", "pose", "frame", "split", "turn_id", "goal_px"):
            assert np.array_equal(a[name][...], b[name][...]), name


def test_interrupted_render_resumes_from_its_finished_ranges(tiny_root, tiny_frames, tmp_path, monkeypatch):
    import pytest

    import stages.pipelines.render as pipeline
    from stages.io.parts import FrameParts
    from tests.conftest import TINY_GEOM

    monkeypatch.setattr(pipeline, "RANGE_FRAMES", 8)
    real_write = FrameParts.write
    calls = []

    def crash_on_third(self, start, stop, arrays):
        calls.append(start)
        if len(calls) == 3:
            raise KeyboardInterrupt  # as if the user pressed Ctrl-C while range 16:24 was stored
        real_write(self, start, stop, arrays)

    out = tmp_path / "f.h5"
    monkeypatch.setattr(FrameParts, "write", crash_on_third)
    with pytest.raises(KeyboardInterrupt):
        render_sequence(tiny_root, 0, out, geom=TINY_GEOM, workers=1, source="synthetic")
    assert not out.exists()
    assert sorted(p.name for p in (tmp_path / "f.h5.parts").iterdir()) == ["0000000-0000008.h5", "0000008-0000016.h5"]

    monkeypatch.setattr(FrameParts, "write", real_write)
    s = render_sequence(tiny_root, 0, out, geom=TINY_GEOM, workers=2, source="synthetic")
    assert s.resumed_frames == 16
    assert not (tmp_path / "f.h5.parts").exists()
    with open_frames(out) as a, open_frames(tiny_frames) as b:
        for name in ("lidar", "gt", "pose", "frame", "split", "scan_points", "labelled_fraction", "goal_px"):
            assert np.array_equal(a[name][...], b[name][...]), name


def test_parts_of_other_parameters_or_damaged_are_not_reused(tmp_path):
    from stages.io.parts import FrameParts, frame_ranges

    spec = {"x": (np.uint8, (4, 4))}
    ranges = frame_ranges(10, 4)
    assert ranges == [(0, 4), (4, 8), (8, 10)]
    a = FrameParts(tmp_path / "t.h5", "key-a", spec)
    a.write(0, 4, {"x": np.ones((4, 4, 4), np.uint8)})
    a.write(4, 8, {"x": np.ones((4, 4, 4), np.uint8)})
    (a.dir / "0000008-0000010.h5").write_bytes(b"half a file")  # a damaged part
    assert a.done(ranges) == {(0, 4), (4, 8)}
    assert not (a.dir / "0000008-0000010.h5").exists()
    b = FrameParts(tmp_path / "t.h5", "key-b", spec)
    assert b.done(ranges) == set()
    assert list(b.dir.iterdir()) == []
