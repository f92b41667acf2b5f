import json
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from occplan_cli.app import app
from tests.handmade import write_fixture
from tests.sealing import edited

runner = CliRunner()


def _run(*args):
    # Wide columns: rich would otherwise wrap help and error lines at 80.
    return runner.invoke(app, [str(a) for a in args], env={"COLUMNS": "200"})


def test_help_teaches():
    res = _run("--help")
    assert res.exit_code == 0 and "render" in res.output and "synth" in res.output and "show" in res.output
    res = _run("render", "--help")
    assert "m-per-px" in res.output and "metres per pixel" in res.output


def test_render_and_show_on_handmade_fixture(tmp_path):
    root = write_fixture(tmp_path / "K")
    out = tmp_path / "f.h5"
    res = _run("render", "--root", root, "--out", out, "--size-px", 64, "--m-per-px", 1.0)
    assert res.exit_code == 0, res.output
    assert "1 scans without a pose" in res.output
    png = tmp_path / "p.png"
    res = _run("show", out, "--frame", 3, "-o", png)
    assert res.exit_code == 0, res.output
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    res = _run("show", out, "--frame", 2, "-o", png)
    assert res.exit_code == 2 and "has no frame 2" in res.output


def test_existing_output_is_refused_and_kept(tmp_path):
    root = write_fixture(tmp_path / "K")
    out = tmp_path / "f.h5"
    out.write_bytes(b"precious")
    res = _run("render", "--root", root, "--out", out, "--size-px", 64)
    assert res.exit_code == 2 and "already exists" in res.output and "--force" in res.output
    assert out.read_bytes() == b"precious"
    res = _run("render", "--root", root, "--out", out, "--size-px", 64, "--force")
    assert res.exit_code == 0, res.output
    with h5py.File(out) as f:
        assert f.attrs["schema"] == "occplan.frames"


def test_missing_root_lists_expected_paths(tmp_path):
    res = _run("render", "--root", tmp_path / "nope", "--out", tmp_path / "x.h5")
    assert res.exit_code == 2 and str(tmp_path / "nope") in " ".join(res.output.split())
    text = " ".join(res.output.split())
    assert "calibration/calib_cam_to_pose.txt" in text and "data_poses/2013_05_28_drive_0000_sync/poses.txt" in text
    assert "synthetic" in text
    assert "Traceback" not in res.output


def test_missing_sequence(tmp_path):
    root = write_fixture(tmp_path / "K")
    res = _run("render", "--root", root, "--seq", 3, "--out", tmp_path / "x.h5")
    assert res.exit_code == 2 and "sequence 3" in res.output


def test_bad_bin_and_bad_ply_give_one_line(tmp_path):
    root = write_fixture(tmp_path / "K")
    binf = root / "data_3d_raw/2013_05_28_drive_0000_sync/velodyne_points/data/0000000003.bin"
    binf.write_bytes(binf.read_bytes()[:-5])
    res = _run("render", "--root", root, "--out", tmp_path / "x.h5", "--size-px", 64)
    assert res.exit_code == 2 and "0000000003.bin" in res.output and "multiple of 16" in " ".join(res.output.split())
    assert not (tmp_path / "x.h5").exists() and not (tmp_path / "x.h5.partial").exists()
    root2 = write_fixture(tmp_path / "K2")
    ply = next((root2 / "data_3d_semantics/train/2013_05_28_drive_0000_sync/static").glob("*.ply"))
    ply.write_bytes(ply.read_bytes().replace(b"property int semantic\n", b"property int semanticX\n"))
    res = _run("render", "--root", root2, "--out", tmp_path / "y.h5", "--size-px", 64)
    assert res.exit_code == 2 and "semantic" in res.output and ply.name in res.output


def test_interrupt_leaves_no_file_and_keeps_old(tmp_path, monkeypatch):
    root = write_fixture(tmp_path / "K")
    out = tmp_path / "f.h5"
    assert _run("render", "--root", root, "--out", out, "--size-px", 64).exit_code == 0
    before = out.read_bytes()
    import stages.render.sequence as seq_mod

    calls = {"n": 0}
    real = seq_mod.FrameRenderer.render

    def interrupted(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(self, *a, **k)

    monkeypatch.setattr(seq_mod.FrameRenderer, "render", interrupted)
    res = _run("render", "--root", root, "--out", out, "--size-px", 64, "--force")
    assert res.exit_code == 130 and "interrupted" in res.output
    assert out.read_bytes() == before
    assert not Path(str(out) + ".partial").exists()


def test_show_rejects_wrong_schema(tmp_path):
    bad = tmp_path / "bad.h5"
    with h5py.File(bad, "w") as f:
        f.attrs["schema"] = "something.else"
    res = _run("show", bad, "-o", tmp_path / "x.png")
    assert res.exit_code == 2 and "bad.h5" in res.output and "schema" in res.output


def test_synthetic_default_is_generated_when_nothing_is_configured(tmp_path):
    """`occplan render` with no root and no KITTI-360 copy generates the synthetic town (real subprocess)."""
    env = {k: v for k, v in os.environ.items() if k != "KITTI360_DATASET"}
    cmd = [sys.executable, "-m", "occplan_cli", "synth", "--seq", "7", "--frames", "30", "--azimuth-res-deg", "1.0"]
    res = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    cmd = [sys.executable, "-m", "occplan_cli", "render", "--seq", "7", "--size-px", "64"]
    res = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert "(synthetic)" in res.stderr
    out = tmp_path / "data" / "frames_seq07.h5"
    with h5py.File(out) as f:
        assert f.attrs["source"] == "synthetic" and f["lidar"].shape[1:] == (64, 64)
        assert np.isfinite(f["goal_px"][...]).all()
    res = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 2 and "already exists" in res.stderr


@pytest.mark.parametrize("bad", [["--size-px", "4"], ["--m-per-px", "-1"], ["--workers", "0"]])
def test_option_ranges(bad, tmp_path):
    res = _run("render", "--out", tmp_path / "x.h5", *bad)
    assert res.exit_code == 2 and "Invalid value" in res.output and bad[0] in res.output, res.output
    assert not (tmp_path / "x.h5").exists()


BAD_OPTION_VALUES = [
    ["render", "--seq", "0", "--size-px", "-5"],
    ["render", "--seq", "0", "--m-per-px", "nan"],
    ["render", "--seq", "0", "--m-per-px", "inf"],
    ["sim", "--town", "9", "--workers", "0"],
    ["sim", "--town", "9", "--route-m", "nan"],
    ["sim", "--town", "9", "--episodes", "-1"],
    ["train", "--model", "pix2pix", "--frames", "f.h5", "--out", "m.h5", "--seed", "-3"],
    ["train", "--model", "pix2pix", "--frames", "f.h5", "--out", "m.h5", "--checkpoint-minutes", "nan"],
    ["train", "--model", "pix2pix", "--frames", "f.h5", "--out", "m.h5", "--epochs", "0"],
    ["calibrate", "--maps", "m.h5", "--out", "c.h5", "--max-frames", "0"],
    ["drive", "--frames", "f.h5", "--first", "nan"],
]


@pytest.mark.parametrize("args", BAD_OPTION_VALUES, ids=lambda a: " ".join(a[:1] + a[-2:]))
def test_an_option_value_out_of_its_range_is_one_line(args, tmp_path):
    """Negative sizes, NaN, infinity, zero workers: one line naming the command and the option, exit 2."""
    res = _run(*args)
    lines = [line for line in res.output.splitlines() if line.strip()]
    assert res.exit_code == 2 and len(lines) == 1, res.output
    assert args[-2] in res.output and "Traceback" not in res.output, res.output


def test_show_turn_draws_a_hard_frame(tiny_frames, tmp_path):
    from tests.conftest import TINY_GEOM
    from tests.handmade_frames import write_frames

    # The tiny town's few frames hold no turn: mark frames 4-9 of it as turn 0's window.
    with h5py.File(tiny_frames) as f:
        lidar, gt, poses, goals = f["lidar"][:12], f["gt"][:12], f["pose"][:12], f["goal_px"][:12]
    turn = np.where((np.arange(12) >= 4) & (np.arange(12) <= 9), 0, -1)
    frames = write_frames(tmp_path / "turn.h5", lidar=lidar, gt=gt, poses=poses, goal_px=goals, turn_id=turn,
                          goal_turn_deg=np.where(turn >= 0, 90.0, 0.0), route_s_m=np.arange(12.0),
                          turns_entry_s_m={0: 10.0}, geom=TINY_GEOM)  # fmt: skip
    png = tmp_path / "t.png"
    res = _run("show", frames, "--turn", 0, "-o", png)
    assert res.exit_code == 0 and png.read_bytes()[:4] == b"\x89PNG", res.output
    res = _run("show", frames, "--turn", 99, "-o", png)
    assert res.exit_code == 2 and "has no turn 99 (1 turn events" in " ".join(res.output.split())


def test_render_generates_the_synthetic_town_when_nothing_is_configured(tmp_path, monkeypatch):
    import stages.synth.generate as gen
    from tests.conftest import TINY_SPEC

    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("KITTI360_DATASET", raising=False)
    monkeypatch.setattr(gen, "default_spec", lambda seq, style=None: TINY_SPEC)
    res = _run("render", "--seq", 0, "--size-px", 64)
    assert res.exit_code == 0, res.output
    text = " ".join(res.output.split())
    assert "generating the synthetic town's sequence 0" in text and "(synthetic)" in text
    assert gen.is_complete(tmp_path / "data/synthetic/KITTI-360", 0)
    with h5py.File(tmp_path / "data/frames_seq00.h5") as f:
        assert (
            f.attrs["source"] == "synthetic" and len(f["frame"]) == TINY_SPEC.n_frames - f.attrs["frames_without_pose"]
        )


def test_kitti360_env_var_is_used(tmp_path, monkeypatch):
    root = write_fixture(tmp_path / "K")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("KITTI360_DATASET", str(root))
    res = _run("render", "--size-px", 64)
    assert res.exit_code == 0 and "(kitti360)" in res.output
    monkeypatch.setenv("KITTI360_DATASET", str(tmp_path / "missing"))
    res = _run("render", "--size-px", 64, "--out", tmp_path / "z.h5")
    assert res.exit_code == 2 and "missing" in res.output


def test_skeletonize_and_plan_on_frames_and_maps(tiny_frames, tmp_path):
    import shutil

    from stages.core.codes import STATUSES
    from stages.io.maps import write_maps
    from tests.conftest import TINY_GEOM

    frames = tmp_path / "frames.h5"
    shutil.copy(tiny_frames, frames)
    res = _run("skeletonize", "--map", frames)
    assert res.exit_code == 0, res.output
    skel = tmp_path / "frames.skeleton.h5"
    with h5py.File(skel) as f:
        assert f.attrs["schema"] == "occplan.skeleton" and set(f) >= {"lidar", "gt", "frame"}
        assert f["gt/drivable"].shape[1:] == (128, 128)
    res = _run("plan", "--map", frames)
    assert res.exit_code == 0, res.output
    assert "skeletons from" in res.output
    plans = tmp_path / "frames.plan.h5"
    with h5py.File(plans) as f:
        assert f.attrs["schema"] == "occplan.plans"
        n = len(f["frame"])
        for layer in ("lidar", "gt"):
            status = f[layer]["status"][...]
            assert len(status) == n and status.max() < len(STATUSES)
            offsets = f[layer]["path/offsets"][...]
            assert len(offsets) == n + 1
        assert f["gt/success"][...].mean() > 0.5
    png = tmp_path / "plan.png"
    with h5py.File(frames) as f:
        first = int(f["frame"][0])
    res = _run("show", frames, "--frame", first, "--plan", plans, "-o", png)
    assert res.exit_code == 0 and png.read_bytes()[:4] == b"\x89PNG", res.output
    # The same planner on a maps file (as `occplan inpaint` writes): its layer is `pred`.
    with h5py.File(frames) as f:
        gt, ids, scans = f["gt"][...], f["frame"][...], f["lidar"][...]
    maps = tmp_path / "im.h5"
    write_maps(
        maps, gt, ids, frames_file=frames, model="copy-of-gt", fps=0.0, device="cpu", geometry=TINY_GEOM, params={}
    )
    res = _run("plan", "--map", maps, "--split", "all")
    assert res.exit_code == 0, res.output
    with h5py.File(tmp_path / "im.plan.h5") as f, h5py.File(plans) as g:
        assert list(f.attrs["layers"][:]) and "pred" in f
        # A map equal to GT plans as GT's own plans wherever GT's kept obstacles do not matter
        # (a prediction's mask closes over what it labels; GT's keeps its obstacles), and as
        # the frame-level planner plans that map as a prediction of its scan everywhere.
        from stages.core.codes import STATUSES
        from stages.planning.frame import plan_frame, skeletonize_frame
        from stages.planning.hybrid_astar import PlannerConfig

        want = []
        for m, scan, goal in zip(gt, scans, g["goal_px"][...], strict=True):
            fs = skeletonize_frame(m, "pred", TINY_GEOM, scan=scan)
            want.append(STATUSES.index(plan_frame(fs.drivable, fs.graph, goal, TINY_GEOM, PlannerConfig())[1].status))
        assert f["pred/status"][...].tolist() == want
        assert (f["pred/status"][...] == g["gt/status"][...]).mean() > 0.6
    # Refusals: an existing output, a missing layer, a bad split, a file of another schema.
    res = _run("plan", "--map", frames)
    assert res.exit_code == 2 and "already exists" in res.output and "--force" in res.output
    res = _run("plan", "--map", frames, "--layer", "pred", "--out", tmp_path / "x.h5")
    assert res.exit_code == 2 and "has no layer 'pred'" in res.output
    res = _run("plan", "--map", frames, "--split", "holdout", "--out", tmp_path / "y.h5")
    assert res.exit_code == 2 and "holdout" in res.output and not (tmp_path / "y.h5").exists()
    res = _run("plan", "--map", skel, "--out", tmp_path / "z.h5")
    assert res.exit_code == 2 and "schema" in res.output


def test_stale_skeleton_file_is_refused(tiny_frames, tmp_path):
    import shutil

    frames = tmp_path / "frames.h5"
    shutil.copy(tiny_frames, frames)
    assert _run("skeletonize", "--map", frames).exit_code == 0
    with edited(frames) as f:  # the map file changes after skeletonize
        f.attrs["note"] = "edited"
    res = _run("plan", "--map", frames)
    assert res.exit_code == 2 and "run `occplan skeletonize` again" in " ".join(res.output.split())


def test_score_writes_tables_and_figures(tiny_frames, tmp_path):
    import json
    import shutil

    from stages.io.maps import write_maps
    from tests.conftest import TINY_GEOM

    frames = tmp_path / "frames.h5"
    shutil.copy(tiny_frames, frames)
    assert _run("plan", "--map", frames).exit_code == 0
    with h5py.File(frames) as f:
        gt, ids = f["gt"][...], f["frame"][...]
    write_maps(
        tmp_path / "ours.h5",
        gt,
        ids,
        frames_file=frames,
        model="Ours",
        fps=12.5,
        device="cpu",
        geometry=TINY_GEOM,
        params={},
    )
    assert _run("plan", "--map", tmp_path / "ours.h5").exit_code == 0
    out = tmp_path / "results"
    both = [
        "--plans",
        tmp_path / "frames.plan.h5",
        "--plans",
        tmp_path / "ours.plan.h5",
        "--out",
        out,
        "--split",
        "all",
    ]
    res = _run("score", *both)
    assert res.exit_code == 0, res.output
    assert "Table 1" in res.output and "Ours" in res.output
    t1 = json.loads((out / "table1.json").read_text())["rows"]
    assert list(t1) == ["OL", "Ours", "GT"]
    # A model that predicts the GT plans exactly the GT paths.
    ours = {k: v["all"]["value"] for k, v in t1["Ours"].items()}
    # A model that predicts GT plans (nearly) GT's paths: its mask closes over what GT keeps as
    # obstacles (parked cars), so not exactly; GT's own plans keep to GT's road.
    assert ours["frechet_px"] < 5.0 and ours["branch_f1_pct"] > 90.0 and ours["fps"] == 12.5
    assert t1["GT"]["noncompliant_pct"]["all"]["value"] == 0.0 and t1["GT"]["branch_f1_pct"]["all"]["value"] == 100.0
    assert t1["OL"]["fps"]["all"]["value"] is None and 0 <= t1["OL"]["failed_pct"]["all"]["value"] <= 100
    for stem in ("table1", "table2"):
        for ext in ("md", "csv", "json", "tex"):
            assert (out / f"{stem}.{ext}").stat().st_size > 50
    assert "(hard / easy)" in (out / "table2.md").read_text()
    with h5py.File(out / "score.h5") as f:
        assert f.attrs["schema"] == "occplan.scores" and "rows/OL/frechet_px" in f
    figs = sorted((out / "figures").glob("*.png"))
    with h5py.File(tiny_frames) as f:
        n_turns = len(set(f["turn_id"][...].tolist()) - {-1})
    assert len(figs) == n_turns  # one figure per turn event (none when the frames hold no turn)
    for png in figs:
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # Deterministic drawing; an existing score needs --force; plans of other frames are refused.
    res = _run("score", "--plans", tmp_path / "frames.plan.h5", "--out", out)
    assert res.exit_code == 2 and "--force" in res.output
    before = [p.read_bytes() for p in figs]
    res = _run("score", *both, "--force")
    assert res.exit_code == 0 and [p.read_bytes() for p in figs] == before
    res = _run("score", "--plans", tmp_path / "ours.plan.h5", "--out", tmp_path / "r2")
    assert res.exit_code == 2 and "no GT to compare with" in " ".join(res.output.split())
    fig1 = tmp_path / "fig1.png"
    res = _run(
        "show",
        frames,
        "--index",
        0,
        "--plan",
        tmp_path / "frames.plan.h5",
        "--plan",
        tmp_path / "ours.plan.h5",
        "--figure",
        1,
        "-o",
        fig1,
    )
    assert res.exit_code == 0, res.output
    import cv2

    img = cv2.imread(str(fig1))
    assert img.shape[0] == 30 + 28 + 128 * 2 and img.shape[1] == 4 * 128 * 2 + 3 * 8


def test_score_of_a_split_only_plan_file_measures_safety_on_the_right_frames(tiny_frames, tmp_path):
    """A plan file of one split has other rows than its frames file: safety must find each
    frame's GT by id (it once read the frames file's first rows, and called GT's plans unsafe)."""
    import json
    import shutil

    frames = tmp_path / "frames.h5"
    shutil.copy(tiny_frames, frames)
    cells = {}
    for split in ("val", "all"):
        plans = tmp_path / f"{split}.plan.h5"
        assert _run("plan", "--map", frames, "--split", split, "--out", plans).exit_code == 0
        out = tmp_path / f"res_{split}"
        assert _run("score", "--plans", plans, "--out", out, "--split", "val").exit_code == 0
        cells[split] = json.loads((out / "table1.json").read_text())["rows"]
    for row in ("OL", "GT"):
        for key in ("noncompliant_pct", "unsafe_length_pct", "compliant_pct"):
            assert cells["val"][row][key] == cells["all"][row][key], (row, key)
    assert cells["all"]["GT"]["noncompliant_pct"]["all"]["value"] in (0.0, None)  # GT's plans keep to GT's road
    # Compliant plans count every frame: a share in [0, 100] over the val frames, never N/A.
    ol = cells["val"]["OL"]["compliant_pct"]["all"]
    assert ol["n"] > 0 and 0.0 <= ol["value"] <= 100.0 and ol["low"] <= ol["value"] <= ol["high"]


def test_score_and_stats_tables_read_at_80_columns(tiny_frames, tmp_path):
    """What `make demo` prints fits a default terminal: no cell cut to an ellipsis."""
    from stages.metrics.registry import headline

    plans = tmp_path / "p.h5"
    assert _run("plan", "--map", tiny_frames, "--out", plans).exit_code == 0
    narrow = {"COLUMNS": "80"}
    res = CliRunner().invoke(app, ["score", "--plans", str(plans), "--out", str(tmp_path / "r"), "--split", "all"],
                             env=narrow)  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "…" not in res.output and max(map(len, res.output.splitlines())) <= 80
    for m in headline():
        assert m.short.split()[0] in res.output, m.short
    full = json.loads((tmp_path / "r" / "table1.json").read_text())["metrics"]
    assert len(full) > len(headline())  # the written table keeps every column
    res = CliRunner().invoke(app, ["stats", str(tiny_frames)], env=narrow)
    assert res.exit_code == 0 and "…" not in res.output and "KITTI-360" in res.output, res.output
    # --columns picks the terminal's columns (the demo's: compliant share and safe commitment).
    res = CliRunner().invoke(app, ["score", "--plans", str(plans), "--out", str(tmp_path / "c"), "--split", "all",
                                   "--columns", "compliant_pct,ahead_frames"], env=narrow)  # fmt: skip
    assert res.exit_code == 0 and "Compliant" in res.output and "Ahead #" in res.output, res.output
    assert "Frechet" not in res.output and "…" not in res.output
    res = CliRunner().invoke(app, ["score", "--plans", str(plans), "--out", str(tmp_path / "d"), "--columns",
                                   "compliant_pct,bogus"], env=narrow)  # fmt: skip
    assert res.exit_code == 2 and "bogus is not a metric" in res.output and not (tmp_path / "d").exists()
    from stages.pipelines.score import score_plans

    ticks: list[tuple[int, int]] = []
    score_plans([plans], tmp_path / "e", split="all", progress=lambda d, t: ticks.append((d, t)))
    assert ticks[-1] == (4, 4) and [d for d, _ in ticks] == sorted(d for d, _ in ticks)  # a bar that ends full


@pytest.mark.parametrize(
    "argv",
    [["render", "--size-px", "4"], ["plan", "--bogus"], ["sim", "--episodes", "0"], ["score"], ["train", "--epochs"]],
)
def test_a_bad_command_line_is_one_line_and_exit_2(argv):
    import os
    import subprocess
    import sys
    from pathlib import Path

    exe = Path(sys.executable).parent / "occplan"  # the console script a user types
    res = subprocess.run([str(exe), *argv], capture_output=True, text=True, env={**os.environ, "COLUMNS": "80"},
                         timeout=120)  # fmt: skip
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert res.returncode == 2, res.stderr
    assert len(lines) == 1 and lines[0].startswith("error: occplan") and "--help" in lines[0], res.stderr
    assert "╭" not in res.stderr and "Traceback" not in res.stderr


def test_no_output_lands_on_an_input(tiny_frames, tmp_path):
    import shutil

    frames = tmp_path / "frames.h5"
    shutil.copy(tiny_frames, frames)
    before = frames.read_bytes()

    def refused(*args, words=()):
        res = _run(*args)
        lines = [line for line in res.output.splitlines() if line.strip()]
        assert res.exit_code == 2 and len(lines) == 1 and all(w in res.output for w in words), res.output
        assert frames.read_bytes() == before

    refused("plan", "--map", frames, "--out", frames, "--force", words=("frames.h5", "--map"))
    refused("inpaint", "--fill", "nearest", "--frames", frames, "--out", frames, "--force", words=("--frames",))
    refused("skeletonize", "--map", frames, "--out", frames, "--force", words=("--map",))
    refused("drive", "--frames", frames, "--out", tmp_path / "d.md", words=("d.md", "summary"))
    refused("drive", "--frames", frames, "--out", tmp_path / "d.h5", "--video", frames, words=("--frames",))
    refused("show", frames, "-o", frames, words=("FRAMES",))
    plans = tmp_path / "res" / "frames.plan.h5"
    assert _run("plan", "--map", frames, "--out", plans).exit_code == 0
    refused("score", "--plans", plans, "--out", tmp_path / "res", "--force", words=("inside --out",))
    assert plans.exists()
    assert not (tmp_path / "d.md").exists() and not (tmp_path / "d.h5").exists()
