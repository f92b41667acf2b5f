"""Scoring benchmark: ``score_plans`` on 10,000 frames x (OL, GT, 4 models).

Usage: python bench/score_bench.py [--frames 10000]

Writes a frames file (GT maps: a road strip on sidewalk, buildings beside it) and synthetic
plan files (GT paths ~60 m at 0.4 m/px = ~75 nodes; other layers are GT paths perturbed, cut
short or failed) with the real writers, then times the whole ``score_plans`` call (reading,
Frechet, AAD, safety against the GT maps, 2,000 bootstrap replicates, tables, figures), and
the safety step alone per frame. Target: < 20 s for 10,000 frames.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from stages.core import labels as L
from stages.core.geometry import BevGeometry
from stages.io import artifacts as A
from stages.io.frames import FRAME_META, write_frames_header
from stages.io.plans import Provenance, create_layered, write_plan_layer
from stages.metrics.safety import footprint_hits, gt_nondrivable
from stages.pipelines.score import score_plans


def _gt_paths(n: int, rng: np.random.Generator) -> list[np.ndarray]:
    out = []
    for _ in range(n):
        k = int(rng.integers(40, 110))
        turn = rng.choice([-1.0, 0.0, 1.0]) * rng.uniform(0, math.pi / 2)
        th = math.pi / 2 + np.linspace(0, turn, k)
        xy = np.cumsum(np.stack([np.cos(th), -np.sin(th)], axis=1) * 2.0, axis=0) + [128, 128]
        out.append(np.column_stack([xy, th]))
    return out


def _meta(frame: np.ndarray) -> dict[str, np.ndarray]:
    n = len(frame)
    hard = frame % 300 < 50  # a turn window every 300 frames
    return {"goal_px": np.zeros((n, 2)), "split": np.full(n, 2), "turn_id": np.where(hard, frame // 300, -1),
            "difficulty": hard.astype(np.uint8), "goal_turn_deg": np.where(hard, 90.0, 0.0),
            "route_s_m": frame.astype(np.float64)}  # fmt: skip


def _write_frames(path: Path, frame: np.ndarray) -> None:
    """A frames file whose GT maps are a 10 m road on sidewalk between buildings."""
    n, geom = len(frame), BevGeometry()
    gt = np.full((256, 256), L.SIDEWALK, np.uint8)
    gt[:, 116:141] = L.ROAD
    gt[:, :90] = L.BUILDING
    with A.create_artifact(path, "occplan.frames", stage="bench", params={}, geometry=geom) as f:
        for name in ("lidar", "gt"):
            ds = A.create_frame_dataset(f, name, n, (256, 256), np.uint8)
            for i in range(n):
                ds[i] = gt if name == "gt" else 0
        no_turns = {k: np.zeros(0, np.int32) for k in ("id", "first_frame", "last_frame")}
        no_turns |= {k: np.zeros(0, np.float32) for k in ("heading_change_deg", "entry_s_m", "exit_s_m")}
        columns = {"pose": np.tile(np.eye(4), (n, 1, 1)), "frame": frame.astype(np.int32),
                   **{k: v.astype(FRAME_META[k]) for k, v in _meta(frame).items()}}  # fmt: skip
        write_frames_header(f, seq=0, source="bench", frames_without_pose=0, frames_without_scan=0, turns=no_turns,
                            columns=columns)  # fmt: skip


def _write(
    path: Path, layers: dict[str, list[np.ndarray]], frame: np.ndarray, model: str, fps: float, frames: Path
) -> None:
    n = len(frame)
    rng = np.random.default_rng(1)
    prov = Provenance(list(layers), str(frames), "bench", A.sha256_file(frames), model, fps)
    with create_layered(path, "occplan.plans", stage="bench", params={}, inputs=[], geometry=BevGeometry(),
                        force=False, frame=frame, meta=_meta(frame), provenance=prov,
                        extra_attrs={"start": np.array([128.0, 128.0, math.pi / 2])}) as f:  # fmt: skip
        for layer, paths in layers.items():
            status = np.array([0 if len(p) else 1 for p in paths])
            write_plan_layer(
                f, layer, paths=paths, status=status, cost_m=np.zeros(n), expansions=np.zeros(n), ms=np.zeros(n),
                local_goal=np.zeros((n, 2)), branch_count=rng.integers(0, 6, n),
            )  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=10_000)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    n = args.frames
    frame = np.arange(n, dtype=np.int32)
    gt = _gt_paths(n, rng)

    def variant(keep: float, noise: float, fail: float) -> list[np.ndarray]:
        out = []
        for p in gt:
            if rng.random() < fail:
                out.append(np.zeros((0, 3)))
                continue
            k = max(2, int(len(p) * rng.uniform(keep, 1.0)))
            q = p[:k].copy()
            q[:, :2] += rng.normal(0, noise, (k, 2))
            out.append(q)
        return out

    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        frames = Path(tmp) / "frames.h5"
        _write_frames(frames, frame)
        files = [Path(tmp) / "frames.plan.h5"]
        _write(files[0], {"lidar": variant(0.3, 2.0, 0.05), "gt": gt}, frame, "", math.nan, frames)
        for k, name in enumerate(["DeepFillv2", "Pix2Pix", "Pix2PixHD", "Ours"]):
            files.append(Path(tmp) / f"{name}.plan.h5")
            _write(files[-1], {"pred": variant(0.5 + 0.1 * k, 1.5 - 0.3 * k, 0.02)}, frame, name, 30.0, frames)
        print(f"wrote a frames file and {len(files)} plan files of {n} frames in {time.perf_counter() - t:.1f} s")
        geom = BevGeometry()
        g = np.full((256, 256), L.SIDEWALK, np.uint8)
        g[:, 116:141] = L.ROAD
        t = time.perf_counter()
        for _ in range(50):
            footprint_hits(gt_nondrivable(g, geom), 2.5)
        print(f"safety: {1000 * (time.perf_counter() - t) / 50:.2f} ms per frame (GT non-drivable + distance map)")
        times = []
        for rep in range(3):
            t = time.perf_counter()
            s = score_plans(files, Path(tmp) / f"out{rep}", split="all")
            times.append(time.perf_counter() - t)
        layers = len(s.scores.table1) - 1
        print(
            f"score_plans: {n} frames x {layers} layers vs GT: "
            f"median {np.median(times):.2f} s of 3 runs (target < 20 s)"
        )
        print(s.markdown1)


if __name__ == "__main__":
    main()
