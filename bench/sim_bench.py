"""Closed-loop step latency: scan + render + inpaint + plan + move, per stage, on this CPU.

Usage: python bench/sim_bench.py [--town 9] [--model models/ours.h5] [--calibration CAL]
       [--episodes 3] [--route-m 150] [--passive-openmp] [--blas-threads 1]

Drives ``--episodes`` episodes of the town in each row (OL; the model's prediction argmax and
risk-aware, with a trained model when given, else an untrained quick Ours, whose inference costs
the same) and prints each stage's median / p95 per step and the share of steps over the 100 ms
budget of a 10 Hz lidar (issue 26: median <= 100 ms on 2 cores), the episode rate (what bounds a
closed-loop run) and the share of CPU time the host stole meanwhile. Also the scene rasters'
one-off cost and the fast scene GT against the exact one in the same process. Run it alone on the
machine.

Like ``occplan sim``, it runs BLAS on one thread (``--blas-threads 2``: the libraries' default
here; the step's BLAS calls are N x 3 by 3 x 3). ``--passive-openmp`` lets idle OpenMP threads
sleep (``OMP_WAIT_POLICY=PASSIVE``, read when a runtime loads, so the baseline is a second run
of this script: alternate the two); it made the model rows' step twice as slow here.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from stages.core.geometry import BevGeometry, ego_from_sensor
from stages.pipelines.sim import FIRST_SCORED_SEED
from stages.planning.online import DriveConfig, OnlinePlanner
from stages.sim.episode import make_episode
from stages.sim.loop import STEP_STAGES, SimConfig, latency_steps_of, run_episode, world_planner
from stages.sim.scene_gt import scene_gt_bev
from stages.sim.sensor import SimSensor
from stages.sim.world import SceneRaster
from stages.synth.generate import sequence_spec, world_from_pose


def _untrained_predictor():  # noqa: ANN202
    from bench.drive_bench import _untrained_predictor as make

    return make()


def cpu_ticks() -> np.ndarray | None:
    """(user+system+..., steal) jiffies of every CPU so far (Linux ``/proc/stat``), or None.

    On a shared virtual machine the host may run someone else on "our" cores: that time is
    *steal*, and a bench that ran with a third of its time stolen timed the neighbours too.
    """
    try:
        with open("/proc/stat") as f:
            fields = [int(v) for v in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    return np.array([sum(fields), fields[7] if len(fields) > 7 else 0], np.int64)


def steal_pct(before: np.ndarray | None, after: np.ndarray | None) -> float:
    """The share of CPU time stolen by the host between two :func:`cpu_ticks` (%; nan off Linux)."""
    if before is None or after is None or after[0] <= before[0]:
        return float("nan")
    d = after - before
    return 100.0 * float(d[1]) / float(d[0])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--town", type=int, default=9)
    ap.add_argument("--model", type=Path)
    ap.add_argument("--calibration", type=Path)
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--route-m", type=float, default=150.0)
    ap.add_argument("--rows", default="OL,OL risk,GT,pred argmax,pred risk", help="the rows to drive, comma-separated")
    ap.add_argument("--scan-memory-s", type=float, default=0.0, help="drive with scan memory (its warp is sensing)")
    ap.add_argument("--passive-openmp", action="store_true", help="OMP_WAIT_POLICY=PASSIVE (idle threads sleep)")
    ap.add_argument(
        "--blas-threads",
        type=int,
        default=1,
        help="numpy's and scipy's BLAS threads (default 1, as occplan sim; 2: the libraries' default here)",
    )
    args = ap.parse_args()
    import os

    if args.passive_openmp:
        os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch and numba load their runtimes

    import torch
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=args.blas_threads, user_api="blas")
    policy = os.environ.get("OMP_WAIT_POLICY", "default (spin, then sleep)")
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, OMP_WAIT_POLICY {policy}, "
        f"BLAS {args.blas_threads} thread(s)"
    )
    t0 = time.perf_counter()
    sensor = SimSensor.of(sequence_spec(args.town))
    t1 = time.perf_counter()
    raster = SceneRaster.of(sensor.town.scene)
    t2 = time.perf_counter()
    print(f"town {args.town}: build {t1 - t0:.2f} s, rasters {t2 - t1:.2f} s (once per run)")
    geom = BevGeometry()
    if args.model is not None:
        from stages.io.artifacts import artifact_geometry
        from stages.pipelines.drive import model_predictor

        predictor, _ = model_predictor(args.model)
        geom = artifact_geometry(args.model)
    else:
        predictor = _untrained_predictor()
    cal = None
    if args.calibration is not None:
        from stages.io.calibration import read_calibration

        cal = read_calibration(args.calibration)[0]
    episodes = [make_episode(sensor.town, s, length_m=args.route_m)
                for s in range(FIRST_SCORED_SEED, FIRST_SCORED_SEED + args.episodes)]  # fmt: skip

    # The scene's GT: the lookup against the exact rasterisation, same poses, same process.
    fast, exact, same = [], [], []
    for ep in episodes[:1]:
        for k in np.linspace(0, len(ep.route.xy) - 1, 5).astype(int):
            pose = world_from_pose(ep.route.xy[k : k + 1], ep.route.heading_rad[k : k + 1])[0]
            wfe = ego_from_sensor(pose @ sensor.pose_from_velo)
            a = time.perf_counter()
            g1 = raster.gt_bev(wfe, geom)
            b = time.perf_counter()
            g2 = scene_gt_bev(sensor.town.scene, wfe, geom)
            c = time.perf_counter()
            fast.append(b - a)
            exact.append(c - b)
            same.append(float(np.mean(g1 == g2)))
    ratio = np.median(exact) / np.median(fast)
    print(f"scene GT at {geom.size_px} px: lookup {1000 * np.median(fast):.1f} ms, exact "
          f"{1000 * np.median(exact):.0f} ms ({ratio:.0f}x), same class {100 * min(same):.2f} % of pixels "
          "(worst)")  # fmt: skip

    rows = {"OL": (DriveConfig(layer="lidar"), None),
            "OL risk": (DriveConfig(layer="lidar", mode="risk"), None),
            "GT": (DriveConfig(layer="gt"), None),
            "pred argmax": (DriveConfig(layer="pred"), predictor),
            "pred risk": (DriveConfig(layer="pred", mode="risk", calibration=cal), predictor)}  # fmt: skip
    print(f"\n{'row':12s} " + " ".join(f"{s:>13s}" for s in STEP_STAGES)
          + "   >100 ms   s/episode  sim s/episode  steal  think p95 (ms)  latency periods")  # fmt: skip
    for name, (cfg, pred) in rows.items():
        if name not in args.rows.split(","):
            continue
        planner = OnlinePlanner(world_planner(cfg, geom), geom, pred)
        ms, wall, simmed = [], 0.0, 0.0
        ticks = cpu_ticks()
        for ep in episodes:
            a = time.perf_counter()
            r = run_episode(ep, sensor, raster, planner, geom, SimConfig(scan_memory_s=args.scan_memory_s),
                            needs_gt=cfg.layer == "gt")  # fmt: skip
            wall += time.perf_counter() - a
            simmed += r.time_s
            ms.append(r.step_ms)
        m = np.concatenate(ms)
        cells = " ".join(
            f"{np.median(m[:, i]):6.1f}/{np.percentile(m[:, i], 95):6.1f}" for i in range(len(STEP_STAGES))
        )
        over = 100 * np.mean(m[:, -1] > 100.0)
        stolen = steal_pct(ticks, cpu_ticks())
        # The car's compute that delays a plan: inpaint + skeleton + plan (the sim's latency).
        think = np.percentile(m[:, [STEP_STAGES.index(k) for k in ("inpaint", "skeleton", "plan")]].sum(axis=1), 95)
        print(f"{name:12s} {cells}   {over:6.1f} %   {wall / len(episodes):8.1f}  {simmed / len(episodes):8.1f}"
              f"  {stolen:4.1f} %  {think:14.1f}  {latency_steps_of(think):15d}")  # fmt: skip
    print(
        "steal: CPU time the host gave to other machines during the row; above a few % the figures "
        "time the neighbours too"
    )


if __name__ == "__main__":
    main()
