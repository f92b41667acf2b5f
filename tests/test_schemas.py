"""Every declared dataset of every artifact kind, re-sealed with another dtype, another per-row
shape or a row short, is refused by its reader in one sentence naming the file and the dataset.

The seal only says a file is what some writer wrote; these are the checks behind it
(:mod:`stages.io.schemas`). The CLI cases are the ones found by hand: a plans file whose branch
counts are bytes, a model whose float32 weights are stored as u1 (it used to run with zeroed
layers), a plans file whose status is a row short (it used to be scored).
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from occplan_cli.app import app
from stages.core.errors import InputError
from stages.io.schemas import SCHEMA_DATASETS, Dataset
from tests.conftest import write_hand_made_sim
from tests.sealing import edited


@pytest.fixture(scope="module")
def artifacts(tiny_frames: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    from stages.pipelines.calibrate import calibrate_file, reliability_file
    from stages.pipelines.drive import drive_file
    from stages.pipelines.fill import fill_file
    from stages.pipelines.plan import plan_file, skeletonize_file
    from stages.planning.online import DriveConfig

    d = tmp_path_factory.mktemp("kinds")
    frames = d / "frames.h5"
    shutil.copy(tiny_frames, frames)
    fill_file(frames, d / "maps.h5", split="all")
    skeletonize_file(frames, d / "frames.skeleton.h5")
    plan_file(frames, d / "frames.plan.h5")
    drive_file(frames, d / "drive.h5", DriveConfig(layer="lidar"), row="OL", last=int(_first_ids(frames) + 6))
    calibrate_file([d / "maps.h5"], d / "cal.h5", split="all", max_frames=20)
    reliability_file([d / "maps.h5"], d / "rel.h5", calibration_file=d / "cal.h5", split="all", max_frames=10)
    write_hand_made_sim(d / "sim.h5")
    return {"occplan.frames": frames, "occplan.maps": d / "maps.h5", "occplan.skeleton": d / "frames.skeleton.h5",
            "occplan.plans": d / "frames.plan.h5", "occplan.drive": d / "drive.h5",
            "occplan.calibration": d / "cal.h5", "occplan.reliability": d / "rel.h5",
            "occplan.sim": d / "sim.h5"}  # fmt: skip


def _first_ids(frames: Path) -> int:
    with h5py.File(frames) as f:
        return int(f["frame"][0])


def _readers() -> dict[str, Callable[[Path], object]]:
    from stages.io.calibration import read_calibration, read_reliability
    from stages.io.frames import open_frames
    from stages.io.maps import open_maps
    from stages.io.plans import open_plans, open_skeleton
    from stages.io.sim import read_sim
    from stages.pipelines.drive import read_drive_frames

    def opened(fn: Callable[[Path], h5py.File]) -> Callable[[Path], object]:
        def read(p: Path) -> object:
            with fn(p):
                return None

        return read

    return {"occplan.frames": opened(open_frames), "occplan.maps": opened(open_maps),
            "occplan.skeleton": opened(open_skeleton), "occplan.plans": opened(open_plans),
            "occplan.drive": lambda p: read_drive_frames([p]), "occplan.calibration": read_calibration,
            "occplan.reliability": read_reliability, "occplan.sim": read_sim}  # fmt: skip


def _other_dtype(dtype: np.dtype) -> np.dtype:
    """A plausible wrong dtype: what a careless writer would store instead."""
    return np.dtype(np.float64) if dtype.kind in "iub" else np.dtype(np.int16)


def _mutate(f: h5py.File, name: str, mutation: str) -> None:
    data = f[name][...]
    if mutation == "dtype":
        new = np.nan_to_num(data, nan=0.0, posinf=0.0, neginf=0.0).astype(_other_dtype(data.dtype))
    elif mutation == "shape":
        new = np.stack([data, data], axis=-1)
    else:
        new = data[:-1]
    del f[name]
    f.create_dataset(name, data=new)


def _cases() -> list[tuple[str, str, str]]:
    out = []
    for schema, specs in SCHEMA_DATASETS.items():
        for d in specs:
            for mutation in ("dtype", "shape", "rows"):
                if mutation == "rows" and not d.rows:
                    continue
                out.append((schema, d.name, mutation))
    return out


def _target(d: Dataset, mutation: str, f: h5py.File) -> str:
    """The stored array a mutation of ``d`` edits (the first layer's, the ragged part's)."""
    name = f"{json.loads(f.attrs['layers'])[0]}/{d.name}" if d.per_layer else d.name
    if d.ragged:
        name += "/offsets" if mutation == "rows" else "/values"
    return name


@pytest.mark.parametrize(("schema", "dataset", "mutation"), _cases())
def test_every_declared_dataset_is_checked(schema, dataset, mutation, artifacts, tmp_path):
    if schema not in artifacts:
        pytest.skip(f"{schema} is written by occplan, not read back (no reader to refuse it)")
    spec = next(d for d in SCHEMA_DATASETS[schema] if d.name == dataset)
    path = tmp_path / artifacts[schema].name
    shutil.copy(artifacts[schema], path)
    if schema == "occplan.maps":
        with edited(path) as f:
            f.attrs["frames_file"] = str(artifacts["occplan.frames"])
    with edited(path) as f:
        name = _target(spec, mutation, f)
        if f[name].shape[:1] == (0,) and mutation != "rows":
            pytest.skip(f"{name} is empty in the fixture")
        _mutate(f, name, mutation)
    with pytest.raises(InputError) as err:
        _readers()[schema](path)
    text = str(err.value)
    assert str(path) in text and spec.name.split("/")[-1] in text and "\n" not in text, text


runner = CliRunner()


def _plans_copy(artifacts: dict[str, Path], tmp_path: Path) -> Path:
    p = tmp_path / "frames.plan.h5"
    shutil.copy(artifacts["occplan.plans"], p)
    return p


def _refused(args: list, damaged: Path, *words: str) -> None:
    res = runner.invoke(app, [str(a) for a in args], env={"COLUMNS": "250"})
    assert res.exit_code == 2, res.output
    text = " ".join(res.output.split())
    assert "Traceback" not in res.output and res.output.count("error:") == 1 and str(damaged) in text, res.output
    for w in words:
        assert w in text, (w, text)


def test_branch_counts_stored_as_bytes_are_refused_by_score(artifacts, tmp_path):
    plans = _plans_copy(artifacts, tmp_path)
    with edited(plans) as f:
        data = f["lidar/branch_count"][...]
        del f["lidar/branch_count"]
        f.create_dataset("lidar/branch_count", data=np.array([str(v).encode() for v in data], dtype="S4"))
    _refused(["score", "--plans", plans, "--out", tmp_path / "r", "--split", "all"], plans, "lidar/branch_count",
             "dtype |S4")  # fmt: skip


def test_status_a_row_short_is_refused_by_score(artifacts, tmp_path):
    plans = _plans_copy(artifacts, tmp_path)
    with edited(plans) as f:
        data = f["gt/status"][...]
        del f["gt/status"]
        f.create_dataset("gt/status", data=data[:-1])
    _refused(["score", "--plans", plans, "--out", tmp_path / "r", "--split", "all"], plans, "gt/status", "rows")


def test_float_weights_stored_as_bytes_are_refused(tiny_frames, tmp_path):
    from stages.pipelines.models import train_model

    model = tmp_path / "m.h5"
    train_model("pix2pix", [tiny_frames], model, epochs=1, device="cpu")
    with edited(model) as f:
        names: list[str] = []
        f["weights"].visititems(lambda n, o: names.append(n) if isinstance(o, h5py.Dataset) else None)
        name = "weights/" + next(n for n in names if n.endswith("weight"))
        data = f[name][...]
        del f[name]
        f.create_dataset(name, data=data.astype(np.uint8))
    _refused(["inpaint", "--model", model, "--frames", tiny_frames, "--out", tmp_path / "o", "--device", "cpu"],
             model, "uint8", "float32")  # fmt: skip
