"""Box compliance of planned paths against GT's raw drivable area (stages/compliance.py).

    python bench/compliance_bench.py --plans data/frames_seq00.plan.h5 [data/ours_seq00.plan.h5 ...]

For each layer of each plan file: the share of successful plans whose car box (4.5 x 1.9 m, every
0.4 m) goes more than 0.3 m past GT's road (unknown GT pixels count as drivable), the share
non-compliant within the first 5 m and 10 m, where the first violation was seen by the scan,
the median depth of the violations, and the time per plan (both rules, through the judge
``occplan score`` uses). The zero-tolerance disc rule (touching plans) is printed beside it.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from stages.io.frames import open_frames
from stages.io.maps import linked_frames_file, open_maps
from stages.io.plans import read_plans
from stages.metrics.safety import FrameSafety, SafetyJudge


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--plans", type=Path, nargs="+", required=True)
    ap.add_argument("--every", type=int, default=1, help="Check every N-th frame.")
    args = ap.parse_args()
    print("| plans | layer | plans checked | non-compliant | within 5 m | within 10 m | first violation seen | "
          "median depth (m) | unsafe, disc rule | ms / plan |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|")
    for path in args.plans:
        p = read_plans(path)
        source = Path(p.provenance.source_file)
        if p.provenance.source_schema == "occplan.maps":
            with open_maps(source) as m:
                source = linked_frames_file(m)
        with open_frames(source) as f:
            index = {int(v): i for i, v in enumerate(f["frame"][...])}
            rows = [index[int(v)] for v in p.frame[:: args.every]]
            gts, scans = f["gt"][sorted(rows)], f["lidar"][sorted(rows)]
            order = np.argsort(np.argsort(rows))
            gts, scans = gts[order], scans[order]
        for layer, lp in p.layers.items():
            kept = [i for i in range(0, len(p.frame), args.every) if lp.success[i]]
            res, seconds = FrameSafety.empty(len(kept)), 0.0
            for j, i in enumerate(kept):
                k = i // args.every
                t = time.perf_counter()
                SafetyJudge(gts[k], p.geometry, scans[k]).judge(lp.path[i], res, j)  # both rules, as score
                seconds += time.perf_counter() - t
            n = len(kept)
            first = res.first_violation_m
            bad = np.isfinite(first)
            seen = res.violation_seen[bad]
            depth = float(np.median(res.depth_m[bad])) if bad.any() else float("nan")
            pct = lambda x, n=n: 100.0 * x / max(n, 1)  # noqa: E731
            print(f"| {path.name} | {layer} | {n} | {pct(bad.sum()):.1f} % | "
                  f"{pct(np.sum(bad & (first <= 5.0))):.1f} % | {pct(np.sum(bad & (first <= 10.0))):.1f} % | "
                  f"{100.0 * np.mean(seen) if len(seen) else float('nan'):.0f} % | {depth:.2f} | "
                  f"{pct(np.sum(res.unsafe_share > 0)):.1f} % | {1000 * seconds / max(n, 1):.1f} |")  # fmt: skip


if __name__ == "__main__":
    main()
