"""occplan drive on hand-made sequences with known answers: commitment distance, stability,
safety and latency; plan reuse; the risk-aware planner; the CLI and its video."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from occplan_cli.app import app
from stages.core import labels as L
from stages.drive.metrics import DriveFrames, commitment_distance, paired_difference, summarise, takes_safely
from stages.metrics.safety import FrameSafety
from stages.pipelines.drive import drive_differences_table, drive_file, read_drive_frames, summarise_drive_files
from stages.planning.arms import Arms
from stages.planning.hybrid_astar import PlannerConfig, hybrid_astar
from stages.planning.online import DriveConfig
from tests.handmade_frames import SIDE_Y, VISIBLE_FROM, N, side_street_frames


@pytest.fixture(scope="module")
def side_street(tmp_path_factory: pytest.TempPathFactory):
    return side_street_frames(tmp_path_factory.mktemp("drive") / "frames.h5")


def test_commitment_distance_by_hand():
    s = np.arange(10.0)
    assert commitment_distance(s, np.array([0, 0, 1, 0, 1, 1, 1, 1, 1, 1], bool), 12.0) == 12.0 - 4.0
    assert commitment_distance(s, np.ones(10, bool), 12.0) == 12.0
    assert commitment_distance(s, np.array([1] * 9 + [0], bool), 12.0) == 0.0  # lost it at the end: never committed


def _records(commit_from: np.ndarray, unsafe: float, failed_every: int = 0, violation_m: float = np.inf,
             end_to_route_m: float = 0.5) -> DriveFrames:  # fmt: skip
    """Five turn events of 10 frames (1 m apart, entry 2 m after the window) and 20 straight
    frames; event k takes its turn from frame ``commit_from[k]`` of its window on. Every plan
    touches ``unsafe`` of its length, leaves GT's drivable area (0.6 m deep) ``violation_m``
    along it (inf: never) and ends ``end_to_route_m`` from the car's route."""
    n_ev, per = 5, 10
    turn = np.concatenate([np.repeat(np.arange(n_ev), per), np.full(20, -1)])
    s_m = np.arange(len(turn), dtype=float)
    window = np.tile(np.arange(per), n_ev)
    takes = np.concatenate([(window >= np.repeat(commit_from, per)).astype(np.int8), np.full(20, -1, np.int8)])
    ok = np.ones(len(turn), bool)
    if failed_every:
        ok[::failed_every] = False
    share = np.where(ok, unsafe, np.nan)
    on = lambda v: np.where(ok, v, np.nan)  # noqa: E731
    safety = FrameSafety(share, on(0.6 if np.isfinite(violation_m) else 0.0), on(violation_m), on(0.0),
                         on(1.0 if np.isfinite(violation_m) else np.nan))  # fmt: skip
    entries = {(0, k): float(s_m[turn == k][-1] + 2.0) for k in range(n_ev)}
    return DriveFrames(np.zeros(len(turn), int), turn, s_m, np.zeros(len(turn), int), ok, np.zeros(len(turn), bool),
                       takes, safety, on(end_to_route_m), np.full(len(turn), np.nan), {"total": np.ones(len(turn))},
                       entries)  # fmt: skip


def test_commitment_is_safe_commitment():
    safe = summarise(_records(np.array([8, 6, 9, 5, 7]), unsafe=0.0))
    assert safe.commitment_m is not None and safe.commitment_m.value > 0
    # The same turns, each plan off road 6 m ahead (what the car drives), or ending in no branch of the route.
    for bad in (_records(np.array([8, 6, 9, 5, 7]), 0.0, violation_m=6.0),
                _records(np.array([8, 6, 9, 5, 7]), 0.0, end_to_route_m=9.0)):  # fmt: skip
        s = summarise(bad)
        assert s.commitment_m is not None and s.commitment_m.value == 0.0 and s.committed_pct == 0.0
    late = summarise(_records(np.array([8, 6, 9, 5, 7]), 0.0, violation_m=14.0))  # beyond 10 m, 0.6 m deep: allowed
    assert late.commitment_m is not None and late.commitment_m.value == safe.commitment_m.value
    assert late.shares["compliant_pct"].value == 0.0 and safe.shares["compliant_pct"].value == 100.0


def test_paired_difference_of_drives_by_hand():
    base = _records(np.array([8, 6, 9, 5, 7]), unsafe=0.0)
    # Every event committed 3 m earlier, every plan touching something, every 10th frame failed.
    other = _records(np.array([5, 3, 6, 2, 4]), unsafe=0.25, failed_every=10)
    d = paired_difference(base, other)
    # Paired: the same events in every draw, so a constant +3 m has the interval [3, 3].
    assert d["commitment_m"].value == pytest.approx(3.0) and d["commitment_m"].n == 5
    assert d["commitment_m"].low == pytest.approx(3.0) and d["commitment_m"].high == pytest.approx(3.0)
    assert d["unsafe_plans_pct"].value == pytest.approx(100.0)
    assert d["unsafe_length_pct"].value == pytest.approx(25.0)
    assert d["failed_pct"].value == pytest.approx(10.0) and d["failed_pct"].low > 0
    # Swapping the drives negates the difference and mirrors its interval (the same draws).
    back = paired_difference(other, base)
    for k, e in d.items():
        assert back[k].value == pytest.approx(-e.value) and back[k].low == pytest.approx(-e.high), k
    table = drive_differences_table({"other - base": d, "base - other": back})
    assert "**+3.0 [+3.0, +3.0]**" in table and "**-3.0 [-3.0, -3.0]**" in table
    shorter = _records(np.array([8, 6, 9, 5, 7]), unsafe=0.0)
    shorter.route_s_m = shorter.route_s_m + 1.0
    with pytest.raises(ValueError, match="same frames"):
        paired_difference(base, shorter)


def test_drive_finds_the_known_commitment_distance(side_street, tmp_path):
    out = tmp_path / "ol.h5"
    s = drive_file(side_street, out, DriveConfig(layer="lidar", planner=PlannerConfig()), row="OL", split="test")
    d = read_drive_frames([out])
    window = d.turn_id == 0
    takes = d.takes[window]
    assert (takes[:VISIBLE_FROM] == 0).all() and (takes[VISIBLE_FROM:] == 1).all(), takes
    # Commitment is safe commitment: OL's closing rounds the corner's kerb, so the last frames'
    # plans clip it within their first 10 m and the event is not committed to from frame 16.
    safe = takes_safely(d)[window]
    assert not (safe & (takes != 1)).any() and safe[VISIBLE_FROM : VISIBLE_FROM + 8].all()
    entry = SIDE_Y - 8.0
    assert s.summary.commitment_m.value == pytest.approx(commitment_distance(d.route_s_m[window], safe, entry))
    gt = drive_file(side_street, tmp_path / "gt.h5", DriveConfig(layer="gt"), row="GT", split="test")
    # GT has the whole side street (y 36-44 m) inside its view from frame 13 (the view reaches 32 m ahead).
    assert gt.summary.commitment_m.value == pytest.approx((SIDE_Y - 8.0) - 13)
    assert gt.summary.shares["unsafe_plans_pct"].value == 0.0
    for stage in ("skeleton", "plan", "total"):
        lat = s.summary.latency_ms[stage]
        assert 0 < lat.median <= lat.p95 <= lat.max
    # The summaries beside the artifact say what the run measured: the JSON the same commitment,
    # the Markdown one table row for the drive.
    doc = json.loads(out.with_suffix(".json").read_text())
    assert doc["summary"]["commitment_m"]["value"] == pytest.approx(s.summary.commitment_m.value)
    assert doc["summary"]["frames"] == s.frames
    md_rows = [line for line in out.with_suffix(".md").read_text().splitlines() if line.startswith("| OL")]
    assert len(md_rows) == 1 and f"{s.summary.commitment_m.value:.1f}" in md_rows[0]


def test_the_future_route_reaches_the_goal_of_a_turn():
    """GT's path of a log replay runs until the route first leaves the view: in a turn the goal
    lies further along the route than the 60 m it was once cut at."""
    from stages.core.geometry import BevGeometry
    from stages.pipelines.drive import _future_route

    geom = BevGeometry()  # 256 px x 0.4 m: the view reaches 51.2 m each way
    # 30 m north, then a left turn and 70 m west; a pose every metre, heading with the road.
    xy = [(float(x), 0.0, 0.0) for x in range(31)] + [(30.0, float(y), math.pi / 2) for y in range(1, 71)]
    pose = np.zeros((len(xy), 4, 4))
    for i, (x, y, h) in enumerate(xy):
        pose[i] = [[math.cos(h), -math.sin(h), 0, x], [math.sin(h), math.cos(h), 0, y], [0, 0, 1, 0], [0, 0, 0, 1]]
    s_m = np.arange(len(xy), dtype=float)
    ids = np.arange(len(xy))
    route = _future_route({"route_s_m": s_m, "pose": pose}, ids, 0, geom)
    # It ends where the route leaves the image (51 m to the left), 81 m along the route.
    assert len(route) == 30 + 51
    far = geom.ego_to_px(np.array([30.0, 51.0]))
    assert np.hypot(*(route[-1] - far)) < 1.0 / geom.m_per_px
    assert np.all((route >= 0) & (route <= geom.size_px - 1))
    assert len(_future_route({"route_s_m": s_m, "pose": pose}, ids, len(xy) - 1, geom)) == 0


def test_consecutive_plans_on_a_static_road_are_stable_and_reused(side_street, tmp_path):
    warm = drive_file(side_street, tmp_path / "w.h5", DriveConfig(layer="gt"), row="GT", split="test")
    cold = drive_file(side_street, tmp_path / "c.h5", DriveConfig(layer="gt", warm_start=False), row="GT", split="test")
    # The car follows the route it drove, not the plan: a plan is kept only while the car is on it.
    assert warm.summary.reused_pct > 20 and cold.summary.reused_pct == 0
    # A kept plan moves along with the car (what differs is the car's offset from it, < 0.5 m + rounding).
    assert warm.summary.stability_median_m <= cold.summary.stability_median_m < 1.5


def test_a_plan_that_crosses_a_building_is_unsafe(side_street, tmp_path):
    def invent_shortcut(scan):
        out = scan.copy()
        cv2.line(out, (64, 64), (0, 20), int(L.ROAD), 16)  # a road through the corner building
        return out, np.where(out == L.ROAD, 1.0, 0.0).astype(np.float32)

    # The legacy mask lets a model's map paint road over what the scan saw: the yardstick must see it.
    s = drive_file(side_street, tmp_path / "bad.h5", DriveConfig(layer="pred", rule="legacy"),
                   predictor=invent_shortcut, row="Bad", last=3)  # fmt: skip
    assert s.summary.shares["unsafe_plans_pct"].value == 100.0 and s.summary.shares["unsafe_length_pct"].value > 5
    # The fixed mask keeps the building the scan saw an obstacle, whatever the model paints.
    kept = drive_file(side_street, tmp_path / "kept.h5", DriveConfig(layer="pred"), predictor=invent_shortcut,
                      row="Bad", last=3)  # fmt: skip
    assert kept.summary.shares["unsafe_plans_pct"].value == 0.0


def test_cost_map_keeps_the_plan_on_cheap_road():
    free = np.zeros((96, 96), bool)
    free[:, 20:76] = True
    cost = np.ones((96, 96))
    cost[:, 20:52] = 3.0  # doubtful prediction on the left half of a wide road
    start, goal = (48.0, 90.0, math.pi / 2), (48.0, 6.0)
    plain = hybrid_astar(free, start, goal, m_per_px=0.4)
    aware = hybrid_astar(free, start, goal, m_per_px=0.4, cost_map=cost)
    assert plain.success and aware.success
    cheap = lambda p: np.mean(p[:, 0] >= 51.5)  # noqa: E731 -- on pixel columns 52 and up (pixel 52 starts at 51.5)
    assert cheap(aware.path) > 0.6 > cheap(plain.path)  # it moves to the cheap half
    assert aware.cost > plain.cost  # the cost it reports is the weighted one


def test_a_mode_or_mask_rule_it_does_not_know_is_refused():
    with pytest.raises(ValueError, match="mode one of"):
        DriveConfig(layer="lidar", mode="prob")
    with pytest.raises(ValueError, match="rule one of"):
        DriveConfig(layer="lidar", rule="loose")


def test_the_risk_mode_drives_the_scan_as_argmax_does_where_its_risk_is_0_or_1(side_street, tmp_path):
    argmax = drive_file(side_street, tmp_path / "a.h5", DriveConfig(layer="lidar"), last=5)
    risk = drive_file(side_street, tmp_path / "r.h5", DriveConfig(layer="lidar", mode="risk"), last=5)
    assert risk.summary.failed_pct == argmax.summary.failed_pct  # the same poses are admissible
    assert risk.summary.shares["noncompliant_pct"].value <= argmax.summary.shares["noncompliant_pct"].value


def test_drive_cli_with_a_fill_writes_summary_and_video(side_street, tmp_path):
    out, video, still = tmp_path / "d.h5", tmp_path / "d.mp4", tmp_path / "d.png"
    res = CliRunner().invoke(app, ["drive", "--frames", str(side_street), "--fill", "nearest", "--mode", "risk",
                                   "--split", "test", "--out", str(out), "--video", str(video), "--still", str(still)],
                             env={"COLUMNS": "200"})  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "commitment distance" in res.output and "latency total" in res.output
    assert video.stat().st_size > 1000 and still.read_bytes()[:4] == b"\x89PNG"
    assert not video.with_name("d.partial.mp4").exists()
    # H.264 in yuv420p: what browsers and repository previews play (mp4v was not).
    import subprocess

    import imageio_ffmpeg

    probe = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-i", str(video)], capture_output=True,
                           text=True)  # fmt: skip
    stream = next(line for line in probe.stderr.splitlines() if "Video:" in line)
    assert "h264" in stream and "yuv420p" in stream, stream
    assert summarise_drive_files([out]).frames == N
    res = CliRunner().invoke(app, ["drive", "--frames", str(side_street), "--mode", "risk", "--calibration",
                                   str(out), "--out", str(tmp_path / "x.h5")], env={"COLUMNS": "200"})  # fmt: skip
    assert res.exit_code == 2 and "--calibration is read by --mode risk on a model's prediction only" in res.output


def test_score_and_drive_read_one_definition_of_each_metric(monkeypatch):
    """Redefine one metric in the registry: the score path and the drive summary both follow."""
    from dataclasses import replace

    from stages.metrics import registry
    from stages.metrics.score import per_frame_values

    d = _records(np.array([8, 6, 9, 5, 7]), unsafe=0.25, failed_every=10)
    n = len(d.ok)
    line = np.column_stack([np.full(10, 64.0), np.linspace(100.0, 40.0, 10), np.full(10, math.pi / 2)])
    no_arms = [Arms.none()] * n
    row = registry.RowFrames([line if ok else np.zeros((0, 3)) for ok in d.ok], [line] * n, d.ok, np.ones(n, bool),
                             np.full(n, 2), np.full(n, 2), no_arms, no_arms, d.safety, np.zeros(n, np.uint8),
                             np.zeros(n), math.nan, 0.4)  # fmt: skip
    key = "unsafe_plans_pct"
    assert per_frame_values({"R": row})["R"][key][d.ok].min() == 100.0  # every plan touches something
    assert summarise(d).shares[key].value == pytest.approx(100.0)
    # A stricter rule: a plan is unsafe only when more than half its length is.
    stricter = replace(
        registry.BY_KEY[key],
        per_frame=lambda r: np.where(np.isfinite(r.unsafe_share), 100.0 * (r.unsafe_share > 0.5), np.nan),
    )
    monkeypatch.setitem(registry.BY_KEY, key, stricter)
    monkeypatch.setattr(registry, "METRICS", tuple(stricter if m.key == key else m for m in registry.METRICS))
    assert np.nanmax(per_frame_values({"R": row})["R"][key]) == 0.0
    assert summarise(d).shares[key].value == 0.0
    assert registry.in_table("table1")[[m.key for m in registry.in_table("table1")].index(key)] is stricter
