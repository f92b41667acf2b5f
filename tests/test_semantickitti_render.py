"""`occplan render --dataset semantickitti` on the hand-written fixture (tests/semantickitti_fixture.py):
the pairs are what the scans say, moving objects are obstacles in OL and absent from GT, and the
frames go through train, inpaint, plan and score like KITTI-360's."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from occplan_cli.app import app
from stages.core import labels as L
from stages.core.geometry import BevGeometry
from tests.semantickitti_fixture import PARKED_CAR_X_M, SEQ, SIDE_ROAD_X_M, moving_car_x, write_sequence

runner = CliRunner()
GEOM = BevGeometry(size_px=128, m_per_px=0.8)
GEOM_ARGS = ["--size-px", "128", "--m-per-px", "0.8"]


def _ok(args: list[object]) -> str:
    res = runner.invoke(app, [str(a) for a in args], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    return res.output


@pytest.fixture(scope="module")
def rendered(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = write_sequence(tmp_path_factory.mktemp("semantickitti") / "SemanticKITTI")
    out = root.parent / "frames_sk08.h5"
    text = _ok(["render", "--dataset", "semantickitti", "--root", root, "--seq", SEQ, "--out", out, *GEOM_ARGS])
    assert "(semantickitti)" in text
    return root, out


def _px(x_m: float, y_m: float) -> tuple[int, int]:
    """(row, col) of an ego-frame point (x forward, y left) in a heading-up image."""
    px = GEOM.ego_to_px(np.array([[x_m, y_m]]))[0]
    return int(round(px[1])), int(round(px[0]))


def _around(img: np.ndarray, x_m: float, y_m: float, r_px: int = 2) -> set[int]:
    row, col = _px(x_m, y_m)
    return set(np.unique(img[row - r_px : row + r_px + 1, col - r_px : col + r_px + 1]).tolist())


def test_the_pairs_are_what_the_scans_and_their_labels_say(rendered):
    _, frames = rendered
    with h5py.File(frames) as f:
        assert f.attrs["source"] == "semantickitti" and len(f["frame"]) == 40
        lidar, gt, poses = f["lidar"][...], f["gt"][...], f["pose"][...]
    # The ego drives 1 m a scan along the street (the poses are the velodyne's: inv(Tr) . P . Tr).
    assert np.allclose(np.diff(poses[:, 0, 3]), 1.0, atol=1e-6) and np.allclose(poses[:, 1, 3], 0.0, atol=1e-6)
    k = 25  # the oncoming car is 70 - 1.5 k = 32.5 m down the street, 7.5 m ahead, in the left lane
    ahead = moving_car_x(k) + 2.2 - k
    assert L.CAR in _around(lidar[k], ahead, 1.5), "a moving car is an obstacle of its class in the scan"
    assert L.CAR not in _around(gt[k], ahead, 1.5), "and left out of the aggregated map"
    assert L.CAR in _around(gt[k], PARKED_CAR_X_M + 2.2 - k, -2.4), "a parked car stays in the map"
    # The aggregated map knows the side road 48 m ahead; the scan, 22 m deep, does not.
    k = 12
    side = (SIDE_ROAD_X_M - k, 6.0)
    assert L.ROAD in _around(gt[k], *side) and L.ROAD not in _around(lidar[k], *side)
    assert set(np.unique(lidar)) <= {lab.id for lab in L.LABELS}


def test_the_frames_train_plan_and_score_like_any_others(rendered, tmp_path):
    _, frames = rendered
    model = tmp_path / "m.h5"
    _ok(["train", "--model", "pix2pix", "--frames", frames, "--out", model, "--epochs", "1", "--device", "cpu"])
    maps = tmp_path / "maps.h5"
    _ok(["inpaint", "--model", model, "--frames", frames, "--out", maps, "--split", "all", "--device", "cpu"])
    _ok(["plan", "--map", frames, "--out", tmp_path / "own.plan.h5"])
    _ok(["plan", "--map", maps, "--out", tmp_path / "maps.plan.h5"])
    _ok(["score", "--plans", tmp_path / "own.plan.h5", "--plans", tmp_path / "maps.plan.h5", "--split", "all",
         "--out", tmp_path / "res"])  # fmt: skip
    assert "| Pix2Pix |" in (tmp_path / "res" / "table1.md").read_text()


def test_a_label_file_of_another_point_count_is_one_line(rendered, tmp_path):
    import shutil

    root, _ = rendered
    copy = tmp_path / "SemanticKITTI"
    shutil.copytree(root, copy)
    label = copy / "sequences" / f"{SEQ:02d}" / "labels" / "000003.label"
    label.write_bytes(label.read_bytes()[:-8])
    res = runner.invoke(app, ["render", "--dataset", "semantickitti", "--root", str(copy), "--seq", str(SEQ), "--out",
                              str(tmp_path / "f.h5"), *GEOM_ARGS], env={"COLUMNS": "250"})  # fmt: skip
    lines = [line for line in res.output.splitlines() if line.strip()]
    assert res.exit_code == 2 and len(lines) == 1 and "000003.label" in res.output, res.output
    assert "its scan has" in res.output and not (tmp_path / "f.h5").exists()
