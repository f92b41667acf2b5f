"""What a perfect model at the quick preset's work size could score: the val maps' own GT, pooled
to ``work_px`` the way training pools its targets and expanded back to the frames' size the way
``inpaint`` expands a prediction, scored with the val diagnosis's map-quality figures.

Usage: python bench/work_size_ceiling.py --frames data/frames_seq00.h5 data/frames_seq02.h5 [--work-px 128]

A model trained and run at ``work_px`` cannot beat these figures on the frames' grid, whatever
it learns: they bound the issue's targets (road IoU on unseen pixels, bounded branch accuracy,
branch ratio) from above. GT scored against itself (factor 1) is printed first as a check that
the yardstick gives 1.0 / 100 % to a perfect map.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from stages.labels import to_compact
from stages.metrics.map_quality import map_quality
from stages.models.common import N_KNOWN
from stages.models.data import expand_classes, pool_classes
from stages.models.diagnosis import VAL_FRAMES_PER_FILE, val_frames

COLUMNS = ("road_iou", "miou", "road_islands_per_km2", "road_holes_per_km2", "branch_f1_pct", "branch_ratio_pct")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=Path, nargs="+", required=True)
    ap.add_argument("--work-px", type=int, nargs="+", default=[256, 128, 64], help="work sizes to round-trip through")
    ap.add_argument("--per-file", type=int, default=VAL_FRAMES_PER_FILE)
    args = ap.parse_args()
    scans, gt, geom = val_frames(args.frames, args.per_file)
    x, y = to_compact(scans), to_compact(gt)
    print(f"{len(y)} val frames, {geom.size_px} px at {geom.m_per_px} m/px")
    print("| work px | " + " | ".join(COLUMNS) + " | seconds |")
    print("|---|" + "---|" * (len(COLUMNS) + 1))
    for work_px in args.work_px:
        factor = geom.size_px // work_px
        t = time.perf_counter()
        ceiling = expand_classes(pool_classes(y, factor), factor)
        fig = map_quality(ceiling, x, y, geom, N_KNOWN)
        cells = " | ".join(f"{fig[k]:.3f}" if k.endswith("iou") else f"{fig[k]:.1f}" for k in COLUMNS)
        print(f"| {work_px} | {cells} | {time.perf_counter() - t:.1f} |")


if __name__ == "__main__":
    main()
