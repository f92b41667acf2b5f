"""Render benchmark: frames/s with 1 and N workers on KITTI-360-size scans, peak RSS.

Usage: python bench/render_bench.py [--root DIR] [--seq 0] [--frames 300] [--workers 2]

Without --root it generates (once) a synthetic sequence with full-resolution HDL-64E
scans (~120k points) under bench/.data/. Prints the median per-frame time of the stages
inside one process, then end-to-end frames/s of ``render_sequence`` for 1 and N workers
in the same run (the ratio is the figure to quote; absolute times on a shared machine are
noisy), and the peak RSS of the whole process tree.
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from stages.core.geometry import BevGeometry
from stages.pipelines.render import render_sequence
from stages.render.sequence import FrameRenderer, Kitti360Sequence
from stages.synth.generate import default_spec, generate_sequence, is_complete


def peak_rss_mib() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return max(own, kids) / 1024.0


def stage_breakdown(root: Path, seq: int, geom: BevGeometry, n: int) -> None:
    plan = Kitti360Sequence(root, seq).plan()
    r = FrameRenderer(root, seq, geom)
    idx = np.linspace(0, len(plan.frames) - 1, n).astype(int)
    r.render(int(plan.frames[idx[0]]), plan.world_from_velo[idx[0]], plan.world_from_ego[idx[0]])  # warm-up
    per_frame: dict[str, list[float]] = {}
    points = []
    for i in idx:
        t: dict[str, float] = {}
        out = r.render(int(plan.frames[i]), plan.world_from_velo[i], plan.world_from_ego[i], timings=t)
        t["total"] = sum(t.values())
        for k, v in t.items():
            per_frame.setdefault(k, []).append(v)
        points.append(out.scan_points)
    print(f"scan size: median {np.median(points):,.0f} points")
    print("per-frame steps, median ms (one process; 'read' includes loading a static window when one is new):")
    for k, v in per_frame.items():
        print(f"  {k:10s} {1000 * np.median(v):7.1f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", type=Path)
    ap.add_argument("--seq", type=int, default=0)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--size-px", type=int, default=256)
    ap.add_argument("--m-per-px", type=float, default=0.4)
    args = ap.parse_args()
    root = args.root
    if root is None:
        root = Path(__file__).parent / ".data" / "KITTI-360"
        if not is_complete(root, args.seq):
            spec = replace(default_spec(args.seq), n_frames=max(args.frames + 10, 50))
            print(f"generating {spec.n_frames} synthetic full-size scans in {root} ...")
            generate_sequence(root, args.seq, spec)
    geom = BevGeometry(args.size_px, args.m_per_px)
    stage_breakdown(root, args.seq, geom, 40)
    plan = Kitti360Sequence(root, args.seq).plan()
    last = int(plan.frames[min(args.frames, len(plan.frames)) - 1])
    fps = {}
    with tempfile.TemporaryDirectory() as tmp:
        for w in sorted({1, args.workers}):
            out = Path(tmp) / f"w{w}.h5"
            t0 = time.perf_counter()
            s = render_sequence(root, args.seq, out, geom=geom, workers=w, last=last)
            dt = time.perf_counter() - t0
            fps[w] = s.frames / dt
            print(
                f"render_sequence workers={w}: {s.frames} frames in {dt:.1f} s = {fps[w]:.1f} frames/s"
                " (includes start-up and window loading)"
            )
    if args.workers in fps and 1 in fps and args.workers != 1:
        print(f"speed-up workers={args.workers} vs 1: {fps[args.workers] / fps[1]:.2f}x")
    print(f"peak RSS (largest process): {peak_rss_mib():.0f} MiB")


if __name__ == "__main__":
    main()
