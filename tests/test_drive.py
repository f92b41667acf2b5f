"""occplan drive on hand-made sequences with known answers: commitment distance, stability,
safety and latency; plan reuse; the probability-aware planner; the CLI and its video."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from occplan_cli.app import app
from stages import labels as L
from stages.drive.metrics import DriveFrames, commitment_distance, paired_difference, summarise
from stages.drive.online import DriveConfig
from stages.drive.pipeline import drive_differences_table, drive_file, read_drive_frames, summarise_drive_files
from stages.geometry import BevGeometry
from stages.planning.hybrid_astar import PlannerConfig, hybrid_astar
from tests.handmade_frames import write_frames

GEOM = BevGeometry(size_px=128, m_per_px=0.5)  # 64 m square
N = 30  # frames, 1 m apart, driving north
SIDE_Y = 40.0  # the side street to the left crosses at world y = 40 m
VISIBLE_FROM = 16  # the scan shows the side street from this frame on (20-28 m ahead, inside the view)


def _world(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """A road north (|x| <= 4 m) with a side street to the west (|y - 40| <= 4 m, x <= 0),
    sidewalk along both, buildings in the blocks."""
    road = (np.abs(x) <= 4) | ((np.abs(y - SIDE_Y) <= 4) & (x <= 0))
    walk = (np.abs(x) <= 6.5) | ((np.abs(y - SIDE_Y) <= 6.5) & (x <= 0))
    return np.where(road, L.ROAD, np.where(walk, L.SIDEWALK, L.BUILDING)).astype(np.uint8)


def _frame(s: float) -> tuple[np.ndarray, np.ndarray]:
    """World coordinates of every pixel of the frame whose car stands at (0, s), heading north."""
    py, px = np.mgrid[0 : GEOM.size_px, 0 : GEOM.size_px] + 0.5
    ego = GEOM.px_to_ego(np.stack([px, py], axis=-1))  # x forward (north), y left (west)
    return -ego[..., 1], s + ego[..., 0]


@pytest.fixture(scope="module")
def side_street(tmp_path_factory: pytest.TempPathFactory):
    s = np.arange(N, dtype=np.float64)
    gt, lidar, goals = [], [], []
    for k, sk in enumerate(s):
        x, y = _frame(sk)
        world = _world(x, y)
        gt.append(world)
        scan = world.copy()
        scan[(np.abs(x) > 6.5) & ((k < VISIBLE_FROM) | (np.abs(y - SIDE_Y) > 6.5))] = 0  # unseen blocks
        if k < VISIBLE_FROM:
            scan[(x < -6.5)] = 0  # the side street is hidden behind the corner building
        lidar.append(scan)
        goals.append(GEOM.ego_to_px(np.array([SIDE_Y - sk, 30.0])))  # 30 m down the side street, clipped
    goals = np.array(goals)
    goals[:, 0] = np.clip(goals[:, 0], 1.0, GEOM.size_px - 2.0)
    poses = np.tile(np.eye(4), (N, 1, 1))
    poses[:, 1, 3] = s
    poses[:, :2, :2] = [[0.0, -1.0], [1.0, 0.0]]  # heading north: ego x = world y
    window = s < SIDE_Y - 8.0  # the turn window ends before the entry (at y = 32 m)
    path = tmp_path_factory.mktemp("drive") / "frames.h5"
    write_frames(path, lidar=np.array(lidar), gt=np.array(gt), poses=poses, goal_px=goals,
                 turn_id=np.where(window, 0, -1), goal_turn_deg=np.where(window, 90.0, 0.0), route_s_m=s,
                 turns_entry_s_m={0: SIDE_Y - 8.0}, geom=GEOM)  # fmt: skip
    return path


def test_commitment_distance_by_hand():
    s = np.arange(10.0)
    assert commitment_distance(s, np.array([0, 0, 1, 0, 1, 1, 1, 1, 1, 1], bool), 12.0) == 12.0 - 4.0
    assert commitment_distance(s, np.ones(10, bool), 12.0) == 12.0
    assert commitment_distance(s, np.array([1] * 9 + [0], bool), 12.0) == 0.0  # lost it at the end: never committed


def _records(commit_from: np.ndarray, unsafe: float, failed_every: int = 0) -> DriveFrames:
    """Five turn events of 10 frames (1 m apart, entry 2 m after the window) and 20 straight
    frames; event k takes its turn from frame ``commit_from[k]`` of its window on."""
    n_ev, per = 5, 10
    turn = np.concatenate([np.repeat(np.arange(n_ev), per), np.full(20, -1)])
    s_m = np.arange(len(turn), dtype=float)
    window = np.tile(np.arange(per), n_ev)
    takes = np.concatenate([(window >= np.repeat(commit_from, per)).astype(np.int8), np.full(20, -1, np.int8)])
    ok = np.ones(len(turn), bool)
    if failed_every:
        ok[::failed_every] = False
    share = np.where(ok, unsafe, np.nan)
    entries = {(0, k): float(s_m[turn == k][-1] + 2.0) for k in range(n_ev)}
    return DriveFrames(np.zeros(len(turn), int), turn, s_m, np.zeros(len(turn), int), ok, np.zeros(len(turn), bool),
                       takes, share, np.full(len(turn), np.nan), {"total": np.ones(len(turn))}, entries)  # fmt: skip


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
    s = drive_file(side_street, out, DriveConfig(layer="lidar", planner=PlannerConfig()), row="OL")
    d = read_drive_frames([out])
    window = d.turn_id == 0
    takes = d.takes[window]
    assert (takes[:VISIBLE_FROM] == 0).all() and (takes[VISIBLE_FROM:] == 1).all(), takes
    assert s.summary.commitment_m.value == pytest.approx((SIDE_Y - 8.0) - VISIBLE_FROM)
    gt = drive_file(side_street, tmp_path / "gt.h5", DriveConfig(layer="gt"), row="GT")
    # GT has the whole side street (y 36-44 m) inside its view from frame 13 (the view reaches 32 m ahead).
    assert gt.summary.commitment_m.value == pytest.approx((SIDE_Y - 8.0) - 13)
    assert gt.summary.shares["unsafe_plans_pct"].value == 0.0
    for stage in ("skeleton", "plan", "total"):
        lat = s.summary.latency_ms[stage]
        assert 0 < lat.median <= lat.p95 <= lat.max
    assert out.with_suffix(".md").read_text().count("|") > 20 and out.with_suffix(".json").exists()


def test_consecutive_plans_on_a_static_road_are_stable_and_reused(side_street, tmp_path):
    warm = drive_file(side_street, tmp_path / "w.h5", DriveConfig(layer="gt"), row="GT")
    cold = drive_file(side_street, tmp_path / "c.h5", DriveConfig(layer="gt", warm_start=False), row="GT")
    # The car follows the route it drove, not the plan: a plan is kept only while the car is on it.
    assert warm.summary.reused_pct > 20 and cold.summary.reused_pct == 0
    # A kept plan moves along with the car (what differs is the car's offset from it, < 0.5 m + rounding).
    assert warm.summary.stability_median_m <= cold.summary.stability_median_m < 1.5


def test_a_plan_that_crosses_a_building_is_unsafe(side_street, tmp_path):
    def invent_shortcut(scan):
        out = scan.copy()
        cv2.line(out, (64, 64), (0, 20), int(L.ROAD), 16)  # a road through the corner building
        return out, np.where(out == L.ROAD, 1.0, 0.0).astype(np.float32)

    s = drive_file(side_street, tmp_path / "bad.h5", DriveConfig(layer="pred"), predictor=invent_shortcut,
                   row="Bad", last=3)  # fmt: skip
    assert s.summary.shares["unsafe_plans_pct"].value == 100.0 and s.summary.shares["unsafe_length_pct"].value > 5


def test_cost_map_keeps_the_plan_on_cheap_road():
    free = np.zeros((96, 96), bool)
    free[:, 20:76] = True
    cost = np.ones((96, 96))
    cost[:, 20:52] = 3.0  # doubtful prediction on the left half of a wide road
    start, goal = (48.0, 90.0, math.pi / 2), (48.0, 6.0)
    plain = hybrid_astar(free, start, goal, m_per_px=0.4)
    aware = hybrid_astar(free, start, goal, m_per_px=0.4, cost_map=cost)
    assert plain.success and aware.success
    assert np.mean(aware.path[:, 0] > 52) > 0.6 > np.mean(plain.path[:, 0] > 52)  # it moves to the cheap half
    assert aware.cost > plain.cost  # the cost it reports is the weighted one


def test_probability_mode_needs_a_prediction():
    with pytest.raises(ValueError, match="road probability"):
        DriveConfig(layer="lidar", mode="prob")


def test_drive_cli_with_a_fill_writes_summary_and_video(side_street, tmp_path):
    out, video, still = tmp_path / "d.h5", tmp_path / "d.mp4", tmp_path / "d.png"
    res = CliRunner().invoke(app, ["drive", "--frames", str(side_street), "--fill", "nearest", "--mode", "prob",
                                   "--out", str(out), "--video", str(video), "--still", str(still)],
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
    res = CliRunner().invoke(app, ["drive", "--frames", str(side_street), "--mode", "prob", "--out", str(tmp_path / "x.h5")],
                             env={"COLUMNS": "200"})  # fmt: skip
    assert res.exit_code == 2 and "prob needs" in res.output


def test_score_and_drive_read_one_definition_of_each_metric(monkeypatch):
    """Redefine one metric in the registry: the score path and the drive summary both follow."""
    from dataclasses import replace

    from stages.metrics import registry
    from stages.metrics.score import per_frame_values

    d = _records(np.array([8, 6, 9, 5, 7]), unsafe=0.25, failed_every=10)
    n = len(d.ok)
    line = np.column_stack([np.full(10, 64.0), np.linspace(100.0, 40.0, 10), np.full(10, math.pi / 2)])
    row = registry.RowFrames([line if ok else np.zeros((0, 3)) for ok in d.ok], [line] * n, d.ok, np.ones(n, bool),
                             np.full(n, 2), np.full(n, 2), d.unsafe_share, np.zeros(n, np.uint8), np.zeros(n),
                             math.nan)  # fmt: skip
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
