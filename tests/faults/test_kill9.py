"""Crash safety: ``kill -9`` at random moments of render, train, inpaint and plan.

For each stage the harness first runs the command to completion (the reference and its wall
time), then starts it again on a fresh target and SIGKILLs it after a random delay, several
times in a row without cleaning up. After every kill the target is either absent or a complete,
valid artifact; a final uninterrupted rerun must finish (resuming where it can) and produce the
same data as the reference. CI runs two kills per stage; ``-m slow`` runs eight.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
import zlib
from pathlib import Path

import h5py
import numpy as np
import pytest

from stages.core.errors import InputError
from stages.io.artifacts import open_artifact

DRIVER = Path(__file__).with_name("driver.py")
GEOM_ARGS = ["--size-px", "128", "--m-per-px", "0.8"]


def _start(args: list[str]) -> subprocess.Popen:
    env = dict(os.environ, COLUMNS="200", OMP_NUM_THREADS="1")
    return subprocess.Popen([sys.executable, str(DRIVER), *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)  # fmt: skip


def _run(args: list[str]) -> tuple[float, str]:
    t = time.perf_counter()
    p = _start(args)
    _, err = p.communicate(timeout=600)
    assert p.returncode == 0, err[-3000:]
    return time.perf_counter() - t, err


def _datasets(path: Path) -> dict[str, np.ndarray]:
    """Every dataset of a file, by name (what 'the same result' compares)."""
    out: dict[str, np.ndarray] = {}
    with h5py.File(path, "r") as f:
        f.visititems(lambda name, obj: out.__setitem__(name, obj[...]) if isinstance(obj, h5py.Dataset) else None)
    return out


def _valid_or_absent(target: Path, schema: str) -> bool:
    """True if a complete artifact is at ``target``, False if none; fails on anything else."""
    if not target.exists():
        return False
    try:
        with open_artifact(target, schema) as f:
            assert bool(f.attrs["complete"])
    except InputError as err:  # pragma: no cover - the failure this harness exists to catch
        pytest.fail(f"a kill left a damaged artifact at the target: {err}")
    return True


def _kill_loop(args: list[str], target: Path, schema: str, t_ref: float, kills: int, seed: int) -> int:
    """Kill the command ``kills`` times at random moments; returns how many runs finished anyway."""
    rng = np.random.default_rng(seed)
    finished = 0
    for _ in range(kills):
        if target.exists():
            break  # a run got to the end before its kill; nothing left to interrupt
        p = _start(args)
        time.sleep(float(rng.uniform(0.15, 0.95)) * t_ref)
        p.send_signal(signal.SIGKILL)
        p.communicate(timeout=60)
        finished += p.returncode == 0
        _valid_or_absent(target, schema)
    return finished


@pytest.fixture(scope="module")
def model_file(tiny_frames: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("model") / "m.h5"
    _run(["train", "--model", "pix2pix", "--frames", tiny_frames, "--out", out, "--epochs", "1", "--device", "cpu"])
    return out


def _stage_args(stage: str, out: Path, tiny_root: Path, tiny_frames: Path, model_file: Path | None) -> list[str]:
    if stage == "render":
        return ["render", "--root", tiny_root, "--seq", "0", "--out", out, *GEOM_ARGS]
    if stage == "train":
        return ["train", "--model", "pix2pix", "--frames", tiny_frames, "--out", out, "--epochs", "3",
                "--device", "cpu", "--checkpoint-minutes", "0"]  # fmt: skip
    if stage == "inpaint":
        return ["inpaint", "--model", model_file, "--frames", tiny_frames, "--out", out, "--split", "all",
                "--device", "cpu"]  # fmt: skip
    return ["plan", "--map", tiny_frames, "--out", out]


SCHEMAS = {"render": "occplan.frames", "train": "occplan.model", "inpaint": "occplan.maps", "plan": "occplan.plans"}
#: Datasets that legitimately differ between runs: measured times (planner milliseconds per frame).
VOLATILE = {"ms"}


def _check_stage(stage: str, kills: int, tmp_path: Path, tiny_root: Path, tiny_frames: Path, model_file: Path) -> None:
    ref = tmp_path / "ref.h5"
    t_ref, _ = _run(_stage_args(stage, ref, tiny_root, tiny_frames, model_file))
    target = tmp_path / "killed.h5"
    args = _stage_args(stage, target, tiny_root, tiny_frames, model_file)
    _kill_loop(args, target, SCHEMAS[stage], t_ref, kills, seed=zlib.crc32(stage.encode()))
    if not target.exists():
        _, _err = _run(args)
    assert _valid_or_absent(target, SCHEMAS[stage])
    a, b = _datasets(ref), _datasets(target)
    assert a.keys() == b.keys()
    for name in a:
        if name.split("/")[-1] not in VOLATILE:
            assert np.array_equal(a[name], b[name], equal_nan=a[name].dtype.kind == "f"), f"{stage}: {name} differs"
    assert not target.with_name(target.name + ".partial").exists()
    assert not target.with_name(target.name + ".parts").exists()


@pytest.mark.parametrize("stage", ["render", "train", "inpaint", "plan"])
def test_kill9_twice_leaves_valid_artifacts_and_resumes(stage, tmp_path, tiny_root, tiny_frames, model_file):
    _check_stage(stage, 2, tmp_path, tiny_root, tiny_frames, model_file)


@pytest.mark.slow
@pytest.mark.parametrize("stage", ["render", "train", "inpaint", "plan"])
def test_kill9_eight_times(stage, tmp_path, tiny_root, tiny_frames, model_file):
    _check_stage(stage, 8, tmp_path, tiny_root, tiny_frames, model_file)


def test_second_process_writing_the_same_target_is_refused(tiny_root, tmp_path):
    target = tmp_path / "busy.h5"
    first = _start(["render", "--root", tiny_root, "--seq", "0", "--out", target, *GEOM_ARGS])
    lock = target.with_name(target.name + ".lock")
    deadline = time.time() + 120
    while not lock.exists() and time.time() < deadline and first.poll() is None:
        time.sleep(0.01)
    assert lock.exists(), "the first render never took the write lock"
    time.sleep(0.2)  # the lock file is created just before it is locked
    first.send_signal(signal.SIGSTOP)  # hold it inside its write, however fast this machine is
    second = _start(["render", "--root", tiny_root, "--seq", "0", "--out", target, *GEOM_ARGS])
    try:
        _, err = second.communicate(timeout=120)
    finally:
        first.send_signal(signal.SIGCONT)
    err = " ".join(err.split())
    assert second.returncode == 2 and "another occplan process is writing this file" in err and "Traceback" not in err
    _, err1 = first.communicate(timeout=300)
    assert first.returncode == 0, err1[-2000:]
    with open_artifact(target, "occplan.frames"):
        pass


def _results_state(folder: Path) -> dict[str, bytes] | None:
    """Every file of a results folder by relative path (None: no folder)."""
    if not folder.exists():
        return None
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _complete_results(folder: Path, ref: Path) -> bool:
    """Whether a results folder holds every file of the uninterrupted run's ``ref`` with the same
    content (score.h5 is compared as a valid artifact: it records when it was made)."""
    got, want = _results_state(folder) or {}, _results_state(ref) or {}
    if not set(want) <= set(got) or "table1.json" not in want:
        return False
    same = all(got[k] == v for k, v in want.items() if k != "score.h5")
    return same and _valid_or_absent(folder / "score.h5", "occplan.scores")


def test_kill9_during_score_leaves_the_old_folder_or_a_complete_one(tmp_path, tiny_frames):
    plans = tmp_path / "p.h5"
    _run(["plan", "--map", tiny_frames, "--out", plans])
    args = ["score", "--plans", plans, "--split", "all", "--force", "--out"]
    ref = tmp_path / "ref"
    t_ref, _ = _run([*args, ref])
    rng = np.random.default_rng(7)
    # A first score killed: no folder, or a complete one; never some tables without the others.
    fresh = tmp_path / "fresh"
    for _ in range(3):
        p = _start([*args, fresh])
        time.sleep(float(rng.uniform(0.3, 1.0)) * t_ref)
        p.send_signal(signal.SIGKILL)
        p.communicate(timeout=60)
        assert _results_state(fresh) is None or _complete_results(fresh, ref)
    # What a kill left beside the target (fresh.partial/) is dropped by the next run on it.
    _run([*args, fresh])
    assert _complete_results(fresh, ref)
    # A rerun over an older folder (with a file of the user's) killed: the old folder, or a new complete one.
    target = tmp_path / "results"
    shutil.copytree(ref, target)
    (target / "table1.md").write_text("an older table")
    (target / "notes.txt").write_text("the user's")
    old = _results_state(target)
    for _ in range(3):
        p = _start([*args, target])
        time.sleep(float(rng.uniform(0.3, 1.0)) * t_ref)
        p.send_signal(signal.SIGKILL)
        p.communicate(timeout=60)
        state = _results_state(target)
        assert state is None or state == old or _complete_results(target, ref), sorted(state or {})
    _run([*args, target])
    assert _complete_results(target, ref) and (target / "notes.txt").read_text() == "the user's"
    assert not any(p.name.startswith(("results.", "fresh.")) for p in tmp_path.iterdir())  # no .partial, .old


def test_a_crash_after_the_tables_leaves_the_old_results_folder_untouched(tmp_path, tiny_frames, monkeypatch):
    """Deterministic twin of the kill test: score dies after writing its tables, before its figures."""
    import stages.pipelines.score as pipeline

    plans = tmp_path / "p.h5"
    _run(["plan", "--map", tiny_frames, "--out", plans])
    target = tmp_path / "results"
    pipeline.score_plans([plans], target, split="all")
    (target / "notes.txt").write_text("the user's")
    old = _results_state(target)

    def crash(*args: object, **kwargs: object) -> list[Path]:
        raise RuntimeError("killed while drawing")

    monkeypatch.setattr(pipeline, "_turn_figures", crash)
    with pytest.raises(RuntimeError, match="killed while drawing"):
        pipeline.score_plans([plans], target, split="all", force=True, reference="OL")
    assert _results_state(target) == old
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.h5", "results"]
