"""Render a SemanticKITTI sequence of seq 08's size: wall time and peak memory on this machine.

Usage: python bench/semantickitti_render_bench.py [--scans 4071] [--workers 2] [--root DIR]
       [--azimuth-res-deg 0.1728]

Without ``--root`` the stand-in is the synthetic town written in SemanticKITTI's layout
(``occplan synth --layout semantickitti``, seq 8's town, a real HDL-64E's azimuth step by
default), generated first into a temporary folder (its time is printed apart). Then
``occplan render --dataset semantickitti`` renders every scan with ``--workers`` processes, and
the bench prints the render's wall time, frames/s, and the peak RSS of the largest process
(``ru_maxrss`` of the children: the render workers hold the window's scans, the parent little).
The target (issue 46): 4,000 scans within 15 minutes and 8 GB on 2 cores. Run it alone.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

#: Runs a command and prints the peak RSS (KiB) of its process tree: its own high-water mark
#: apart from the synth run's.
_MEASURE = (
    "import resource, subprocess, sys; subprocess.run(sys.argv[1:], check=True, capture_output=True); "
    "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)"
)


def _occplan(*args: object) -> tuple[float, float]:
    """(seconds, peak RSS in MiB) of one occplan command."""
    t = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", _MEASURE, sys.executable, "-m", "occplan_cli", *map(str, args)],
                          check=True, capture_output=True, text=True)  # fmt: skip
    return time.perf_counter() - t, int(done.stdout.strip().splitlines()[-1]) / 1024


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scans", type=int, default=4071, help="seq 08 has 4,071 scans")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--root", type=Path, default=None, help="a real SemanticKITTI copy (sequence 8 is rendered)")
    ap.add_argument("--azimuth-res-deg", type=float, default=0.1728)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = args.root
        if root is None:
            root = Path(tmp) / "SemanticKITTI"
            seconds, _ = _occplan("synth", "--layout", "semantickitti", "--seq", 8, "--frames", args.scans,
                               "--azimuth-res-deg", args.azimuth_res_deg, "--out", root)  # fmt: skip
            print(f"synthetic stand-in: {args.scans} scans in {seconds:.0f} s (not part of the figure)")
        out = Path(tmp) / "frames_sk08.h5"
        seconds, peak_mib = _occplan("render", "--dataset", "semantickitti", "--root", root, "--seq", 8, "--out", out,
                           "--workers", args.workers)  # fmt: skip
        print(f"render: {args.scans} scans, {args.workers} workers: {seconds:.0f} s ({args.scans / seconds:.1f} "
              f"frames/s; target 15 min for 4,000), peak RSS of a process {peak_mib:,.0f} MiB "
              f"(target 8 GB in all)")  # fmt: skip


if __name__ == "__main__":
    main()
