"""One planner for every caller: a trial mode of one class plus one line (its registration) is
planned by ``plan``, driven by ``drive`` and ``sim``, and scored; and no code outside the mode
registry compares a planner-mode name as a string."""

from __future__ import annotations

import json
import re
from dataclasses import replace
from pathlib import Path

import pytest
from typer.testing import CliRunner

from occplan_cli.app import app
from stages.planning.frame import FrameSkeleton, plan_problem
from stages.planning.modes import MODES, Frame, ModeSpec, PlannerMode, Prepared, register, unregister
from tests.handmade_frames import side_street_frames

ROOT = Path(__file__).resolve().parent.parent


class WideMode(PlannerMode):
    """The trial: the argmax mode with half a metre more clearance (a cautious planner)."""

    spec = ModeSpec("wide", label="wide")
    calls = 0

    def prepare(self, planner, fs: FrameSkeleton, frame: Frame, *, keep_off, with_arms: bool) -> Prepared:
        WideMode.calls += 1
        cfg = replace(planner.cfg, car_width_m=planner.cfg.car_width_m + 1.0)
        return Prepared(fs, plan_problem(fs.drivable, fs.graph, frame.goal_px, planner.geom, cfg, keep_off=keep_off),
                        cfg)  # fmt: skip


@pytest.fixture
def wide():
    register(WideMode)  # the one line
    WideMode.calls = 0
    yield WideMode
    unregister("wide")


def test_a_trial_mode_is_planned_and_scored_like_any_mode(wide, tiny_frames: Path, tmp_path: Path) -> None:
    from stages.pipelines.fill import fill_file
    from stages.pipelines.plan import plan_file

    maps = tmp_path / "fill.h5"
    fill_file(tiny_frames, maps, method="nearest", split="all")
    plans = tmp_path / "fill_wide.plan.h5"
    s = plan_file(maps, plans, mode="wide")
    assert wide.calls == s.frames > 0
    argmax, own = tmp_path / "fill.plan.h5", tmp_path / "frames.plan.h5"
    plan_file(maps, argmax)
    plan_file(tiny_frames, own)  # OL and GT, the reference every row is scored against
    res = CliRunner().invoke(app, ["score", "--plans", str(own), str(argmax), str(plans), "--out",
                                   str(tmp_path / "res"), "--split", "all"])  # fmt: skip
    assert res.exit_code == 0, res.output
    rows = json.loads((tmp_path / "res" / "table1.json").read_text())["rows"]
    assert "Nearest fill" in rows and "Nearest fill, wide" in rows  # the mode's label names its row
    cell = rows["Nearest fill, wide"]["failed_pct"]["all"]
    assert cell["n"] == s.frames and 0.0 <= cell["value"] <= 100.0


def test_a_trial_mode_is_driven_in_the_log_replay_and_the_closed_loop(wide, tmp_path: Path) -> None:
    from stages.pipelines.drive import drive_file
    from stages.pipelines.sim import sim_file
    from stages.planning.online import DriveConfig

    frames = side_street_frames(tmp_path / "frames.h5")
    d = drive_file(frames, tmp_path / "drive.h5", DriveConfig(layer="lidar", mode="wide"), row="OL wide")
    assert wide.calls == d.frames > 0 and d.summary.frames == d.frames
    before = wide.calls
    run = sim_file(tmp_path / "sim.h5", town=9, cfg=DriveConfig(layer="lidar", mode="wide"), episodes=1,
                   route_length_m=100.0)  # fmt: skip
    steps = sum(len(r.step_status) for r in run.results)
    assert steps > 0 and wide.calls - before == steps  # every step of the loop planned in the trial mode
    assert 0.0 <= run.summary.as_json()["figures"]["driving_score"]["value"] <= 100.0


def test_an_unknown_mode_is_refused_by_name() -> None:
    from stages.core.geometry import BevGeometry
    from stages.planning.hybrid_astar import PlannerConfig
    from stages.planning.planner import FramePlanner

    with pytest.raises(ValueError, match="unknown planner mode 'nope'.*argmax"):
        FramePlanner(BevGeometry(), PlannerConfig(), mode="nope")
    assert "nope" not in MODES


#: A planner-mode name compared as a string: ``mode == "risk"``, ``"argmax" != m.mode``, ``mode in ("risk", ...)``.
MODE_COMPARISON = re.compile(
    r"""mode\s*(==|!=)\s*["']|["'][a-z_-]+["']\s*(==|!=)\s*\w*\.?mode\b|mode\s+(not\s+)?in\s*[(\[{]\s*["']"""
)


def test_no_code_outside_the_mode_registry_compares_a_mode_name() -> None:
    assert MODE_COMPARISON.search('if cfg.mode == "risk":') and MODE_COMPARISON.search("x = 'argmax' != d.mode")
    assert MODE_COMPARISON.search('if mode in ("risk", "argmax"):') and not MODE_COMPARISON.search("if mode == g:")
    found = []
    for top in ("stages", "occplan_cli"):
        for path in sorted((ROOT / top).rglob("*.py")):
            if "stages/planning/modes" in path.as_posix():
                continue
            for k, line in enumerate(path.read_text().splitlines(), 1):
                # the GAN's generator / discriminator pass ("g", "d") is a mode of another kind
                if MODE_COMPARISON.search(line) and not re.search(r"""mode\s*==\s*["'][gd]["']""", line):
                    found.append(f"{path.relative_to(ROOT)}:{k}: {line.strip()}")
    assert found == [], "compare the mode's spec (stages.planning.modes.mode_spec), not its name:\n" + "\n".join(found)
