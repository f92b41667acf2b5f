"""Frames, maps, skeleton and score files: their values are checked where they are read.

Class ids must be of the label table, road probabilities finite in [0, 1], goals inside the
image, frame ids unique and increasing, skeleton masks 0/1 with finite waypoints inside the
image, and a skeleton must be of the frames it is used with. Each damaged file is re-sealed
with the project's own seal, so only the value check can catch it; each is refused by a real
command in one line naming the file and the dataset, exit code 2.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from occplan_cli.app import app
from stages.core.errors import InputError
from tests.sealing import edited

runner = CliRunner()


def _change(name: str, how: Callable[[np.ndarray], np.ndarray]) -> Callable[[h5py.File], None]:
    def edit(f: h5py.File) -> None:
        data = f[name][...]
        f[name][...] = how(data)

    return edit


def _at_first(value: float, index: tuple = (0, 0, 0)) -> Callable[[np.ndarray], np.ndarray]:
    def how(a: np.ndarray) -> np.ndarray:
        a[index] = value
        return a

    return how


def _refused(args: list[object], damaged: Path, *words: str) -> None:
    res = runner.invoke(app, [str(a) for a in args], env={"COLUMNS": "250"})
    lines = [line for line in res.output.splitlines() if line.strip()]
    text = " ".join(res.output.split())
    assert res.exit_code == 2 and len(lines) == 1 and str(damaged.name) in text, res.output
    assert "Traceback" not in res.output, res.output
    for w in words:
        assert w in text, (w, text)


FRAMES_CASES = {
    "a lidar class id of 255": (_change("lidar", _at_first(255)), "'/lidar' holds the class id 255"),
    "a GT class id of 200": (_change("gt", _at_first(200)), "'/gt' holds the class id 200"),
    "a goal off the image": (_change("goal_px", _at_first(1e6, (0, 0))), "'goal_px' holds 1000000.0"),
    "a NaN goal": (_change("goal_px", _at_first(np.nan, (1, 1))), "'goal_px' holds nan"),
    "a frame id twice": (_change("frame", lambda a: np.r_[a[:1], a[:-1]]), "twice or out of order"),
    "frame ids reversed": (_change("frame", lambda a: a[::-1].copy()), "twice or out of order"),
}


@pytest.mark.parametrize("case", sorted(FRAMES_CASES))
def test_a_frames_file_with_values_that_are_not_frames_is_refused(case, tiny_frames, tmp_path):
    edit, words = FRAMES_CASES[case]
    frames = tmp_path / "frames.h5"
    shutil.copy(tiny_frames, frames)
    with edited(frames) as f:
        edit(f)
    _refused(["plan", "--map", frames, "--out", tmp_path / "p.h5"], frames, words)
    assert not (tmp_path / "p.h5").exists()


@pytest.mark.parametrize(
    ("value", "words"),
    [(np.nan, "holds nan"), (np.inf, "holds inf"), (7.0, "holds 7.0"), (-3.0, "holds -3.0")],
)
def test_road_probabilities_outside_0_1_are_refused_by_reliability(value, words, fill_maps, tmp_path):
    frames, maps = fill_maps
    damaged = tmp_path / "maps.h5"
    shutil.copy(maps, damaged)
    with edited(damaged) as f:
        f.attrs["frames_file"] = str(frames)
        _change("road_prob", _at_first(value))(f)
    _refused(["reliability", "--maps", damaged, "--out", tmp_path / "r.h5", "--split", "all"], damaged,
             "'/road_prob'", words, "not a probability in [0, 1]")  # fmt: skip
    assert not (tmp_path / "r.h5").exists()


def test_a_predicted_class_id_outside_the_label_table_is_refused_by_plan(fill_maps, tmp_path):
    frames, maps = fill_maps
    damaged = tmp_path / "maps.h5"
    shutil.copy(maps, damaged)
    with edited(damaged) as f:
        f.attrs["frames_file"] = str(frames)
        _change("pred", _at_first(250))(f)
    _refused(["plan", "--map", damaged, "--out", tmp_path / "p.h5"], damaged, "'/pred' holds the class id 250")


@pytest.fixture(scope="module")
def skeleton(tiny_frames: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    from stages.pipelines.plan import skeletonize_file

    d = tmp_path_factory.mktemp("skeleton_values")
    frames = d / "frames.h5"
    shutil.copy(tiny_frames, frames)
    skeletonize_file(frames, d / "frames.skeleton.h5")
    return frames, d / "frames.skeleton.h5"


SKELETON_CASES = {
    "frame ids shifted by one": (_change("frame", lambda a: a + 1), "does not have"),
    "a NaN waypoint": (_change("gt/waypoints/values", _at_first(np.nan, (0, 0))), "'gt/waypoints/values' holds nan"),
    "a drivable mask of 3": (_change("gt/drivable", _at_first(3)), "holds 3, not 0 or 1"),
    "a goal another frame's": (_change("goal_px", lambda a: a[::-1].copy()), "disagrees with frames.h5 on the goal_px"),
}


@pytest.mark.parametrize("case", sorted(SKELETON_CASES))
def test_a_skeleton_not_of_these_frames_or_not_a_skeleton_is_refused_by_plan(case, skeleton, tmp_path):
    frames, made = skeleton
    edit, words = SKELETON_CASES[case]
    damaged = tmp_path / "frames.skeleton.h5"
    shutil.copy(made, damaged)
    with edited(damaged) as f:
        edit(f)
    _refused(["plan", "--map", frames, "--skeleton", damaged, "--out", tmp_path / "p.h5"], damaged, words)


def test_the_skeleton_made_from_the_frames_is_taken(skeleton, tmp_path):
    frames, made = skeleton
    res = runner.invoke(app, ["plan", "--map", str(frames), "--skeleton", str(made), "--out", str(tmp_path / "p.h5")])
    assert res.exit_code == 0, res.output


def test_a_score_file_declares_its_per_row_values(tiny_frames, tmp_path):
    """score.h5's rows/ROW/ datasets are in the schema: ok and present 0/1, every metric finite or NaN."""
    from stages.io.artifacts import open_checked
    from stages.pipelines.plan import plan_file
    from stages.pipelines.score import score_plans

    plans = tmp_path / "p.h5"
    plan_file(tiny_frames, plans)
    score_plans([plans], tmp_path / "res", split="all", figures_on=False)
    path = tmp_path / "res" / "score.h5"
    with open_checked(path, "occplan.scores") as f:
        assert "rows/OL/ok" in f and "rows/OL/frechet_px" in f
    for name, value, words in (("rows/OL/ok", 7, "'rows/OL/ok' holds 7"),
                               ("rows/OL/frechet_px", np.inf, "'rows/OL/frechet_px' holds inf")):  # fmt: skip
        damaged = tmp_path / f"{name.replace('/', '_')}.h5"
        shutil.copy(path, damaged)
        with edited(damaged) as f:
            _change(name, _at_first(value, (0,)))(f)
        with pytest.raises(InputError, match=words), open_checked(damaged, "occplan.scores"):
            pass
