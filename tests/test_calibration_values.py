"""A calibration's values are checked where it is read: its numbers come from its checked datasets,
finite and in range, its box curve monotone, and it applies only to the model it was fitted for.
Each damaged file is re-sealed with the project's own seal, so only the value check can catch it."""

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
def fitted(fill_maps: tuple[Path, Path], tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """Nearest-fill maps of the tiny frames and a calibration fitted on them."""
    from stages.pipelines.calibrate import calibrate_file

    cal = tmp_path_factory.mktemp("calvalues") / "cal.h5"
    calibrate_file([fill_maps[1]], cal, split="all", max_frames=12)
    return fill_maps[1], cal


def _replace(name: str, value: np.ndarray) -> Callable[[h5py.File], None]:
    def edit(f: h5py.File) -> None:
        del f[name]
        f.create_dataset(name, data=np.asarray(value, np.float64))

    return edit


def _modify(name: str, change: Callable[[np.ndarray], np.ndarray]) -> Callable[[h5py.File], None]:
    def edit(f: h5py.File) -> None:
        value = change(np.asarray(f[name][()], np.float64))
        del f[name]
        f.create_dataset(name, data=value)

    return edit


def _set_attr(name: str, value: str) -> Callable[[h5py.File], None]:
    def edit(f: h5py.File) -> None:
        f.attrs[name] = value

    return edit


CASES = {
    "nan temperature": (_replace("band_temperature", [np.nan, 1, 1, 1, 1]), "band temperatures outside"),
    "zero temperature": (_replace("band_temperature", [0.0, 1, 1, 1, 1]), "band temperatures outside"),
    "negative temperature": (_replace("band_temperature", [-2.0, 1, 1, 1, 1]), "band temperatures outside"),
    "too few temperatures": (_replace("band_temperature", [1.0, 1.0, 1.0]), "not one per distance band"),
    "reversed curve": (_modify("box_x", lambda x: x[::-1].copy()), "not increasing"),
    "curve past 1": (_modify("box_y", lambda y: np.r_[y[:-1], 7.0]), "never decreasing"),
    "curve of other lengths": (_replace("box_y", np.linspace(0.0, 1.0, 57)), "box curve of"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_calibration_with_bad_numbers_is_refused_in_one_line(fitted, tmp_path: Path, case: str) -> None:
    maps, cal = fitted
    bad = tmp_path / "cal.h5"
    shutil.copy(cal, bad)
    edit, words = CASES[case]
    with edited(bad) as f:
        edit(f)
    for args in (["plan", "--map", str(maps), "--mode", "risk", "--calibration", str(bad), "--out",
                  str(tmp_path / "x.plan.h5")],
                 ["reliability", "--maps", str(maps), "--calibration", str(bad), "--out", str(tmp_path / "r.h5")]):  # fmt: skip
        res = CliRunner().invoke(app, args, env={"COLUMNS": "200"})
        lines = [line for line in res.output.splitlines() if line.strip() and not line.startswith("--mode")]
        assert res.exit_code == 2 and "cal.h5" in res.output, (case, res.output)
        assert words in res.output and len(lines) == 1 and "Traceback" not in res.output, (case, res.output)
    assert not (tmp_path / "x.plan.h5").exists() and not (tmp_path / "r.h5").exists()


def test_the_attribute_cannot_say_other_numbers_than_the_datasets(fitted, tmp_path: Path) -> None:
    from stages.core.errors import InputError
    from stages.io.calibration import read_calibration

    _, cal = fitted
    good, model = read_calibration(cal)
    assert model == "Nearest fill" and good.model == "Nearest fill" and not good.is_identity
    bad = tmp_path / "cal.h5"
    shutil.copy(cal, bad)
    with edited(bad) as f:
        f["band_temperature"][0] = good.band_temperatures[0] * 2  # still a usable number: only the JSON disagrees
    with pytest.raises(InputError, match="say other numbers"):
        read_calibration(bad)


def test_a_calibration_applies_only_to_the_model_it_was_fitted_for(fitted, tmp_path: Path) -> None:
    maps, cal = fitted
    other = tmp_path / "cal.h5"
    shutil.copy(cal, other)
    with edited(other) as f:
        _set_attr("model", "Pix2Pix")(f)
    res = CliRunner().invoke(app, ["plan", "--map", str(maps), "--mode", "risk", "--calibration", str(other),
                                   "--out", str(tmp_path / "x.plan.h5")], env={"COLUMNS": "200"})  # fmt: skip
    assert res.exit_code == 2 and "'Pix2Pix'" in res.output and "'Nearest fill'" in res.output, res.output
    # The model's own calibration plans.
    res = CliRunner().invoke(app, ["plan", "--map", str(maps), "--mode", "risk", "--calibration", str(cal),
                                   "--out", str(tmp_path / "ok.plan.h5")], env={"COLUMNS": "200"})  # fmt: skip
    assert res.exit_code == 0, res.output


def test_attributes_of_the_wrong_kind_are_refused_in_one_line(fitted, tmp_path: Path) -> None:
    from stages.core.errors import InputError
    from stages.io.calibration import read_reliability
    from stages.pipelines.calibrate import reliability_file

    maps, cal = fitted
    rel = tmp_path / "rel.h5"
    reliability_file([maps], rel, calibration_file=cal, split="all", max_frames=6)
    with edited(rel) as f:
        f.attrs["summary"] = "[1, 2]"  # JSON, but a list
    with pytest.raises(InputError, match="not a JSON object"):
        read_reliability(rel)
    bad = tmp_path / "maps.h5"
    shutil.copy(maps, bad)
    with edited(bad) as f:
        f.attrs["fps"] = "abc"
    res = CliRunner().invoke(app, ["plan", "--map", str(bad), "--mode", "risk", "--out", str(tmp_path / "x.plan.h5")],
                             env={"COLUMNS": "200"})  # fmt: skip
    assert res.exit_code == 2 and "fps attribute" in res.output and "Traceback" not in res.output, res.output


def test_show_refuses_a_folder_or_a_non_picture_as_its_output(fill_maps, tmp_path: Path) -> None:
    frames, _ = fill_maps
    for target in (tmp_path, tmp_path / "x.txt"):
        res = CliRunner().invoke(app, ["show", str(frames), "--index", "0", "-o", str(target)], env={"COLUMNS": "200"})
        assert res.exit_code == 2 and ".png" in res.output and "Traceback" not in res.output, res.output
