"""The SemanticKITTI reader, on files written by hand to the dataset's byte layout, and each
malformed file refused in one line naming it."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from stages.core.errors import InputError
from stages.io import semantickitti as S

#: A non-identity velodyne -> camera transform: KITTI's axes swap (camera z forward = velodyne
#: x, camera x right = -velodyne y, camera y down = -velodyne z) and a small offset.
TR = np.array([[0.0, -1.0, 0.0, -0.01], [0.0, 0.0, -1.0, -0.07], [1.0, 0.0, 0.0, -0.27], [0.0, 0.0, 0.0, 1.0]])


def _sequence(root: Path, n: int = 3) -> S.SequencePaths:
    """``n`` scans of 5 points, their labels, calib.txt and poses.txt, written byte by byte."""
    paths = S.SequencePaths(root, 8)
    paths.velodyne_dir.mkdir(parents=True)
    paths.labels_dir.mkdir(parents=True)
    for k in range(n):
        pts = np.array([[5.0 + k, 0.0, -1.7, 0.3]] * 5, "<f4")
        paths.scan(k).write_bytes(pts.tobytes())
        sem = np.array([40, 40, 10, 252, 50], "<u4")  # road, road, car, moving car, building
        inst = np.array([0, 0, 7, 9, 0], "<u4")
        paths.label(k).write_bytes(((inst << 16) | sem).astype("<u4").tobytes())
    lines = [f"P{i}: " + " ".join(["7.0e+02", "0", "6.0e+02", "0", "0", "7.0e+02", "1.8e+02", "0", "0", "0", "1",
                                   "0"]) for i in range(4)]  # fmt: skip
    lines.append("Tr: " + " ".join(f"{v:.6e}" for v in TR[:3].ravel()))
    paths.calib.write_text("\n".join(lines) + "\n")
    poses = []
    for k in range(n):  # the camera drives 1 m forward (its z) a scan
        poses.append(f"1 0 0 0 0 1 0 0 0 0 1 {float(k)}")
    paths.poses.write_text("\n".join(poses) + "\n")
    return paths


def test_a_sequence_reads_as_the_layout_says(tmp_path):
    paths = _sequence(tmp_path)
    assert list(S.scan_frames(paths)) == [0, 1, 2]
    pts = S.read_velodyne_bin(paths.scan(1))
    assert pts.shape == (5, 4) and pts[0, 0] == pytest.approx(6.0)
    sem, inst = S.read_labels(paths.label(1), n_points=len(pts))
    assert list(sem) == [40, 40, 10, 252, 50] and list(inst) == [0, 0, 7, 9, 0]
    calib = S.read_calib(paths.calib)
    assert np.allclose(calib["Tr"], TR, atol=1e-6) and calib["P2"][0, 0] == 700.0
    cam = S.read_poses(paths.poses, n_scans=3)
    velo = S.velodyne_poses(cam, calib["Tr"])
    # The camera's 1 m along its z is the velodyne's 1 m along its x, and a pose at the origin stays there.
    assert np.allclose(velo[0], np.eye(4), atol=1e-6)
    assert np.allclose(velo[2][:3, 3], [2.0, 0.0, 0.0], atol=1e-6)


def test_the_writers_round_trip(tmp_path):
    sem, inst = np.array([40, 252, 10], np.uint16), np.array([0, 3, 65535], np.uint16)
    S.write_labels(tmp_path / "a.label", sem, inst)
    got = S.read_labels(tmp_path / "a.label")
    assert np.array_equal(got[0], sem) and np.array_equal(got[1], inst)
    S.write_calib(tmp_path / "calib.txt", TR)
    assert np.allclose(S.read_calib(tmp_path / "calib.txt")["Tr"], TR)
    c, s = math.cos(0.3), math.sin(0.3)
    poses = np.array([np.eye(4), [[c, 0, s, 1.0], [0, 1, 0, 0], [-s, 0, c, 2.0], [0, 0, 0, 1]]])
    S.write_poses(tmp_path / "poses.txt", poses)
    assert np.allclose(S.read_poses(tmp_path / "poses.txt", n_scans=2), poses)


def _truncate_scan(p: S.SequencePaths) -> Path:
    p.scan(1).write_bytes(p.scan(1).read_bytes()[:-3])
    return p.scan(1)


def _short_labels(p: S.SequencePaths) -> Path:
    p.label(0).write_bytes(p.label(0).read_bytes()[:-4])
    return p.label(0)


def _eleven_numbers(p: S.SequencePaths) -> Path:
    lines = p.poses.read_text().splitlines()
    lines[1] = " ".join(lines[1].split()[:11])
    p.poses.write_text("\n".join(lines) + "\n")
    return p.poses


def _one_pose_too_few(p: S.SequencePaths) -> Path:
    p.poses.write_text("\n".join(p.poses.read_text().splitlines()[:2]) + "\n")
    return p.poses


def _no_tr(p: S.SequencePaths) -> Path:
    p.calib.write_text("\n".join(line for line in p.calib.read_text().splitlines() if not line.startswith("Tr")))
    return p.calib


def _not_rigid(p: S.SequencePaths) -> Path:
    p.calib.write_text(p.calib.read_text().replace("Tr: 0.000000e+00", "Tr: 2.000000e+00"))
    return p.calib


def _missing_scan(p: S.SequencePaths) -> Path:
    p.scan(1).unlink()
    return p.velodyne_dir


CASES = {
    "a .bin of 77 bytes": (_truncate_scan, "not a multiple of 16"),
    "a .label one point short": (_short_labels, "labels 4 points, its scan has 5"),
    "a pose line of 11 numbers": (_eleven_numbers, "line 2 has 11 numbers, not 12"),
    "two poses for three scans": (_one_pose_too_few, "has 2 poses, the sequence has 3 scans"),
    "no Tr: line": (_no_tr, "has no 'Tr:' line"),
    "a Tr: that is not rigid": (_not_rigid, "is not a rotation"),
    "a scan missing from the run": (_missing_scan, "has no scan 000001.bin"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_malformed_file_is_refused_naming_it(case, tmp_path):
    damage, words = CASES[case]
    paths = _sequence(tmp_path)
    bad = damage(paths)
    with pytest.raises(InputError) as err:
        frames = S.scan_frames(paths)
        calib = S.read_calib(paths.calib)
        S.read_poses(paths.poses, n_scans=len(frames))
        for k in frames:
            pts = S.read_velodyne_bin(paths.scan(int(k)))
            S.read_labels(paths.label(int(k)), n_points=len(pts))
        assert calib
    text = str(err.value)
    assert str(bad) in text and words in text and "\n" not in text, text
