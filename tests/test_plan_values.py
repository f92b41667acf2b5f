"""A plan file's values are checked where it is read (``score``, ``show --plan``): paths finite and
inside the image, statuses known and agreeing with success, local goals inside the image, branch
counts a skeleton can have, frame ids unique. Each damaged file is re-sealed with the project's
own seal, so only the value check can catch it."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from occplan_cli.app import app
from tests.sealing import edited


@pytest.fixture(scope="module")
def planned(tiny_frames: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    from stages.pipelines.plan import plan_file

    out = tmp_path_factory.mktemp("planvalues") / "frames.plan.h5"
    plan_file(tiny_frames, out)
    return out


def _set(name: str, change: Callable[[np.ndarray], None]) -> Callable[[h5py.File], None]:
    """Change dataset ``name`` in place (``change`` edits the array it is given)."""

    def edit(f: h5py.File) -> None:
        data = f[name][...]
        change(data)
        f[name][...] = data

    return edit


def _put(index: tuple, value: float) -> Callable[[np.ndarray], None]:
    def change(a: np.ndarray) -> None:
        a[index] = value

    return change


def _flip_first(a: np.ndarray) -> None:
    a[0] = 1 - a[0]


def _repeat_first(a: np.ndarray) -> None:
    a[1] = a[0]


CASES = {
    "NaN in a path": (_set("lidar/path/values", _put((0, 0), np.nan)), "lidar/path"),
    "a path at 1e30": (_set("lidar/path/values", _put((0, 1), 1e30)), "lidar/path"),
    "an unknown status": (_set("gt/status", _put((0,), 200)), "gt/status outside"),
    "success against status": (_set("gt/success", _flip_first), "gt/success"),
    "branch count INT_MAX": (_set("lidar/branch_count", _put((0,), 2**31 - 1)), "lidar/branch_count"),
    "a goal at infinity": (_set("gt/local_goal", _put((0, 0), np.inf)), "gt/local_goal"),
    "repeated frame ids": (_set("frame", _repeat_first), "twice or out of order"),
    "an fps of 'abc'": (lambda f: f.attrs.__setitem__("fps", "abc"), "fps attribute that is not a number"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_plan_file_with_values_that_are_not_plans_is_refused(planned: Path, tmp_path: Path, case: str) -> None:
    bad = tmp_path / "frames.plan.h5"
    shutil.copy(planned, bad)
    edit, words = CASES[case]
    with edited(bad) as f:
        edit(f)
    res = CliRunner().invoke(app, ["score", "--plans", str(bad), "--out", str(tmp_path / "res"), "--split", "all"],
                             env={"COLUMNS": "200"})  # fmt: skip
    lines = [line for line in res.output.splitlines() if line.strip()]
    assert res.exit_code == 2 and len(lines) == 1 and "frames.plan.h5" in res.output, (case, res.output)
    assert words in res.output and "Traceback" not in res.output, (case, res.output)
    assert not (tmp_path / "res").exists()


def test_the_plans_as_written_are_read(planned: Path) -> None:
    from stages.io.plans import read_plans

    plans = read_plans(planned)
    assert set(plans.layers) == {"lidar", "gt"} and all(
        len(p.status) == len(plans.frame) for p in plans.layers.values()
    )
