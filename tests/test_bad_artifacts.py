"""Every artifact a command reads, damaged in every way the reliability issue lists: the command
exits with code 2 and one line naming the file, never a traceback, and writes nothing."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from occplan_cli.app import app
from tests.sealing import edited, reseal

runner = CliRunner()


@pytest.fixture(scope="module")
def artifacts(tiny_frames: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    from stages.pipelines.models import inpaint_file, train_model
    from stages.pipelines.plan import plan_file, skeletonize_file

    d = tmp_path_factory.mktemp("good")
    frames = d / "frames.h5"
    shutil.copy(tiny_frames, frames)
    skeletonize_file(frames, d / "frames.skeleton.h5")
    plan_file(frames, d / "frames.plan.h5", skeleton_file=d / "frames.skeleton.h5")
    train_model("pix2pix", [frames], d / "model.h5", epochs=1, device="cpu")
    inpaint_file(d / "model.h5", frames, d / "maps.h5", split="all", device="cpu", fps_runs=1)
    return {"frames": frames, "skeleton": d / "frames.skeleton.h5", "plans": d / "frames.plan.h5",
            "model": d / "model.h5", "maps": d / "maps.h5"}  # fmt: skip


def _replace(f: h5py.File, name: str, data: np.ndarray) -> None:
    del f[name]
    f.create_dataset(name, data=data)


def _flip_a_chunk(f: h5py.File, name: str) -> None:
    """Overwrite bytes inside the first stored chunk of ``name`` (what a bad disk block does)."""
    info = f[name].id.get_chunk_info(0)
    path = f.filename
    f.close()
    with open(path, "r+b") as fh:
        fh.seek(info.byte_offset + info.size // 2)
        fh.write(b"\xde\xad\xbe\xef" * 4)


MUTATIONS: dict[str, Callable[[h5py.File, str], None]] = {
    "wrong schema": lambda f, ds: f.attrs.__setitem__("schema", "occplan.other"),
    "wrong version": lambda f, ds: f.attrs.__setitem__("schema_version", 99),
    "incomplete": lambda f, ds: f.attrs.__delitem__("complete"),
    "missing dataset": lambda f, ds: f.__delitem__(ds),
    "wrong dtype": lambda f, ds: _replace(f, ds, f[ds][...].astype(np.complex64)),
    "wrong shape": lambda f, ds: _replace(f, ds, f[ds][...][:-1]),
    "damaged chunk": _flip_a_chunk,
}

#: artifact -> (the dataset to damage, the command that reads it)
CONSUMERS: dict[str, tuple[str, Callable[[dict[str, Path], Path], list[str]]]] = {
    "frames": ("lidar", lambda a, out: ["plan", "--map", a["frames"], "--out", out]),
    "skeleton": (
        "lidar/drivable",
        lambda a, out: ["plan", "--map", a["frames"], "--skeleton", a["skeleton"], "--out", out],
    ),  # fmt: skip
    "plans": ("gt/path/offsets", lambda a, out: ["score", "--plans", a["plans"], "--out", out, "--split", "all"]),
    "maps": ("pred", lambda a, out: ["plan", "--map", a["maps"], "--out", out]),
    "model": ("weights", lambda a, out: ["inpaint", "--model", a["model"], "--frames", a["frames"], "--out", out]),
}


#: What each consumer's command needs beside the damaged file (nothing more: e.g. a skeleton file
#: beside a frames file would be picked up by `plan` and fail first, naming itself).
NEEDS = {"frames": ["frames"], "skeleton": ["frames", "skeleton"], "plans": ["plans"], "maps": ["frames", "maps"],
         "model": ["model", "frames"]}  # fmt: skip


def _copies(artifacts: dict[str, Path], kind: str, tmp_path: Path) -> dict[str, Path]:
    local = {k: tmp_path / artifacts[k].name for k in NEEDS[kind]}
    for k, p in local.items():
        shutil.copy(artifacts[k], p)
    if kind == "maps":  # the maps file names its frames file: point it at the copy
        with edited(local["maps"]) as f:
            f.attrs["frames_file"] = str(local["frames"])
    return local


def _run(args: list) -> tuple[int, str]:
    res = runner.invoke(app, [str(a) for a in args], env={"COLUMNS": "250"})
    return res.exit_code, res.output


def _check_refused(code: int, output: str, damaged: Path, out: Path) -> None:
    assert code == 2, output
    assert "Traceback" not in output and output.count("error:") == 1, output
    assert str(damaged) in output, output
    assert not out.exists()


@pytest.mark.parametrize("sealed_again", [False, True], ids=["as damaged", "resealed"])
@pytest.mark.parametrize("kind", list(CONSUMERS))
@pytest.mark.parametrize("mutation", list(MUTATIONS))
def test_damaged_artifact_is_refused_in_one_line(kind, mutation, sealed_again, artifacts, tmp_path):
    """Any edit breaks the seal; resealed, the same edit must still be caught by the checks
    behind it (schema, version, completeness, datasets, chunk checksums)."""
    dataset, command = CONSUMERS[kind]
    if kind == "model" and mutation in ("wrong shape", "wrong dtype", "damaged chunk", "missing dataset"):
        dataset = _first_weight(artifacts["model"])
    local = _copies(artifacts, kind, tmp_path)
    f = h5py.File(local[kind], "a")
    try:
        MUTATIONS[mutation](f, dataset)
    finally:
        if f.id.valid:
            f.close()
    if sealed_again:
        reseal(local[kind])
    out = tmp_path / "out"
    code, output = _run(command(local, out))
    _check_refused(code, output, local[kind], out)
    assert ("seal" in output or "checksum" in output or "damaged" in output) or sealed_again, output


def _first_weight(model: Path) -> str:
    names: list[str] = []
    with h5py.File(model) as f:
        f["weights"].visititems(lambda n, o: names.append(f"weights/{n}") if isinstance(o, h5py.Dataset) else None)
    return next(n for n in names if n.endswith("weight"))


@pytest.mark.parametrize("kind", list(CONSUMERS))
def test_truncated_and_foreign_files_are_refused(kind, artifacts, tmp_path):
    _, command = CONSUMERS[kind]
    local = _copies(artifacts, kind, tmp_path)
    raw = local[kind].read_bytes()
    for damaged in (raw[: len(raw) * 3 // 5], b"not an HDF5 file at all" * 100):
        local[kind].write_bytes(damaged)
        out = tmp_path / "out"
        code, output = _run(command(local, out))
        _check_refused(code, output, local[kind], out)


@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_non_finite_poses_are_refused(value, artifacts, tmp_path):
    frames = tmp_path / "frames.h5"
    shutil.copy(artifacts["frames"], frames)
    with edited(frames) as f:
        f["pose"][3, 0, 3] = value
    code, output = _run(["plan", "--map", frames, "--out", tmp_path / "out"])
    _check_refused(code, output, frames, tmp_path / "out")
    assert "pose" in output


def test_nan_weights_are_refused(artifacts, tmp_path):
    model = tmp_path / "model.h5"
    shutil.copy(artifacts["model"], model)
    name = _first_weight(model)
    with edited(model) as f:
        f[name][...] = np.nan
    code, output = _run(["inpaint", "--model", model, "--frames", artifacts["frames"], "--out", tmp_path / "o"])
    _check_refused(code, output, model, tmp_path / "o")
    assert "NaN" in output
