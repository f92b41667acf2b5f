"""Render memory against sequence length: peak RSS of ``occplan render`` for growing frame ranges.

Usage: python bench/render_memory.py [--root data/synthetic/KITTI-360] [--seq 2] [--lengths 100 300 900]

Each length renders in its own process (1 worker, so the figure is one process's), so that peak
RSS figures do not share a high-water mark. Bounded memory means the peak stays flat while the
length grows; the frames/s column shows the cost per frame does not grow either.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from stages.io.kitti360 import SequencePaths, read_poses, velodyne_frames

_MEASURE = (
    "import resource, subprocess, sys; subprocess.run(sys.argv[1:], check=True, capture_output=True); "
    "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)"
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", type=Path, default=Path("data/synthetic/KITTI-360"))
    ap.add_argument("--seq", type=int, default=2)
    ap.add_argument("--lengths", type=int, nargs="+", default=[100, 300, 900])
    args = ap.parse_args()
    paths = SequencePaths(args.root, args.seq)
    frames = np.intersect1d(read_poses(paths.poses)[0], velodyne_frames(paths.velodyne_dir))
    print(f"{args.root} seq {args.seq}: {len(frames)} frames with a pose and a scan")
    print("| frames | peak RSS (MiB) | frames/s |\n|---:|---:|---:|")
    for n in args.lengths:
        if n > len(frames):
            print(f"| {n} | (sequence has only {len(frames)}) | |")
            continue
        with tempfile.TemporaryDirectory() as tmp:
            cmd = [sys.executable, "-m", "occplan_cli", "render", "--root", str(args.root), "--seq", str(args.seq),
                   "--first", str(frames[0]), "--last", str(frames[n - 1]), "--out", f"{tmp}/f.h5"]  # fmt: skip
            t = time.perf_counter()
            # A fresh parent per length: its RUSAGE_CHILDREN high-water mark is this render's alone.
            out = subprocess.run([sys.executable, "-c", _MEASURE, *cmd], check=True, capture_output=True, text=True,
                                 env=dict(os.environ, COLUMNS="200")).stdout  # fmt: skip
            dt = time.perf_counter() - t
        shown = f"{int(out.split()[-1]) / 1024:.0f}"
        print(f"| {n} | {shown} | {n / dt:.1f} |")


if __name__ == "__main__":
    main()
