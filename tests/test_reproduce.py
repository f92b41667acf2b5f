import json
import math

from typer.testing import CliRunner

from occplan_cli.app import app

ARGS = ["reproduce", "--preset", "quick", "--synth-frames", "40", "--heldout-frames", "30", "--azimuth-res-deg", "1.0",
        "--size-px", "128", "--m-per-px", "0.8", "--epochs", "1", "--device", "cpu", "--workers", "1",
        "--fps-runs", "3"]  # fmt: skip


def test_whole_chain_on_a_tiny_configuration(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    runner = CliRunner()
    res = runner.invoke(app, ARGS, env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    out = tmp_path / "results"
    t1 = json.loads((out / "table1.json").read_text())
    rows = t1["rows"]
    assert list(rows) == ["OL", "DeepFillv2", "Pix2Pix", "Pix2PixHD", "Ours", "Nearest fill", "Ours, risk-aware", "GT"]
    for name, row in rows.items():
        for key in ("frechet_px", "aad_deg", "length_acc_pct", "failed_pct", "branch_f1_pct"):
            cell = row[key]["all"]
            v = cell["value"]
            # N/A only where the column has no frame to average (every plan of the row failed);
            # a row that planned something has a finite value.
            if v is None:
                assert cell["n"] == 0 and row["failed_pct"]["all"]["value"] == 100, (name, key, cell)
            else:
                assert math.isfinite(v) and v >= 0 and cell["n"] > 0, (name, key, v)
            if v is not None and cell["low"] is not None:
                assert cell["low"] <= v <= cell["high"], (name, key, cell)
        assert row["branch_f1_pct"]["all"]["value"] <= 100
        assert (row["fps"]["all"]["value"] is None) == (name in ("OL", "GT"))
    assert t1["counts"]["frames"] > 0 and "turn_events" in t1["counts"]
    gt = {k: rows["GT"][k]["all"]["value"] for k in ("frechet_px", "aad_deg", "branch_f1_pct", "length_acc_pct")}
    assert gt == {"frechet_px": 0.0, "aad_deg": 0.0, "branch_f1_pct": 100.0, "length_acc_pct": 100.0}
    # The runner's Table 1 is what `occplan score` writes from the same plan files.
    plans = sorted(str(p) for p in (tmp_path / "data").glob("*_seq0[023].plan.h5"))
    res = runner.invoke(app, ["score", "--plans", *plans, "--out", str(tmp_path / "again")], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    again = json.loads((tmp_path / "again" / "table1.json").read_text())["rows"]
    assert again == rows
    assert (out / "table1.md").read_text().splitlines()[-1] in (out / "README.md").read_text()
    t2 = (out / "table2.md").read_text()
    assert "(hard / easy)" in t2 and t2.count("\n|") >= 8
    for name in ("figure1.png", "figure3.png", "table1.tex", "table1.csv", "score.h5", "differences.md",
                 "heldout.md", "heldout.table1.json", "drive.md", "drive.json", "town_stats.md", "mask_legacy.md",
                 "mask_legacy.table1.json", "reliability.md", "reliability.png"):  # fmt: skip
        assert (out / name).stat().st_size > 100, name
    rel_md = (out / "reliability.md").read_text()
    for model in ("DeepFillv2", "Pix2Pix", "Pix2PixHD", "Ours"):  # every model is calibrated and checked on test
        assert f"| {model} |" in rel_md, model
    assert "Calibration of every model" in (out / "README.md").read_text()
    assert list(json.loads((out / "mask_legacy.table1.json").read_text())["rows"]) == [
        "OL", "DeepFillv2", "Pix2Pix", "Pix2PixHD", "Ours", "Nearest fill", "GT"]  # fmt: skip
    assert "Ours, risk-aware" in json.loads((out / "heldout.table1.json").read_text())["rows"]
    assert "mask ablation" in (out / "README.md").read_text()
    readme = (out / "README.md").read_text()
    assert "machine:" in readme and "commit:" in readme and "Time per stage" in readme and "held-out" in readme
    drive_md = (out / "drive.md").read_text()
    assert "Log replay" in readme and "Ours, risk-aware (risk)" in drive_md
    assert "Ours risk-aware - Ours argmax" in drive_md and "differences" in json.loads((out / "drive.json").read_text())
    # A second run finds every step up to date and only scores again.
    before = (tmp_path / "models" / "ours.h5").stat().st_mtime_ns
    res = runner.invoke(app, ARGS, env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    assert "up to date" in res.output and "run train" not in res.output
    assert (tmp_path / "models" / "ours.h5").stat().st_mtime_ns == before
    readme = (out / "README.md").read_text()
    # The ablations reuse every step of the tables and add their own rows.
    res = runner.invoke(app, [*ARGS, "--ablations"], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    assert "up to date train ours" in " ".join(res.output.split())
    abl = json.loads((out / "ablations.table1.json").read_text())["rows"]
    for row in ("Ours", "Paper's model", "Paper's w/o PatchNCE", "Paper's w/o inpainting L1", "Paper's, 1 D scale",
                "Paper's, U-Net G", "Ours seed 1", "Ours seed 2", "Pix2PixHD seed 1", "Pix2PixHD seed 2", "DeepFillv2 seed 1", "Ours + cleanup",
                "DeepFillv2 + cleanup", "Nearest fill + cleanup"):  # fmt: skip
        assert row in abl, row
    text = (out / "ablations.md").read_text()
    for section in ("Diagnosis on val", "Over training", "Seed to seed", "What cleanup changes", "GT (reference)",
                    "What each part of the paper's model does", "Paper's w/o PatchNCE - Paper's model",
                    "Ours - Paper's model", "Ours + cleanup - Ours"):  # fmt: skip
        assert section in text, section
    assert (out / "README.md").read_text() == readme  # the tables' results are not rewritten
    _every_study_runs_on_what_the_tables_are_made_of(tmp_path, runner)
    _released_weights_give_the_tables_of_the_full_run(tmp_path, runner, t1)


def _released_weights_give_the_tables_of_the_full_run(tmp_path, runner, t1):
    """`make weights` then `make reproduce-table1 FROM=weights` on fresh data: the same Table 1
    as the run that trained (FPS aside, a timing), with no training step."""
    res = runner.invoke(app, [*ARGS, "--write-weights", "weights"], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    assert "run train" not in res.output and "released weights in weights" in res.output
    manifest = json.loads((tmp_path / "weights" / "manifest.json").read_text())
    assert set(manifest["models"]) == {"deepfillv2", "pix2pix", "pix2pixhd", "ours"}
    assert all("calibration" in e for e in manifest["models"].values())
    again = runner.invoke(app, [*ARGS, "--write-weights", "weights"], env={"COLUMNS": "200"})
    assert again.exit_code == 0 and "changed" not in again.output.split("vs manifest")[-1], again.output
    res = runner.invoke(app, [*ARGS, "--from-weights", "weights", "--data", "fresh", "--results", "from_weights"],
                        env={"COLUMNS": "200"})  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "run train" not in res.output and "run calibrate" not in res.output
    rows = json.loads((tmp_path / "from_weights" / "table1.json").read_text())["rows"]
    assert list(rows) == list(t1["rows"])
    for name, row in rows.items():
        assert {k: v for k, v in row.items() if k != "fps"} == {
            k: v for k, v in t1["rows"][name].items() if k != "fps"
        }, name


def test_a_changed_default_reruns_a_training_step_the_arguments_alone_would_skip(tmp_path):
    from stages.experiment.steps import Steps, training_identity

    calls: list[int] = []

    def write(out):
        calls.append(1)
        out.write_text(str(len(calls)))

    target, memo = tmp_path / "a.txt", tmp_path / "memo.json"
    paper, ours = training_identity("ours", "quick", {"w_target": 0.0}), training_identity("ours", "quick")
    assert ours != paper and ours == training_identity("ours", "quick", {"w_target": 10.0})
    Steps(memo, False).run("w", target, write, [], out=target, identity=paper)
    Steps(memo, False).run("w", target, write, [], out=target, identity=paper)
    assert len(calls) == 1  # the same call resolving to the same configs: up to date
    Steps(memo, False).run("w", target, write, [], out=target, identity=ours)
    assert len(calls) == 2  # the same arguments under another default: rerun


def test_a_record_from_before_identities_is_trusted_once_and_upgraded(tmp_path):
    from stages.experiment.steps import Steps

    calls: list[int] = []

    def write(out):
        calls.append(1)
        out.write_text("x")

    target, memo = tmp_path / "a.txt", tmp_path / "memo.json"
    Steps(memo, False).run("w", target, write, [], out=target)  # an old record: no identity
    assert "identity" not in json.loads(memo.read_text())[str(target)]
    Steps(memo, False).run("w", target, write, [], out=target, identity={"a": 1})
    assert len(calls) == 1 and "identity" in json.loads(memo.read_text())[str(target)]
    Steps(memo, False).run("w", target, write, [], out=target, identity={"a": 2})
    assert len(calls) == 2


def test_call_options_reach_the_step_but_not_its_key(tmp_path):
    from stages.experiment.runner import _resume_interrupted
    from stages.experiment.spec import RunOptions
    from stages.experiment.steps import Steps

    seen: list[bool] = []

    def write(out, continue_same_run=False):
        seen.append(continue_same_run)
        out.write_text("x")

    target, memo = tmp_path / "a.txt", tmp_path / "memo.json"
    Steps(memo, False).run("w", target, write, [], out=target, call_options={"continue_same_run": True})
    Steps(memo, False).run("w", target, write, [], out=target)
    assert seen == [True]  # the second call has the same key: up to date
    assert _resume_interrupted(RunOptions()) == {"continue_same_run": True}
    assert _resume_interrupted(RunOptions(force=True)) == {"continue_same_run": False}


def test_dvc_yaml_is_the_one_the_table1_spec_generates():
    from pathlib import Path

    from stages.experiment.dvc import dvc_yaml

    committed = (Path(__file__).parents[1] / "dvc.yaml").read_text()
    assert committed == dvc_yaml(), "dvc.yaml is stale: python -m stages.experiment.dvc > dvc.yaml"
    for needle in (
        "--seq 9",
        "--fill nearest",
        "occplan drive",
        "--name heldout",
        "models/released/ours.h5",
        "occplan release",
    ):
        assert needle in committed, needle


def _write_pid_after(out, delay_s: float, fail: bool = False) -> None:
    """A step for the concurrent runner (module level: a spawned worker imports it)."""
    import os
    import time

    time.sleep(delay_s)
    if fail:
        from stages.core.errors import InputError

        raise InputError(out, "is a step that fails on purpose")
    out.write_text(str(os.getpid()))


def test_concurrent_steps_run_side_by_side_are_remembered_and_report_their_errors(tmp_path):
    import os
    import time

    import pytest

    from stages.core.errors import InputError
    from stages.experiment.steps import StepCall, Steps

    memo = tmp_path / "memo.json"
    outs = [tmp_path / f"{i}.txt" for i in range(2)]
    calls = [StepCall(f"w {i}", o, _write_pid_after, [], {"out": o, "delay_s": 1.0}) for i, o in enumerate(outs)]
    steps = Steps(memo, False)
    t = time.perf_counter()
    steps.run_concurrently(calls, 2)
    wall = time.perf_counter() - t
    pids = {o.read_text() for o in outs}
    assert len(pids) == 2 and str(os.getpid()) not in pids  # two worker processes
    # Each step's seconds are its share of the elapsed time: stage totals stay wall-clock.
    assert sum(s.seconds for s in steps.timings) == pytest.approx(wall, rel=0.15)
    assert all(r["process_seconds"] >= 1.0 for r in json.loads(memo.read_text()).values())
    again = Steps(memo, False)
    again.run_concurrently(calls, 2)
    assert all(s.reused for s in again.timings) and {o.read_text() for o in outs} == pids

    # A step that fails: its error reaches the caller as it was raised; the finished step is kept.
    ok, bad = tmp_path / "ok.txt", tmp_path / "bad.txt"
    failing = [StepCall("ok", ok, _write_pid_after, [], {"out": ok, "delay_s": 0.0}),
               StepCall("bad", bad, _write_pid_after, [], {"out": bad, "delay_s": 1.0, "fail": True})]  # fmt: skip
    with pytest.raises(InputError, match="bad.txt: is a step that fails on purpose"):
        Steps(tmp_path / "memo2.json", False).run_concurrently(failing, 2)
    assert str(ok) in json.loads((tmp_path / "memo2.json").read_text()) and not bad.exists()


def _study_inputs(tmp_path):
    from stages.experiment.spec import TABLE1
    from stages.experiment.studies import StudyInputs

    data, models = tmp_path / "data", tmp_path / "models"
    keys = ["deepfillv2", "pix2pix", "pix2pixhd", "ours"]
    return StudyInputs({s: data / f"frames_seq{s:02d}.h5" for s in TABLE1.sequences},
                       {k: models / f"{k}.h5" for k in keys},
                       {k: [data / f"{k}_val_seq{s:02d}.h5" for s in TABLE1.sequences] for k in keys},
                       {k: data / f"{k}.calibration.h5" for k in keys}, data / "studies", "cpu")  # fmt: skip


def _every_study_runs_on_what_the_tables_are_made_of(tmp_path, runner):
    """The studies of `reproduce --study` (the experiments that were bench scripts), on the
    chain's data: through the CLI and the step memo for one, each study's own function at a
    small size for the others."""
    from stages.experiment.studies import STUDY_MODULES, study

    res = runner.invoke(app, [*ARGS, "--study", "branches"], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    text = (tmp_path / "results" / "studies" / "branches.md").read_text()
    assert "# Study: branches" in text and "| motion | branch F1 %" in text and "rotate" in text.lower()
    res = runner.invoke(app, [*ARGS, "--study", "branches"], env={"COLUMNS": "200"})
    assert res.exit_code == 0 and "up to date study branches" in " ".join(res.output.split()), res.output
    inputs = _study_inputs(tmp_path)
    small = {"risk": {"n": 8}, "topology": {"n": 4}, "seen-obstacles": {"n": 3}, "own-obstacles": {"n": 4},
             "val-table1": {"workers": 1},
             "road-iou-by-distance": {"per_file_frames": 4}, "work-size-ceiling": {"plans": 3, "per_file": 4},
             "bf16": {"steps": 2}}  # fmt: skip
    assert set(small) | {"branches"} == set(STUDY_MODULES)
    for name, params in small.items():
        report = study(name).run(inputs, **params)
        assert report.markdown.count("\n|") >= 2 or name == "bf16", (name, report.markdown)
        assert "nan [" not in report.markdown, (name, report.markdown)
        if name == "seen-obstacles":  # the model's map under the planner's rule, with its own obstacles kept too
            assert "| the planner's rule, the map's own obstacles kept |" in report.markdown, report.markdown
        if name == "own-obstacles":  # every model both ways, and the adoption rule's verdict on Ours
            assert "| ours |" in report.markdown and "adopt" in report.markdown, report.markdown
        if name == "road-iou-by-distance":  # both tables, and the boundary error's paired intervals
            assert report.markdown.count("Road boundary error") == 2 and "| ours |" in report.markdown, report.markdown
    assert (tmp_path / "data" / "studies" / "val_frames_seq00.plan.h5").exists()  # val-table1's own plans
