"""Invariance and sensitivity of the yardstick's per-frame figures: GT against GT moved.

Usage: python bench/branch_bench.py [--frames F.h5] [--split val] [--n 200] [--plans 60]

Moves every sampled GT map by the motions of :data:`stages.metrics.invariance.MOTIONS` (shifts
up to 2 px, turns up to 3 degrees about the ego, 2x pooling and back, +-5 % scale), and prints,
per motion: the branch F1 of the moved map's arms against the original's (mean over frames,
with its target), the share of frames with a perfect F1, and the median and p95 Frechet
distance (m) between GT's plan and the plan on the moved GT (moved back). The other side, maps
with an arm invented, missing or mirrored scoring clearly lower, is tests/test_arms.py.
Default frames: data/frames_seq00.h5 (rendered from the synthetic town when missing); val
split (the yardstick is tuned on val).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from _frames import split_sample

from stages.metrics.invariance import MOTIONS, branch_f1_under, plan_shift_m
from stages.planning.hybrid_astar import profile_config


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=Path, default=Path("data/frames_seq00.h5"))
    ap.add_argument("--split", default="val")
    ap.add_argument("--n", type=int, default=200, help="GT maps for the branch figures")
    ap.add_argument("--plans", type=int, default=60, help="of them, planned for the path figures")
    args = ap.parse_args()
    sample = split_sample(args.frames, args.split, args.n)
    geom, gts, goals = sample.geom, sample.gts, sample.goals
    cfg = profile_config("default", geom.m_per_px)
    step = max(1, len(gts) // args.plans)
    print(
        f"{len(gts)} GT maps of the {args.split} split of {args.frames} ({geom.size_px} px, {geom.m_per_px} m/px); "
        f"plans on every {step}th"
    )
    print()
    print("| motion | branch F1 % | target % | frames at 100 % | plan Frechet median / p95 (m) | plans |")
    print("|---|---|---|---|---|---|")
    for motion, target in MOTIONS:
        f1 = branch_f1_under(motion, gts, geom)
        shift = plan_shift_m(motion, gts[::step], goals[::step], geom, cfg)
        good = shift[np.isfinite(shift)]
        med, p95 = (np.median(good), np.percentile(good, 95)) if len(good) else (np.nan, np.nan)
        flag = "" if f1.mean() >= target else " (missed)"
        print(
            f"| {motion.name} | {f1.mean():.1f}{flag} | {target:.0f} | {100 * np.mean(f1 == 100):.0f} % | "
            f"{med:.2f} / {p95:.2f} | {len(good)} |"
        )


if __name__ == "__main__":
    main()
