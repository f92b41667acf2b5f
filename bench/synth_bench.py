"""Synthetic-town benchmark: simulated HDL-64E scans/s at full beam count, and whole-sequence throughput.

Usage: python bench/synth_bench.py [--scans 100] [--frames 150]

Prints the median time of one full scan (64 beams x 2083 azimuth steps, 0.1728 deg) over
poses along a route, the points per scan, and the end-to-end rate of ``generate_sequence``
(ray casting + writing .bin files + voxel aggregation + static-window PLYs).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace

import numpy as np

from stages.synth.generate import default_spec, generate_sequence, rig_calibration, world_from_pose
from stages.synth.lidar import LidarConfig, index_scene, simulate_scan
from stages.synth.town import frame_positions, make_route, make_town


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scans", type=int, default=100)
    ap.add_argument("--frames", type=int, default=150)
    args = ap.parse_args()
    spec = default_spec(0)
    t0 = time.perf_counter()
    town = make_town(spec.town, spec.seed)
    index = index_scene(town.scene)
    print(
        f"town: {len(town.scene.boxes)} boxes, {len(town.scene.cylinders)} cylinders, "
        f"{len(town.scene.spheres)} spheres, ground {town.scene.ground.shape} cells; "
        f"built in {time.perf_counter() - t0:.1f} s"
    )
    route = make_route(town.graph, args.scans * 1.1 + 80, np.random.default_rng(0))
    s = frame_positions(route, args.scans)
    xy = np.stack([np.interp(s, route.s_m, route.xy[:, i]) for i in range(2)], axis=1)
    poses = world_from_pose(xy, np.interp(s, route.s_m, np.unwrap(route.heading_rad)))
    cams, velo_from_cam0 = rig_calibration()
    pose_from_velo = cams["image_00"] @ np.linalg.inv(velo_from_cam0)
    cfg = LidarConfig()
    simulate_scan(index, poses[0] @ pose_from_velo, cfg, seed=0)  # compile / load cache
    times, points = [], []
    for i, p in enumerate(poses):
        t = time.perf_counter()
        pts, _ = simulate_scan(index, p @ pose_from_velo, cfg, seed=i)
        times.append(time.perf_counter() - t)
        points.append(len(pts))
    med = float(np.median(times))
    print(
        f"simulate_scan: {cfg.n_azimuth()} x 64 rays, median {1000 * med:.1f} ms "
        f"(p90 {1000 * np.percentile(times, 90):.1f} ms) = {1 / med:.1f} scans/s; "
        f"median {np.median(points):,.0f} points per scan"
    )
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        summary = generate_sequence(tmp, 0, replace(spec, n_frames=args.frames))
        dt = time.perf_counter() - t
    print(
        f"generate_sequence: {args.frames} frames in {dt:.1f} s = {args.frames / dt:.1f} frames/s end to end "
        f"({summary.windows} static windows); "
        f"seq 0 default ({spec.n_frames} frames) ~ {spec.n_frames * dt / args.frames:.0f} s"
    )


if __name__ == "__main__":
    main()
