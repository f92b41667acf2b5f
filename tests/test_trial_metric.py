"""One registry of figures: a trial metric declared once (one ``Metric``, registered in the test
alone) reaches ``occplan score``'s tables, ``occplan drive``'s figures and ``occplan sim-report``'s
closed-loop table, each with its own resampling unit."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from occplan_cli.app import app
from stages.metrics import registry
from tests.handmade_frames import side_street_frames


def _failed_twice(r: registry.RowFrames) -> np.ndarray:
    """The trial: twice the failed share (a figure no other metric equals)."""
    return 200.0 * (~np.asarray(r.ok, bool))


TRIAL = registry.Metric("trial_pct", "Trial figure", "%", "Trial %", "min", _failed_twice, "mean", ("table1",),
                        "twice the failed plans (a test's metric)", evaluations=("drive", "sim"))  # fmt: skip


@pytest.fixture
def trial(monkeypatch: pytest.MonkeyPatch) -> registry.Metric:
    monkeypatch.setattr(registry, "METRICS", (*registry.METRICS, TRIAL))  # the one declaration
    monkeypatch.setitem(registry.BY_KEY, TRIAL.key, TRIAL)
    return TRIAL


def test_a_trial_metric_reaches_the_tables(trial, tiny_frames: Path, tmp_path: Path) -> None:
    from stages.pipelines.plan import plan_file

    plans = tmp_path / "frames.plan.h5"
    plan_file(tiny_frames, plans)
    res = CliRunner().invoke(app, ["score", "--plans", str(plans), "--out", str(tmp_path / "res"), "--split", "all"])
    assert res.exit_code == 0, res.output
    rows = json.loads((tmp_path / "res" / "table1.json").read_text())["rows"]
    for row in ("OL", "GT"):
        assert rows[row]["trial_pct"]["all"]["value"] == pytest.approx(2 * rows[row]["failed_pct"]["all"]["value"])
    assert "Trial figure (%)" in (tmp_path / "res" / "table1.md").read_text()


def test_a_trial_metric_reaches_the_log_replay(trial, tmp_path: Path) -> None:
    from stages.pipelines.drive import drive_file
    from stages.planning.online import DriveConfig

    frames = side_street_frames(tmp_path / "frames.h5")
    s = drive_file(frames, tmp_path / "ol.h5", DriveConfig(layer="lidar"), row="OL", split="test")
    assert s.summary.shares["trial_pct"].value == pytest.approx(2 * s.summary.failed_pct)
    doc = json.loads((tmp_path / "ol.json").read_text())
    assert doc["summary"]["trial_pct"]["value"] == pytest.approx(2 * s.summary.failed_pct)


def test_a_trial_metric_reaches_the_closed_loop_report(trial, tmp_path: Path) -> None:
    from stages.io.sim import write_sim
    from stages.pipelines.sim import closed_loop_report
    from stages.sim.loop import EpisodeResult
    from stages.sim.metrics import sim_record
    from tests.conftest import TINY_GEOM

    def episode(seed: int, statuses: list[str]) -> EpisodeResult:
        n = len(statuses)
        trail = np.c_[np.arange(n + 1) * 0.1, np.arange(n + 1) * 0.5, np.zeros((n + 1, 2)), np.full(n + 1, 5.0)]
        ok = np.array([s == "ok" for s in statuses])
        return EpisodeResult(seed, "reached", n * 0.1, n * 0.5, 0.0, 1.0, n * 0.5, 0, trail, np.ones((n, 7)),
                             statuses, np.zeros(n, bool), ok, [("left", 12.0, True, 0)], [],
                             np.where(ok, 0.1, np.nan), np.where(ok, np.inf, np.nan))  # fmt: skip

    files = []
    for row, fails in (("OL", 1), ("Other", 3)):
        out = tmp_path / f"{row}.h5"
        eps = [episode(k, ["no_path"] * fails + ["ok"] * (10 - fails)) for k in range(3)]
        write_sim(out, *sim_record(eps), params={}, inputs=[], geometry=TINY_GEOM, summary_json="{}", row=row,
                  force=False)  # fmt: skip
        files.append(out)
    md, data = closed_loop_report(files)
    assert "plans: trial figure (%)" in md
    text = json.dumps(data)
    assert "plans_trial_pct" in text and "plans_failed_pct" in text
    # The steps' failed share is 10 % and 30 %; the trial, twice that, paired on the episodes.
    assert "20.0" in md and "60.0" in md
