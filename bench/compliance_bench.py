"""Box compliance of planned paths against GT's raw drivable area (stages/metrics/compliance.py).

    python bench/compliance_bench.py --plans data/frames_seq00.plan.h5 [data/ours_seq00.plan.h5 ...]

For each layer of each plan file: the share of successful plans whose car box (4.5 x 1.9 m, every
0.4 m) goes more than 0.3 m past GT's road (unknown GT pixels count as drivable), the share
non-compliant within the first 5 m and 10 m, where the first violation was seen by the scan,
the median depth of the violations, and the time per plan. The zero-tolerance disc rule of
``occplan score`` (unsafe plans) is printed beside it. What issue 23 found by hand: GT's own
plans, planned on the closed and hole-filled GT mask, are not compliant with GT's raw road.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from stages.io.frames import open_frames
from stages.io.maps import linked_frames_file, open_maps
from stages.io.plans import read_plans
from stages.metrics.compliance import DepthField, gt_drivable, path_compliance
from stages.metrics.safety import CAR_HALF_WIDTH_M, footprint_hits, gt_nondrivable, unsafe_share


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
        m_per_px = p.geometry.m_per_px
        for layer, lp in p.layers.items():
            res, disc, seconds = [], [], 0.0
            for k, i in enumerate(range(0, len(p.frame), args.every)):
                if not lp.success[i]:
                    continue
                t = time.perf_counter()
                field = DepthField.of(gt_drivable(gts[k]))
                res.append(path_compliance(lp.path[i], gts[k], m_per_px, scan=scans[k], field=field))
                seconds += time.perf_counter() - t
                hits = footprint_hits(gt_nondrivable(gts[k], p.geometry), CAR_HALF_WIDTH_M / m_per_px)
                disc.append(unsafe_share(lp.path[i], hits) > 0)
            n = len(res)
            bad = [c for c in res if not c.compliant]
            seen = [c.violation_seen for c in bad]
            depth = float(np.median([c.depth_m for c in bad])) if bad else float("nan")
            pct = lambda x, n=n: 100.0 * x / max(n, 1)  # noqa: E731
            print(f"| {path.name} | {layer} | {n} | {pct(len(bad)):.1f} % | "
                  f"{pct(sum(not c.compliant_within(5.0) for c in res)):.1f} % | "
                  f"{pct(sum(not c.compliant_within(10.0) for c in res)):.1f} % | "
                  f"{100.0 * np.mean(seen) if seen else float('nan'):.0f} % | {depth:.2f} | "
                  f"{pct(sum(disc)):.1f} % | {1000 * seconds / max(n, 1):.1f} |")  # fmt: skip


if __name__ == "__main__":
    main()
