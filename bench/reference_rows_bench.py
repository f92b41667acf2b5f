"""The yardstick against reckless planners, and GT's own compliance, on the synthetic town.

Usage: python bench/reference_rows_bench.py [--frames F.h5] [--split val] [--workers 2]

Plans OL and GT on the frames file's split (the normal planner, as ``occplan plan``), adds the
reckless rows of :mod:`stages.planning.reference` (optimistic map, map-blind, always-left),
scores all of them as ``occplan score`` does and prints, per row: compliant plans of all frames
(the headline safety figure), non-compliant successful plans (whole plan, first 10 m, first
5 m), failed plans, frames planned ahead safely (hard / easy, per event), branch F1, and the
zero-tolerance touch share that Table 1 used to bold. Each reckless row must lose the headline
safety figure and safe commitment to OL; GT's own plans must be non-compliant in at most 1 % of
its successful plans. Default frames: data/frames_seq00.h5 (rendered when missing), val split.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from _frames import ensure_frames

from stages.pipelines.plan import plan_file
from stages.pipelines.score import aggregate, group_plan_files, load_plan_file, reference_plan_files, score_groups
from stages.planning.reference import REFERENCE_ROWS

COLUMNS = (
    ("compliant_pct", "compliant, of all frames %"), ("noncompliant_pct", "non-compliant %"),
    ("noncompliant_10m_pct", "within 10 m %"), ("noncompliant_5m_pct", "within 5 m %"), ("failed_pct", "failed %"),
    ("branch_f1_pct", "branch F1 %"), ("unsafe_plans_pct", "touching %"),
)  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=Path, default=Path("data/frames_seq00.h5"))
    ap.add_argument("--split", default="val")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    ensure_frames(args.frames)
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        plans = Path(tmp) / "frames.plan.h5"
        plan_file(args.frames, plans, split=args.split, workers=args.workers)
        refs = reference_plan_files(args.frames, args.split)
        scores = aggregate(score_groups(group_plan_files([load_plan_file(plans), *refs]), args.split))
        seconds = time.perf_counter() - t
    c = scores.counts
    print(
        f"{c['frames']} {args.split} frames of {args.frames} ({c['hard_frames']} hard, {c['easy_frames']} easy; "
        f"{c['turn_events']} turn events), planned and scored in {seconds:.0f} s; ± = half the 95 % interval"
    )
    print()
    header = ["row", *(h for _, h in COLUMNS), "ahead, hard / easy #"]
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for row, cells in scores.table1.items():
        vals = [f"{cells[k].value:.1f} ± {(cells[k].high - cells[k].low) / 2:.1f}" for k, _ in COLUMNS]
        hard, easy = scores.table2["hard"][row]["ahead_frames"], scores.table2["easy"][row]["ahead_frames"]
        print(f"| {row} | " + " | ".join(vals) + f" | {hard.value:.2f} / {easy.value:.2f} |")
    t1, hard = scores.table1, scores.table2["hard"]
    print()
    for name in REFERENCE_ROWS:
        loses = (t1[name]["compliant_pct"].value < t1["OL"]["compliant_pct"].value
                 and hard[name]["ahead_frames"].value < hard["OL"]["ahead_frames"].value)  # fmt: skip
        print(f"{name} loses the headline safety figure and safe commitment to OL: {loses}")
    gt = t1["GT"]["noncompliant_pct"]
    print(f"GT's successful plans non-compliant: {gt.value:.2f} % (target <= 1 %)")


if __name__ == "__main__":
    main()
