"""The default synthetic town looks like KITTI-360 to a model: its class fractions stay within
the bands docs/data.md derives from real KITTI-360 (stages/render/stats.py)."""

from dataclasses import replace

import pytest
from typer.testing import CliRunner

from occplan_cli.app import app
from stages.core.geometry import BevGeometry
from stages.pipelines.render import frames_statistics, render_sequence
from stages.render.stats import BANDS, KITTI360_SEQ0, statistics_rows
from stages.synth.generate import default_spec, generate_sequence


@pytest.fixture(scope="module")
def default_town_frames(tmp_path_factory: pytest.TempPathFactory):
    root = tmp_path_factory.mktemp("town") / "KITTI-360"
    generate_sequence(root, 0, replace(default_spec(0), n_frames=240))  # the real default, 240 m of it
    out = root.parent / "frames.h5"
    render_sequence(root, 0, out, geom=BevGeometry(), workers=2, source="synthetic")
    return out


def outside_bands(fractions: dict[str, dict[str, float]]) -> list[str]:
    """The table's lines outside their band, as `occplan stats` marks them red."""
    return [f"{r.layer} {r.group}: {r.fraction:.3f}" for r in statistics_rows(fractions) if r.outside_band]


def test_default_town_is_within_the_bands(default_town_frames):
    fractions, n = frames_statistics(default_town_frames)
    assert n > 200
    assert outside_bands(fractions) == [], fractions
    # And closer to real KITTI-360 than the old lawn town on what the issue named: parked cars,
    # facades seen as bands, little terrain (old town: GT car 0.005, building 0.03, terrain 0.30).
    assert fractions["gt"]["car"] > 0.015 and fractions["gt"]["building"] > 0.05 and fractions["gt"]["terrain"] < 0.03


def test_a_town_outside_a_band_is_named(default_town_frames):
    """The band check can fail: a town without parked cars, or a scan that sees almost nothing."""
    fractions, _ = frames_statistics(default_town_frames)
    no_cars = {layer: dict(v) for layer, v in fractions.items()}
    no_cars["gt"]["car"] = 0.0
    assert [line.split(":")[0] for line in outside_bands(no_cars)] == ["gt car"]
    _, hi = BANDS[("lidar", "unknown")]
    blind = {layer: dict(v) for layer, v in fractions.items()}
    blind["lidar"]["unknown"] = hi + 0.01
    assert [line.split(":")[0] for line in outside_bands(blind)] == ["lidar unknown"]
    assert KITTI360_SEQ0[("gt", "car")] > 0  # the reference the band was cut around


def test_stats_command_prints_the_table_and_writes_json(default_town_frames, tmp_path):
    out = tmp_path / "s.json"
    res = CliRunner().invoke(app, ["stats", str(default_town_frames), "--every", "4", "--json", str(out)],
                             env={"COLUMNS": "200"})  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "KITTI-360 seq 0" in res.output and "building" in res.output and out.exists()
    res = CliRunner().invoke(app, ["stats", str(tmp_path / "missing.h5")], env={"COLUMNS": "200"})
    assert res.exit_code == 2 and "no such file" in res.output
