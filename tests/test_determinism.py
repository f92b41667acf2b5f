"""Determinism: synth, render, plan and score give identical results across runs and across
worker / thread counts; CPU training is reproducible from its seed."""

from __future__ import annotations

import filecmp
import os
import subprocess
import sys
from pathlib import Path

import torch

from tests.artifact_diff import artifact_differences


def _cli(args: list, threads: int = 2, cwd: Path | None = None) -> None:
    env = dict(os.environ, NUMBA_NUM_THREADS=str(threads), OMP_NUM_THREADS=str(threads), COLUMNS="200")
    res = subprocess.run([sys.executable, "-m", "occplan_cli", *map(str, args)], capture_output=True, text=True,
                         env=env, timeout=600, cwd=cwd)  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]


def _tree_differences(a: Path, b: Path) -> list[str]:
    files_a = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    files_b = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    if files_a != files_b:
        return [f"file lists differ: {set(files_a) ^ set(files_b)}"]
    return [str(r) for r in files_a if not filecmp.cmp(a / r, b / r, shallow=False)]


def test_synth_is_byte_identical_across_runs_and_thread_counts(tmp_path):
    args = ["synth", "--seq", "3", "--frames", "12", "--azimuth-res-deg", "1.0"]
    _cli([*args, "--out", tmp_path / "a"], threads=1)
    _cli([*args, "--out", tmp_path / "b"], threads=2)
    diffs = [d for d in _tree_differences(tmp_path / "a", tmp_path / "b") if ".occplan-synth" not in d]
    assert diffs == []


def test_render_is_identical_across_workers(tiny_root, tiny_frames, tmp_path):
    from stages.pipelines.render import render_sequence
    from tests.conftest import TINY_GEOM

    out = tmp_path / "w2.h5"
    render_sequence(tiny_root, 0, out, geom=TINY_GEOM, workers=2, source="synthetic")
    assert artifact_differences(tiny_frames, out) == []


def test_plan_and_score_are_identical_across_runs_and_thread_counts(tiny_frames, tmp_path):
    for run, threads in (("a", 1), ("b", 2)):
        d = tmp_path / run
        d.mkdir()
        _cli(["plan", "--map", tiny_frames, "--out", d / "plan.h5"], threads=threads)
        _cli(["score", "--plans", d / "plan.h5", "--out", d / "results", "--split", "all"], threads=threads)
    assert artifact_differences(tmp_path / "a" / "plan.h5", tmp_path / "b" / "plan.h5", ("ms",)) == []
    ra, rb = tmp_path / "a" / "results", tmp_path / "b" / "results"
    # The inputs are the two runs' plan files, which differ in their timestamps and timings only.
    assert artifact_differences(ra / "score.h5", rb / "score.h5", ignore_attrs=("inputs",)) == []
    for name in ("table1.md", "table1.csv", "table2.md"):
        assert (ra / name).read_text() == (rb / name).read_text(), name


def test_cpu_training_is_reproducible_from_its_seed(tmp_path):
    from stages.models.registry import TrainConfig, build_model, model_config
    from stages.models.training import train
    from tests.test_models import TINY, _tiny_data

    cfg = TrainConfig(epochs_constant=1, epochs_decay=1, batch_size=2, work_px=32, seed=11)
    models = []
    for run in ("a", "b"):
        torch.manual_seed(cfg.seed)
        model = build_model("ours", model_config("ours", "quick", **TINY["ours"]))
        train(model, _tiny_data(), None, cfg, tmp_path / run, device=torch.device("cpu"))
        models.append(model.state_dict())
    for k in models[0]:
        assert torch.equal(models[0][k], models[1][k]), k
    assert (tmp_path / "a" / "losses.csv").read_text() == (tmp_path / "b" / "losses.csv").read_text()
