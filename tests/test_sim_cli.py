"""``occplan sim`` and ``occplan sim-report`` through the real CLI: a GT-oracle and an OL episode
in the held-out sequence's town, their table, and bad input (one line, exit code 2)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from occplan_cli.app import app

runner = CliRunner()


def _ok(args: list[str]) -> str:
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output + repr(res.exception)
    return res.output


def _refused(args: list[str], *needles: str) -> None:
    res = runner.invoke(app, args)
    assert res.exit_code == 2, res.output
    text = res.output.strip()
    assert "Traceback" not in text and all(n in text for n in needles), text


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("sim")
    common = ["--town", "9", "--episodes", "1", "--route-m", "100"]
    _ok(["sim", *common, "--layer", "gt", "--out", str(d / "gt.h5"), "--video", str(d / "gt.gif")])
    _ok(["sim", *common, "--out", str(d / "ol.h5")])
    return d


def test_sim_drives_an_episode_and_writes_its_figures(runs: Path) -> None:
    for row in ("gt", "ol"):
        data = json.loads((runs / f"{row}.json").read_text())
        assert data["episodes"] == 1 and sum(data["outcomes"].values()) == 1
        assert 0.0 <= data["figures"]["route_completion_pct"]["value"] <= 100.0
        assert "total" in data["latency_ms"]
        assert (runs / f"{row}.md").read_text().startswith("# Closed loop")
    assert (runs / "gt.gif").stat().st_size > 10_000


def test_sim_workers_drive_the_same_episodes_as_one_process(runs: Path) -> None:
    """Two processes (this one drives the first episode, a single-threaded worker the second)
    give the episodes one process gives: each driven alone, as a shard of the run."""
    import h5py
    import numpy as np

    common = ["sim", "--town", "9", "--route-m", "100", "--first-seed", "1002", "--episodes", "2"]
    _ok([*common, "--workers", "2", "--out", str(runs / "w2.h5")])
    for k in (1, 2):
        _ok([*common, "--shard", f"{k}/2", "--out", str(runs / f"shard{k}.h5")])
    with h5py.File(runs / "w2.h5") as both, h5py.File(runs / "shard1.h5") as first, \
            h5py.File(runs / "shard2.h5") as second:  # fmt: skip
        assert list(both["episode"][()]) == [1002, 1003]
        assert list(first["episode"][()]) == [1002] and list(second["episode"][()]) == [1003]
        for k, alone in enumerate((first, second)):
            assert both["outcome"][k] == alone["outcome"][0]
            lo, hi = both["trail/offsets"][k : k + 2]
            np.testing.assert_array_equal(both["trail/values"][lo:hi], alone["trail/values"][()])


def test_two_shards_merged_equal_one_run_episode_for_episode(runs: Path) -> None:
    """``sim-report`` merges the shards of the test above (seeds 1002 and 1003, in either order)
    into the row that ``w2.h5`` (both episodes in one run) is, figure for figure."""
    merged = runs / "merged.md"
    _ok(["sim-report", str(runs / "shard2.h5"), str(runs / "shard1.h5"), "--out", str(merged)])
    one = runs / "one.md"
    _ok(["sim-report", str(runs / "w2.h5"), "--out", str(one)])
    a = json.loads(merged.with_suffix(".json").read_text())["rows"]["OL"]
    b = json.loads(one.with_suffix(".json").read_text())["rows"]["OL"]
    assert a["episodes"] == b["episodes"] == 2
    assert a["figures"] == b["figures"] and a["outcomes"] == b["outcomes"]
    # The same shard twice is a second run of the row, not a shard of it.
    _refused(["sim-report", str(runs / "shard1.h5"), str(runs / "shard1.h5"), "--out", str(runs / "x.md")],
             "shard1.h5", "second run")  # fmt: skip
    _refused(["sim", "--town", "9", "--shard", "3/2", "--out", str(runs / "bad.h5")], "--shard")


def test_the_references_drive_in_the_loop_and_are_named(runs: Path) -> None:
    """Straight ahead, map-blind and the timid GT car each drive an episode (none freezes at the
    start) under its own row name."""
    common = ["sim", "--town", "9", "--route-m", "100", "--episodes", "1"]
    _ok([*common, "--reference", "straight", "--out", str(runs / "straight.h5")])
    _ok([*common, "--reference", "map-blind", "--out", str(runs / "blind.h5")])
    _ok([*common, "--layer", "gt", "--cruise-m-s", "2.5", "--out", str(runs / "timid.h5")])
    for name, row in (("straight", "Straight ahead"), ("blind", "Map-blind"), ("timid", "GT at 2.5 m/s")):
        data = json.loads((runs / f"{name}.json").read_text())
        assert data["row"] == row
        trail_m = data["figures"]["route_completion_pct"]["value"]
        assert trail_m > 0.0, name  # it moved along the route
    import h5py

    # The timid car loses progress against the expert (the route follower at 8 m/s): its mean
    # route progress over the episode's time is well under the expert's, the GT car's is not.
    ratio = {}
    for name in ("timid", "gt"):
        with h5py.File(runs / f"{name}.h5") as f:
            ratio[name] = float(f["progress_m"][0] / f["expert_progress_m"][0])
    assert ratio["timid"] < 0.75 < 0.85 < ratio["gt"], ratio
    _refused([*common, "--reference", "sideways", "--out", str(runs / "x.h5")], "--reference")


def test_sim_report_compares_rows_on_the_same_episodes(runs: Path) -> None:
    out = runs / "closed_loop.md"
    text = _ok(["sim-report", str(runs / "ol.h5"), str(runs / "gt.h5"), "--out", str(out)])
    assert "Paired differences, row minus OL" in text
    data = json.loads(out.with_suffix(".json").read_text())
    assert set(data["rows"]) == {"OL", "GT"} and "GT" in data["paired"]
    assert data["paired"]["GT"]["route_completion_pct"]["n"] == 1
    assert "Infractions per km by kind" in text and "nuPlan-style score" in text
    assert data["infractions_per_km"]["OL"]["km"] > 0.0


def test_sim_refuses_bad_input_in_one_line(runs: Path, tmp_path: Path) -> None:
    _refused(["sim", "--town", "9", "--layer", "pred", "--out", str(tmp_path / "x.h5")], "--layer pred needs")
    _refused(["sim", "--town", "9", "--out", str(runs / "ol.h5")], "ol.h5", "--force")
    junk = tmp_path / "model.h5"
    junk.write_bytes(b"not a model")
    _refused(["sim", "--town", "9", "--model", str(junk), "--out", str(tmp_path / "x.h5")], "model.h5")
    _refused(["sim", "--town", "9", "--route-m", "60", "--episodes", "30", "--out", str(tmp_path / "x.h5")],
             "try a longer --route-m")  # fmt: skip
    assert not (tmp_path / "x.h5").exists()
    _refused(["sim-report", str(runs / "gt.h5"), "--out", str(tmp_path / "r.md")], "no row 'OL'")
    _refused(["sim-report", str(junk), "--out", str(tmp_path / "r.md")], "model.h5")


def test_reproduce_closed_loop_needs_the_tables_models(tmp_path: Path) -> None:
    _refused(["reproduce", "--closed-loop", "--data", str(tmp_path / "data"), "--models", str(tmp_path / "models"),
              "--results", str(tmp_path / "results")], "ours.h5", "make reproduce-table1")  # fmt: skip
    assert not (tmp_path / "results").exists()


def test_reproduce_closed_loop_drives_every_row_once_the_targets_first() -> None:
    from stages.experiment.closed_loop import ROWS, RUN_ORDER, TOWNS
    from stages.pipelines.sim import FIRST_SCORED_SEED, episode_seeds

    assert sorted(RUN_ORDER) == sorted(r.key for r in ROWS)
    # OL is the baseline of every paired target, the risk-aware row the one they compare with it.
    assert RUN_ORDER[:2] == ("ol", "ours_risk")
    assert [r.key for r in ROWS if r.core] == ["ol", "ol_risk", "gt", "ours", "ours_risk"]
    # The scored episodes are fresh: never the seeds the rules were tuned on (0-39), on the
    # held-out town and on one no model trains on.
    assert FIRST_SCORED_SEED == 1000 and min(episode_seeds(40)) == 1000
    assert TOWNS == (9, 11)


def test_the_closed_loop_page_states_each_target_with_its_figure() -> None:
    from stages.experiment.closed_loop import ROWS, _page
    from stages.pipelines.sim import MARGINS

    def fig(v: float, lo: float | None = None, hi: float | None = None) -> dict:
        return {"value": v, "low": v if lo is None else lo, "high": v if hi is None else hi,
                "one_sided_upper_95": v if hi is None else hi}  # fmt: skip

    gt = {"figures": {"route_completion_pct": fig(100.0), "comfortable_pct": fig(97.5), "straight_speed_m_s": fig(7.6)},
          "outcomes": {"collision": 0, "off_road": 0}}  # fmt: skip
    risk = {"latency_ms": {"total": {"median": 158.0}}, "figures": {"nuplan_score": fig(80.0)}}
    paired = {"Ours (risk-aware)": {"nuplan_score": fig(12.0, 4.0, 20.0), "collisions_per_km": fig(0.0, 0.0, 0.4),
                                    "noncompliant_pct": fig(-0.2, -0.5, 0.1), "safe_commitment_m": fig(9.0, 5.0, 13.0)},
              "Straight ahead": {"nuplan_score": fig(-50.0, -60.0, 3.0)}}  # fmt: skip
    data = {"rows": {"GT": gt, "Ours (risk-aware)": risk}, "paired": paired}
    times = {"sim ol town 9": 600.0, "sim ours_risk town 9": 1500.0, "sim straight town 9": 300.0}
    page = _page([(9, "TABLE", data)], "abc", 40, "", MARGINS, times, list(ROWS))
    assert "| GT oracle: comfortable in >= 95 % of episodes | 97.5 % | yes |" in page
    assert "| GT oracle: median speed on straight road >= 90 % of the 8 m/s cruise | 7.60 m/s | yes |" in page
    assert "nuPlan-style score higher (interval above 0) | +12.0 [+4.0, +20.0] | yes |" in page
    assert "safe commitment per turn >= 8 m earlier (paired by turn) | +9.0 [+5.0, +13.0] m | yes |" in page
    # A reference whose interval reaches above 0 has not lost.
    assert (
        "| Straight ahead loses to OL on the nuPlan-style score (interval below 0) | -50.0 [-60.0, +3.0] | **no** |"
        in page
    )
    assert "the five core rows on town 9: 35.0 min" in page and "every row on every town: 40.0 min" in page
    assert "158 ms median | see the bench" in page  # two processes' step is not the bench's


def test_sim_report_never_writes_over_its_runs_and_replaces_only_with_force(runs: Path, tmp_path: Path) -> None:
    before = (runs / "ol.h5").read_bytes()
    _refused(["sim-report", str(runs / "ol.h5"), str(runs / "gt.h5"), "--out", str(runs / "ol.h5")],
             "ol.h5", "an input")  # fmt: skip
    assert (runs / "ol.h5").read_bytes() == before  # the run is still a run, not Markdown
    out = tmp_path / "report.md"
    _ok(["sim-report", str(runs / "ol.h5"), str(runs / "gt.h5"), "--out", str(out)])
    _refused(["sim-report", str(runs / "ol.h5"), str(runs / "gt.h5"), "--out", str(out)], "report.md", "--force")
    _ok(["sim-report", str(runs / "ol.h5"), str(runs / "gt.h5"), "--out", str(out), "--force"])


@pytest.mark.parametrize(
    ("dataset", "value", "words"),
    [
        ("route_completion", 7.0, "route_completion"),
        ("driving_score", -3.0, "driving_score"),
        ("time_s", float("nan"), "time_s"),
        ("collision_label", 200, "collision_label"),
        ("nuplan_score", 1.5, "nuplan_score"),
        ("comfortable", 2, "comfortable"),
        ("max_offroad_m", float("nan"), "max_offroad_m"),
    ],  # fmt: skip
)
def test_sim_report_refuses_values_that_are_not_an_episode(runs: Path, tmp_path: Path, dataset: str, value: object,
                                                           words: str) -> None:  # fmt: skip
    import shutil

    from tests.sealing import edited

    bad = tmp_path / "ol.h5"
    shutil.copy(runs / "ol.h5", bad)
    with edited(bad) as f:
        data = f[dataset][...]
        data[0] = value
        f[dataset][...] = data
    _refused(["sim-report", str(bad), str(runs / "gt.h5"), "--out", str(tmp_path / "r.md")], "ol.h5", words)


def test_an_episode_seed_twice_is_refused() -> None:
    import numpy as np

    from stages.core.errors import InputError
    from stages.io.sim import check_sim_values

    cols = {"outcome": np.zeros(2, np.uint8), "episode": np.array([3, 3]), "route_completion": np.ones(2),
            "driving_score": np.ones(2), "route_length_m": np.ones(2), "time_s": np.ones(2),
            "distance_m": np.ones(2), "noncompliant_m": np.zeros(2), "collision_label": np.zeros(2, np.uint8),
            "nuplan_score": np.ones(2), "comfortable": np.ones(2, np.uint8), "max_offroad_m": np.zeros(2),
            "offroad_events": np.zeros(2, np.int32), "progress_m": np.ones(2), "expert_progress_m": np.ones(2)}  # fmt: skip
    ragged = {"turns": [np.zeros((0, 4))] * 2, "step_status": [np.zeros(1, np.uint8)] * 2}
    with pytest.raises(InputError, match="episode seed twice"):
        check_sim_values(Path("x.h5"), cols, ragged)
    check_sim_values(Path("x.h5"), {**cols, "episode": np.array([3, 4])}, ragged)  # distinct seeds: fine


def test_episode_8_still_reaches_with_the_instruction_given_as_soon_as_the_junction_can_be_seen(
    tmp_path: Path,
) -> None:
    """Episode 8 of town 9: the car starts at a T-junction heading into the side street, told to
    turn right 48 m on. Aimed at that early with any waypoint allowed, the local goal was the
    end of the cross street behind it and it never moved; the navigator now keeps the local goal
    ahead (docs/sim.md, navigation)."""
    from stages.pipelines.sim import sim_config, sim_file
    from stages.planning.online import DriveConfig
    from stages.sim.episode import make_episode
    from stages.sim.navigation import SEE_M
    from stages.sim.sensor import SimSensor
    from stages.synth.generate import sequence_spec

    episode = make_episode(SimSensor.of(sequence_spec(9)).town, 8, length_m=150.0)
    first = episode.instructions[0]
    start = np.array(episode.start[:2])
    assert 36.2 < float(np.hypot(*(np.array(first.junction_xy) - start))) <= SEE_M  # aimed at from the start now
    # The GT oracle (the row the bug stopped): it drives off and reaches. (OL sticks here under the
    # old rule and the new alike: its scan gives no path past the first junction.)
    cfg = DriveConfig(layer="gt")
    run = sim_file(tmp_path / "gt.h5", town=9, cfg=cfg, episodes=1, first_seed=8, sim=sim_config(cfg, None),
                   force=True)  # fmt: skip
    r = run.results[0]
    assert r.outcome == "reached" and r.distance_m > 100.0, (r.outcome, r.distance_m)
