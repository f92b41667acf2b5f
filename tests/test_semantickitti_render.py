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
    _train_plan_score(rendered[1], tmp_path)


def _train_plan_score(frames: Path, tmp_path: Path) -> None:
    """A tiny Pix2Pix trained on the frames, their maps and the frames' own layer planned, and
    both plan files scored: the commands any KITTI-360 frames go through."""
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


def test_a_label_id_semantickitti_does_not_define_is_one_line(rendered, tmp_path):
    """A raw id outside the dataset's table (7: no class) is refused naming the .label file,
    not mapped to some class."""
    import shutil

    root, _ = rendered
    copy = tmp_path / "SemanticKITTI"
    shutil.copytree(root, copy)
    label = copy / "sequences" / f"{SEQ:02d}" / "labels" / "000003.label"
    packed = np.fromfile(label, dtype="<u4")
    packed[0] = 7
    packed.tofile(label)
    res = runner.invoke(app, ["render", "--dataset", "semantickitti", "--root", str(copy), "--seq", str(SEQ), "--out",
                              str(tmp_path / "f.h5"), *GEOM_ARGS], env={"COLUMNS": "250"})  # fmt: skip
    lines = [line for line in res.output.splitlines() if line.strip()]
    assert res.exit_code == 2 and len(lines) == 1 and "000003.label" in res.output, res.output
    assert "label id 7" in res.output and not (tmp_path / "f.h5").exists()


def test_one_town_in_both_layouts_renders_alike(tiny_root, tmp_path):
    """The tests' tiny town written in SemanticKITTI's layout (the same drive, scans and labels
    as its KITTI-360 copy) renders as that copy does, at the frames' own geometry (256 px at
    0.4 m): GT agrees on >= 99 % of the pixels both know (measured 99.1 %: the rest are kerb
    pixels, road and sidewalk swapped both ways, where KITTI-360's voxel-thinned static windows
    and the raw scans put a pixel's highest point on either side of the kerb; at 0.8 m pixels,
    twice the kerb's share, 98.1 %), and OL on >= 99 % (measured 99.3 %, not all: KITTI-360's
    scan labels are transferred from the aggregated map, SemanticKITTI's are each point's own)."""
    from stages.synth.generate import generate_semantickitti_sequence
    from tests.conftest import TINY_SPEC

    root = tmp_path / "SemanticKITTI"
    generate_semantickitti_sequence(root, 0, TINY_SPEC)
    kitti, out = tmp_path / "k360.h5", tmp_path / "sk.h5"
    _ok(["render", "--root", tiny_root, "--seq", 0, "--out", kitti])
    _ok(["render", "--dataset", "semantickitti", "--root", root, "--seq", 0, "--out", out])
    with h5py.File(kitti) as a, h5py.File(out) as b:
        assert a["gt"].shape[1:] == (256, 256)
        common = np.intersect1d(a["frame"][...], b["frame"][...])
        assert len(common) >= 30  # KITTI-360's copy lacks the poses of a few frames; SemanticKITTI has all
        rows_a, rows_b = np.searchsorted(a["frame"][...], common), np.searchsorted(b["frame"][...], common)
        for layer in ("lidar", "gt"):
            x, y = a[layer][...][rows_a], b[layer][...][rows_b]
            both = (x > 0) & (y > 0)
            assert both.sum() > 0.9 * (x > 0).sum(), layer
            assert (x[both] == y[both]).mean() >= 0.99, (layer, (x[both] == y[both]).mean())
    calib = (root / "sequences" / "00" / "calib.txt").read_text()
    tr = np.array([float(v) for v in calib.split("Tr:")[1].split()]).reshape(3, 4)
    assert not np.allclose(tr[:, :3], np.eye(3), atol=1e-3), "the rig's Tr is not the identity"


def test_synth_writes_the_semantickitti_layout_through_the_cli(tmp_path):
    """The synthetic town in SemanticKITTI's layout goes through the CLI end to end: synth,
    render --dataset semantickitti, train, inpaint, plan and score."""
    from stages.io import semantickitti as S

    root = tmp_path / "SK"
    _ok(["synth", "--layout", "semantickitti", "--seq", 3, "--frames", 10, "--azimuth-res-deg", 2.0, "--out", root])
    frames_h5 = tmp_path / "frames.h5"
    _ok(["render", "--dataset", "semantickitti", "--root", root, "--seq", 3, "--out", frames_h5, *GEOM_ARGS])
    _train_plan_score(frames_h5, tmp_path)
    paths = S.SequencePaths(root, 3)
    frames = S.scan_frames(paths)
    assert len(frames) == 10 and len(S.read_poses(paths.poses, n_scans=10)) == 10
    pts = S.read_velodyne_bin(paths.scan(4))
    assert len(S.read_labels(paths.label(4), n_points=len(pts))[0]) == len(pts) > 0
    res = runner.invoke(app, ["synth", "--layout", "semantickitti", "--seq", "3", "--frames", "10", "--out",
                              str(root)])  # fmt: skip
    assert res.exit_code == 2 and "already exists" in res.output


def test_stats_puts_a_sequence_s_point_shares_beside_the_published_ones(rendered, tmp_path):
    import json

    from stages.io import semantickitti as S

    root, frames = rendered
    out = tmp_path / "shares.json"
    text = _ok(["stats", "--semantickitti", root, "--seq", SEQ, "--every", 2, "--json", out])
    assert "published, 00-10 (%)" in " ".join(text.split())
    doc = json.loads(out.read_text())
    paths = S.SequencePaths(root, SEQ)
    raw = np.concatenate([S.read_labels(paths.label(k))[0] for k in range(0, 40, 2)])
    assert doc["scans"] == 20 and doc["points"] == len(raw)
    assert doc["shares"]["road"]["share"] == pytest.approx(np.mean(raw == 40))
    assert doc["shares"]["moving-car"]["share"] == pytest.approx(np.mean(raw == 252))
    assert doc["shares"]["road"]["published"] == pytest.approx(0.1987493871255525)  # semantic-kitti.yaml
    res = runner.invoke(app, ["stats", str(frames), "--semantickitti", str(root)])
    assert res.exit_code == 2 and "not both" in res.output


def test_reproduce_trains_on_the_training_sequences_and_scores_every_frame_of_08_once(tmp_path):
    """The SemanticKITTI experiment (TABLE1_SEMANTICKITTI) with its training sequences cut to
    seq 0 and one model, on two tiny towns in the dataset's layout: the models are trained and
    calibrated on seq 0 alone, Table 1 and the drives read every frame of seq 08, and no
    held-out table is written (08 is the held-out sequence)."""
    import json
    from dataclasses import replace

    from stages.experiment.runner import run_experiment
    from stages.experiment.spec import TABLE1_SEMANTICKITTI, RunOptions
    from stages.io.frames import open_frames
    from stages.synth.generate import generate_semantickitti_sequence
    from tests.conftest import TINY_SPEC

    root = tmp_path / "SemanticKITTI"
    generate_semantickitti_sequence(root, 0, TINY_SPEC)
    generate_semantickitti_sequence(root, 8, replace(TINY_SPEC, seed=6))
    spec = replace(TABLE1_SEMANTICKITTI, sequences=(0,), models=("ours",), mask_ablation=False, reliability=False)
    data = tmp_path / "data"
    opts = RunOptions(preset="quick", semantickitti=root, data=data, models=tmp_path / "models",
                      results=tmp_path / "results", workers=1, device="cpu", size_px=GEOM.size_px,
                      m_per_px=GEOM.m_per_px, epochs=1, fps_runs=2)  # fmt: skip
    run_experiment(spec, opts, lambda _: None)
    with open_frames(data / "frames_sk08.h5") as f:
        n08 = len(f["frame"])
        assert f.attrs["source"] == "semantickitti"
    t1 = json.loads((tmp_path / "results" / "table1.json").read_text())
    assert list(t1["rows"]) == ["OL", "Ours", "Nearest fill", "Ours, risk-aware", "GT"]
    assert t1["counts"]["frames"] == n08  # every frame of 08, whatever its location split
    memo = json.loads((data / "reproduce-steps.json").read_text())
    assert str(data / "ours_val_seq00.h5") in memo and not (data / "ours_val_seq08.h5").exists()
    assert sorted(p.name for p in data.glob("drive_*_seq*.h5")) == [
        "drive_gt_seq08.h5", "drive_ol_seq08.h5", "drive_ours_risk_seq08.h5", "drive_ours_seq08.h5"]  # fmt: skip
    readme = (tmp_path / "results" / "README.md").read_text()
    assert f"SemanticKITTI at {root}" in readme and "## Table 1 (every frame of seq 8)" in readme
    assert not (tmp_path / "results" / "heldout.md").exists() and "heldout.md" not in readme
    assert "every frame of seq 8" in (tmp_path / "results" / "drive.md").read_text()


def test_reproduce_on_semantickitti_refuses_a_copy_without_a_sequence_before_any_work(tmp_path):
    root = write_sequence(tmp_path / "SemanticKITTI")  # sequence 08 alone
    args = ["reproduce", "--dataset", "semantickitti", "--semantickitti", str(root), "--data", str(tmp_path / "d"),
            "--device", "cpu"]  # fmt: skip
    res = runner.invoke(app, args, env={"COLUMNS": "200"})
    assert res.exit_code == 2 and "sequences/00/" in res.output and len(res.output.strip().splitlines()) == 1
    assert not (tmp_path / "d").exists()
    res = runner.invoke(app, ["reproduce", "--semantickitti", str(root)], env={"COLUMNS": "200"})
    assert res.exit_code == 2 and "--dataset semantickitti" in res.output
    res = runner.invoke(app, [*args, "--ablations"], env={"COLUMNS": "200"})
    assert res.exit_code == 2 and "tables only" in res.output
