"""Invariance and sensitivity of the yardstick's per-frame figures: GT against GT moved.

Moves every sampled GT map (:data:`FRAMES` val frames of the first training sequence: the
yardstick is tuned on val) by the motions of :data:`stages.metrics.invariance.MOTIONS` (shifts
up to 2 px, turns up to 3 degrees about the ego, 2x pooling and back, +-5 % scale), and reports,
per motion: the branch F1 of the moved map's arms against the original's (mean over frames, with
its target), the share of frames with a perfect F1, and the median and p95 Fréchet distance (m)
between GT's plan and the plan on the moved GT (moved back), on :data:`PLANS` of them. The other
side, maps with an arm invented, missing or mirrored scoring clearly lower, is tests/test_arms.py.
"""

from __future__ import annotations

import numpy as np

from stages.experiment.studies import Study, StudyInputs, StudyReport, markdown_table, split_sample
from stages.metrics.invariance import MOTIONS, branch_f1_under, plan_shift_m
from stages.planning.hybrid_astar import profile_config

#: GT maps for the branch figures; of them, planned for the path figures.
FRAMES = 200
PLANS = 60


def run(inputs: StudyInputs, n: int = FRAMES, plans: int = PLANS) -> StudyReport:
    frames_file = inputs.first_frames
    sample = split_sample(frames_file, "val", n)
    geom, gts, goals = sample.geom, sample.gts, sample.goals
    cfg = profile_config("default", geom.m_per_px)
    step = max(1, len(gts) // plans)
    rows = []
    for motion, target in MOTIONS:
        f1 = branch_f1_under(motion, gts, geom)
        shift = plan_shift_m(motion, gts[::step], goals[::step], geom, cfg)
        good = shift[np.isfinite(shift)]
        med, p95 = (np.median(good), np.percentile(good, 95)) if len(good) else (np.nan, np.nan)
        flag = "" if f1.mean() >= target else " (missed)"
        rows.append([motion.name, f"{f1.mean():.1f}{flag}", f"{target:.0f}", f"{100 * np.mean(f1 == 100):.0f} %",
                     f"{med:.2f} / {p95:.2f}", str(len(good))])  # fmt: skip
    head = ["motion", "branch F1 %", "target %", "frames at 100 %", "plan Fréchet median / p95 (m)", "plans"]
    text = (f"{len(gts)} GT maps of the val split of {frames_file.name} ({geom.size_px} px, {geom.m_per_px} m/px); "
            f"plans on every {step}th.\n\n")  # fmt: skip
    return StudyReport(text + markdown_table(head, rows))


STUDY = Study("branches", "Does the yardstick stay put when GT moves by what means nothing?", run)
