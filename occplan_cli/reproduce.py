"""``make reproduce-table1``: the paper's experiment end to end (``python -m occplan_cli.reproduce``).

synth (without KITTI-360) -> render seqs 0, 2, 3 -> train ours, pix2pix, pix2pixhd,
deepfillv2 -> inpaint each test split -> skeletonize and plan OL, GT and every IM -> score ->
results/table1.*, table2.*, figure1.png, figure3.png, README.md.

Every step skips when its artifact is up to date (the input files' hashes and the step's
parameters recorded in the artifact match), so an interrupted run resumes; ``--force``
reruns everything.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import subprocess
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from occplan_cli.common import console
from stages.geometry import BevGeometry
from stages.io import artifacts as A
from stages.metrics.pipeline import score_plans
from stages.models.pipeline import inpaint_file, train_model
from stages.models.registry import DISPLAY, MODELS
from stages.planning.pipeline import plan_file, plan_panels
from stages.render.pipeline import render_sequence
from stages.synth.generate import default_spec, generate_sequence, is_complete
from stages.synth.lidar import LidarConfig
from stages.viz import figure1, plan_figure, write_png

SEQS = (0, 2, 3)
ORDER = ("deepfillv2", "pix2pix", "pix2pixhd", "ours")  # the paper's row order


class Timer:
    def __init__(self) -> None:
        self.rows: list[tuple[str, float, bool]] = []

    def run(self, name: str, fresh: bool, fn: object) -> None:
        t = time.perf_counter()
        if fresh:
            console.print(f"[green]up to date[/] {name}")
        else:
            console.print(f"[bold]run[/] {name}")
            fn()  # type: ignore[operator]
        self.rows.append((name, time.perf_counter() - t, fresh))
        if not fresh:
            console.print(f"  {name}: {time.perf_counter() - t:.1f} s")

    def summary(self) -> str:
        total = sum(s for _, s, _ in self.rows)
        stages: dict[str, float] = {}
        for name, s, _ in self.rows:
            stages[name.split(" ")[0]] = stages.get(name.split(" ")[0], 0.0) + s
        lines = ["| stage | seconds |", "|---|---|"] + [f"| {k} | {v:.0f} |" for k, v in stages.items()]
        lines.append(f"| **total** | **{total:.0f}** |")
        return "\n".join(lines)


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = ""
    try:
        kb = int(next(x for x in Path("/proc/meminfo").read_text().splitlines() if x.startswith("MemTotal")).split()[1])
        mem = f", {kb / 2**20:.0f} GiB RAM"
    except (OSError, StopIteration, ValueError):
        pass
    import torch

    gpu = f", GPU {torch.cuda.get_device_name(0)}" if torch.cuda.is_available() else ", no GPU"
    return f"{cpu}, {os.cpu_count()} cores{mem}{gpu}; Python {platform.python_version()}, torch {torch.__version__}"


def _commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True
        ).stdout
        return out + (" (with uncommitted changes)" if dirty.strip() else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--preset", default="auto", choices=["auto", "quick", "paper"], help="auto: paper with CUDA, else quick"
    )
    ap.add_argument("--kitti360", type=Path, help="a real KITTI-360 root (default: the synthetic town)")
    ap.add_argument("--data", type=Path, default=Path("data"))
    ap.add_argument("--models", type=Path, default=Path("models"))
    ap.add_argument("--results", type=Path, default=Path("results"))
    ap.add_argument("--force", action="store_true")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--device", default="auto")
    # Small configurations (the integration test):
    ap.add_argument("--synth-frames", type=int, help="scans per synthetic sequence (default: the paper's / 10)")
    ap.add_argument("--azimuth-res-deg", type=float, help="synthetic lidar azimuth step")
    ap.add_argument("--size-px", type=int, default=256)
    ap.add_argument("--m-per-px", type=float, default=0.4)
    ap.add_argument("--epochs", type=int, help="override the preset's epochs")
    ap.add_argument("--fps-runs", type=int, default=20, help="single-frame runs timed for the FPS column")
    args = ap.parse_args(argv)
    if args.preset == "auto":
        import torch

        args.preset = "paper" if torch.cuda.is_available() else "quick"
    commit = _commit()  # at the start: the code that runs, even if the tree changes meanwhile
    timer = Timer()
    force = args.force
    geom = BevGeometry(args.size_px, args.m_per_px)
    if args.kitti360 is not None:
        root, source = args.kitti360, "kitti360"
    else:
        root, source = args.data / "synthetic" / "KITTI-360", "synthetic"
        for seq in SEQS:
            spec = default_spec(seq)
            if args.synth_frames:
                spec = replace(spec, n_frames=args.synth_frames)
            if args.azimuth_res_deg:
                spec = replace(spec, lidar=LidarConfig(azimuth_res_deg=args.azimuth_res_deg))
            fresh = is_complete(root, seq) and not force
            timer.run(f"synth seq {seq}", fresh, lambda s=seq, sp=spec: generate_sequence(root, s, sp))
    frames = {}
    for seq in SEQS:
        out = args.data / f"frames_seq{seq:02d}.h5"
        frames[seq] = out
        params = {"seq": seq, "root": str(root), "size_px": geom.size_px, "m_per_px": geom.m_per_px}
        fresh = A.is_up_to_date(out, "occplan.frames", [], params) and not force
        timer.run(f"render seq {seq}", fresh, lambda s=seq, o=out: render_sequence(
            root, s, o, geom=geom, workers=args.workers, force=True, source=source))  # fmt: skip
    files = [frames[s] for s in SEQS]
    model_files = {}
    for name in ORDER:
        out = args.models / f"{name}.h5"
        model_files[name] = out
        params = {"model": name, "preset": args.preset}
        fresh = A.is_up_to_date(out, "occplan.model", files, params) and not force
        if args.epochs is not None and fresh:
            with A.open_artifact(out, "occplan.model") as f:
                fresh = json.loads(f.attrs["params"]).get("epochs") == args.epochs
        fit = functools.partial(
            train_model, name, files, out, preset=args.preset, epochs=args.epochs, device=args.device, force=True,
            run_dir=out.with_name(out.stem + ".run"),
        )  # fmt: skip
        timer.run(f"train {name}", fresh, fit)
    plans = []
    for seq in SEQS:
        fplan = args.data / f"frames_seq{seq:02d}.plan.h5"
        fresh = (
            A.is_up_to_date(fplan, "occplan.plans", [frames[seq]], {"split": "test", "profile": "default"})
            and not force
        )
        timer.run(
            f"plan seq {seq} OL+GT", fresh, lambda s=seq, o=fplan: plan_file(frames[s], o, split="test", force=True)
        )
        plans.append(fplan)
        for name in ORDER:
            maps = args.data / f"{name}_seq{seq:02d}.h5"
            fresh = (
                A.is_up_to_date(maps, "occplan.maps", [frames[seq], model_files[name]], {"split": "test"}) and not force
            )
            inpaint = functools.partial(
                inpaint_file, model_files[name], frames[seq], maps, split="test", device=args.device, force=True,
                fps_runs=args.fps_runs,
            )  # fmt: skip
            timer.run(f"inpaint {name} seq {seq}", fresh, inpaint)
            mplan = args.data / f"{name}_seq{seq:02d}.plan.h5"
            fresh = A.is_up_to_date(mplan, "occplan.plans", [maps], {"profile": "default"}) and not force
            timer.run(f"plan {name} seq {seq}", fresh, lambda m=maps, o=mplan: plan_file(m, o, force=True))
            plans.append(mplan)
    t = time.perf_counter()
    summary = score_plans(plans, args.results, split="test", force=True)
    _figures(args, frames, plans)
    timer.rows.append(("score+figures", time.perf_counter() - t, False))
    table = timer.summary()
    _results_readme(args, source, root, summary.markdown1, table, commit)
    console.print(summary.markdown1)
    console.print(table)


def _figures(args: argparse.Namespace, frames: dict[int, Path], plans: list[Path]) -> None:
    """Figure 1 and Figure 3 for the middle test frame of the first turn seen in seq 0's test split."""
    with A.open_artifact(plans[0], "occplan.plans") as f:
        turn = f["turn_id"][...]
        ids = f["frame"][...]
    rows = np.nonzero(turn >= 0)[0]
    frame = int(ids[rows[len(rows) // 2]] if len(rows) else ids[len(ids) // 2])
    seq0 = [p for p in plans if p.name.endswith("seq00.plan.h5")]
    panels, geom = [], None
    for p in seq0:
        got, geom = plan_panels(p, frame)
        panels += got or []
    order = {"OL": 0, "GT": 1}
    panels.sort(
        key=lambda p: order.get(
            p.name, 2 + [DISPLAY[n] for n in ORDER].index(p.name) if p.name in DISPLAY.values() else 9
        )
    )
    title = f"seq 0 frame {frame} (test split)"
    write_png(str(args.results / "figure3.png"), plan_figure(panels, geom, title, scale=1))
    lidar = next(p for p in panels if p.layer == "lidar")
    ours = next((p for p in panels if p.name == DISPLAY["ours"]), next(p for p in panels if p.layer == "gt"))
    write_png(str(args.results / "figure1.png"), figure1(lidar, ours, geom, title, scale=1))


def _results_readme(args: argparse.Namespace, source: str, root: Path, table1: str, timing: str, commit: str) -> None:
    text = f"""# Results

Produced by `make reproduce-table1` (`python -m occplan_cli.reproduce --preset {args.preset}`); not edited by hand.

* machine: {_machine()}
* preset: {args.preset} (models: {", ".join(MODELS)}); seeds: training seed 0, synthetic towns seeded per sequence
* dataset: {"synthetic town (occplan synth), sequences 0, 2, 3" if source == "synthetic" else f"KITTI-360 at {root}"}
* BEV: {args.size_px} px at {args.m_per_px} m/px; scored on the test split
* commit: {commit}

## Table 1

{table1}
Table 2 (hard / easy): `table2.md`. Also as CSV, JSON and LaTeX; per-frame scores in `score.h5`;
figures: `figure1.png`, `figure3.png`, `figures/turn_*.png`.

## Time per stage

{timing}
"""
    args.results.mkdir(parents=True, exist_ok=True)
    (args.results / "README.md").write_text(text)


if __name__ == "__main__":
    main()
