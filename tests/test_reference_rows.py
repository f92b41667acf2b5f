"""Reckless planners lose to OL on the headline safety figure and on safe commitment, and are
never bold (issue 23: a yardstick a reckless planner cannot win)."""

from __future__ import annotations

import numpy as np
import pytest

from stages.metrics.registry import BY_KEY, in_table
from stages.metrics.tables import table_text
from stages.pipelines.plan import plan_file
from stages.pipelines.score import aggregate, group_plan_files, load_plan_file, reference_plan_files, score_groups
from stages.planning.reference import REFERENCE_ROWS, optimistic_map
from tests.handmade_frames import side_street_frames

HEADLINE_SAFETY, COMMITMENT = "compliant_pct", "ahead_frames"


@pytest.fixture(scope="module")
def scored(tmp_path_factory):
    """The side-street drive's test frames (a left turn the scan sees from frame 16 on, the main
    road's left kerb hidden until frame 22), OL, GT and the reckless rows, scored as ``occplan score`` does."""
    frames = side_street_frames(tmp_path_factory.mktemp("refs") / "frames.h5", left_kerb_hidden_until=22)
    out = frames.with_name("frames.plan.h5")
    plan_file(frames, out, split="test")
    files = [load_plan_file(out), *reference_plan_files(frames, "test")]
    return aggregate(score_groups(group_plan_files(files), "test"))


def test_every_reckless_row_loses_safety_and_commitment_to_ol(scored):
    t1, hard = scored.table1, scored.table2["hard"]  # the drive's frames are one turn window: no easy events
    ol = t1["OL"]
    assert ol[HEADLINE_SAFETY].value > 50 and hard["OL"][COMMITMENT].value > 5
    for name in REFERENCE_ROWS:
        assert t1[name][HEADLINE_SAFETY].value < ol[HEADLINE_SAFETY].value, name
        assert hard[name][COMMITMENT].value < hard["OL"][COMMITMENT].value, name


def test_no_reckless_row_is_bold_on_a_safety_or_commitment_column(scored):
    keys = [m for m in in_table("table1") if m.safety or m.key in (COMMITMENT, "ahead_of_gt_pct")]
    _header, cells = table_text([scored.table1], keys)
    _header, hard = table_text([scored.table2["hard"]], keys)
    for row in cells + hard:
        if row[0][0] in REFERENCE_ROWS:
            assert not any(bold for _, bold in row[1:]), row


def test_the_optimistic_map_goes_nowhere_and_that_is_a_failure(scored):
    # Where the scan saw nothing, its map is all road: the skeleton collapses onto the ego and
    # the local goal sits at the start -- a failure, never a success that goes nowhere.
    from stages.planning.frame import plan_frame, skeletonize_frame
    from stages.planning.hybrid_astar import PlannerConfig
    from tests.handmade_frames import GEOM

    scan = np.zeros((GEOM.size_px, GEOM.size_px), np.uint8)
    assert (optimistic_map(scan) == 7).all()
    fs = skeletonize_frame(optimistic_map(scan), "pred", GEOM, scan=scan)
    goal, res = plan_frame(fs.drivable, fs.graph, np.array([64.0, 0.0]), GEOM, PlannerConfig())
    assert goal is None and res.status == "goal_at_start" and not res.success
    assert BY_KEY[HEADLINE_SAFETY].safety and BY_KEY[HEADLINE_SAFETY].headline


def test_every_reckless_row_loses_safe_commitment_and_safety_to_ol_in_a_log_replay(tmp_path):
    # The drive's figures are held to the tables' test: a planner that ignores the world, or
    # one that always turns left, must commit to the side street later (or never) than OL.
    from stages.pipelines.drive import drive_file
    from stages.planning.online import DriveConfig

    frames = side_street_frames(tmp_path / "frames.h5", left_kerb_hidden_until=22)
    ol = drive_file(frames, tmp_path / "ol.h5", DriveConfig(layer="lidar"), row="OL", split="test").summary
    assert ol.commitment_m is not None and ol.commitment_m.value > 5 and ol.shares["compliant_pct"].value > 50
    for name in REFERENCE_ROWS:
        cfg = DriveConfig(layer="lidar", mode=REFERENCE_ROWS[name])  # a registered mode, driven as any mode
        s = drive_file(frames, tmp_path / f"{name}.h5", cfg, row=name, split="test").summary
        assert s.frames == ol.frames, name
        assert s.commitment_m is not None and s.commitment_m.value < ol.commitment_m.value, (name, s.commitment_m)
        assert s.shares["compliant_pct"].value < ol.shares["compliant_pct"].value, (name, s.shares["compliant_pct"])
