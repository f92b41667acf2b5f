"""``occplan reproduce`` (``make reproduce-table1``): the paper's experiment end to end.

synth (without KITTI-360) -> render seqs 0, 2, 3 and the held-out sequence -> train every
model -> inpaint each test split (and the held-out sequence), plus the non-learned fill ->
plan OL, GT and every row -> score -> ``results/``: Tables 1 and 2, differences, figures,
the held-out table, and a README naming machine, preset, seeds, data and commit.

Every step calls the function its subcommand calls, and is skipped when it is up to date:
the step's record in ``<data>/reproduce-steps.json`` holds a key (the function, its
arguments and the content hashes of its inputs) and the hash of what it wrote, like make's
timestamps but by content. ``force`` reruns everything.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from occplan_cli.common import console, frames_path, synth_spec
from stages.catalog import FILL_DISPLAY, MODEL_DISPLAY
from stages.io import artifacts as A
from stages.io.parts import run_key

SEQS = (0, 2, 3)
#: The held-out sequence: a town generated from a seed no training sequence uses (synthetic),
#: or a KITTI-360 drive the paper does not train on (real data).
HELDOUT_SEQ = 9
#: Row order of the tables: the paper's, then occplan's floor.
MODEL_ORDER = ("deepfillv2", "pix2pix", "pix2pixhd", "ours")


@dataclass
class ReproduceOptions:
    """What ``occplan reproduce`` was asked (its CLI options)."""

    preset: str = "quick"
    kitti360: Path | None = None
    data: Path = Path("data")
    models: Path = Path("models")
    results: Path = Path("results")
    force: bool = False
    workers: int = 2
    device: str = "auto"
    synth_frames: int | None = None
    heldout_frames: int | None = None
    azimuth_res_deg: float | None = None
    size_px: int = 256
    m_per_px: float = 0.4
    epochs: int | None = None
    fps_runs: int = 20


@dataclass
class Steps:
    """Runs a step unless its record says it is up to date; times every step."""

    memo_path: Path
    force: bool
    timings: list[tuple[str, float, bool]] = field(default_factory=list)

    def __post_init__(self) -> None:
        try:
            self.memo = json.loads(self.memo_path.read_text())
        except (OSError, ValueError):
            self.memo = {}

    def _hash(self, path: Path) -> str | None:
        if path.is_dir() or not path.exists():
            return None
        return A.sha256_file(path)

    def run(self, name: str, target: Path, fn: Callable[..., object], inputs: list[Path], **kwargs: object) -> None:
        """``fn(**kwargs)`` writes ``target`` from ``inputs``; skipped when ``target`` is what the
        same call on the same inputs wrote before."""
        key = run_key({"fn": f"{fn.__module__}.{fn.__qualname__}", "kwargs": kwargs,
                       "inputs": [self._hash(Path(p)) for p in inputs]})  # fmt: skip
        record = self.memo.get(str(target))
        fresh = not self.force and record is not None and record == {"key": key, "sha256": self._hash(target)}
        t = time.perf_counter()
        if fresh:
            console.print(f"[green]up to date[/] {name}")
        else:
            console.print(f"[bold]run[/] {name}")
            fn(**kwargs)
            self.memo[str(target)] = {"key": key, "sha256": self._hash(target)}
            self.memo_path.parent.mkdir(parents=True, exist_ok=True)
            tmp = self.memo_path.with_name(self.memo_path.name + ".partial")
            tmp.write_text(json.dumps(self.memo, indent=1, sort_keys=True))
            os.replace(tmp, self.memo_path)
            console.print(f"  {name}: {time.perf_counter() - t:.1f} s")
        self.timings.append((name, time.perf_counter() - t, fresh))

    def table(self) -> str:
        stages: dict[str, float] = {}
        for name, seconds, _ in self.timings:
            stages[name.split(" ")[0]] = stages.get(name.split(" ")[0], 0.0) + seconds
        lines = ["| stage | seconds |", "|---|---|"] + [f"| {k} | {v:.0f} |" for k, v in stages.items()]
        lines.append(f"| **total** | **{sum(stages.values()):.0f}** |")
        return "\n".join(lines)


def run_reproduce(opts: ReproduceOptions) -> None:
    """The whole experiment (see the module docstring)."""
    from stages.fill import fill_file
    from stages.geometry import BevGeometry
    from stages.metrics.pipeline import score_plans
    from stages.models.pipeline import inpaint_file, train_model
    from stages.planning.pipeline import plan_file
    from stages.render.pipeline import render_sequence
    from stages.synth.generate import generate_sequence, marker_path

    commit = _commit()  # at the start: the code that runs, even if the tree changes meanwhile
    steps = Steps(opts.data / "reproduce-steps.json", opts.force)
    geom = BevGeometry(opts.size_px, opts.m_per_px)
    seqs = (*SEQS, HELDOUT_SEQ)
    if opts.kitti360 is not None:
        root, source = opts.kitti360, "kitti360"
    else:
        root, source = opts.data / "synthetic" / "KITTI-360", "synthetic"
        for seq in seqs:
            n = opts.heldout_frames if seq == HELDOUT_SEQ else opts.synth_frames
            spec = synth_spec(seq, frames=n, azimuth_res_deg=opts.azimuth_res_deg)
            steps.run(f"synth seq {seq}", marker_path(root, seq), generate_sequence, [], root=root, seq=seq, spec=spec)
    frames = {seq: frames_path(seq, opts.data) for seq in seqs}
    for seq in seqs:
        marker = [] if source == "kitti360" else [marker_path(root, seq)]
        steps.run(f"render seq {seq}", frames[seq], render_sequence, marker, root=root, seq=seq, out=frames[seq],
                  geom=geom, workers=opts.workers, force=True, source=source)  # fmt: skip
    train_files = [frames[s] for s in SEQS]
    model_files = {name: opts.models / f"{name}.h5" for name in MODEL_ORDER}
    for name, out in model_files.items():
        steps.run(f"train {name}", out, train_model, train_files, model_name=name, frames_files=train_files, out=out,
                  preset=opts.preset, epochs=opts.epochs, device=opts.device, force=True,
                  run_dir=out.with_name(out.stem + ".run"))  # fmt: skip
    plans: dict[int, list[Path]] = {}
    for seq in seqs:
        split = "all" if seq == HELDOUT_SEQ else "test"
        own = opts.data / f"frames_seq{seq:02d}.plan.h5"
        steps.run(f"plan seq {seq} OL+GT", own, plan_file, [frames[seq]], map_file=frames[seq], out=own,
                  split=split, force=True)  # fmt: skip
        plans[seq] = [own]
        rows = [(name, model_files[name]) for name in MODEL_ORDER] + [(fill, None) for fill in FILL_DISPLAY]
        for name, model in rows:
            maps = opts.data / f"{name}_seq{seq:02d}.h5"
            if model is not None:
                steps.run(f"inpaint {name} seq {seq}", maps, inpaint_file, [model, frames[seq]], model_file=model,
                          frames_file=frames[seq], out=maps, split=split, device=opts.device, force=True,
                          fps_runs=opts.fps_runs)  # fmt: skip
            else:
                steps.run(f"inpaint {name} seq {seq}", maps, fill_file, [frames[seq]], frames_file=frames[seq],
                          out=maps, method=name, split=split, force=True)  # fmt: skip
            mplan = opts.data / f"{name}_seq{seq:02d}.plan.h5"
            steps.run(f"plan {name} seq {seq}", mplan, plan_file, [maps], map_file=maps, out=mplan, force=True)
            plans[seq].append(mplan)
    t = time.perf_counter()
    main = score_plans(sum((plans[s] for s in SEQS), []), opts.results, split="test", force=True)
    held = score_plans(plans[HELDOUT_SEQ], opts.results, split="all", force=True, name="heldout")
    _figures(opts.results, plans[SEQS[0]])
    steps.timings.append(("score+figures", time.perf_counter() - t, False))
    _results_readme(opts, source, root, main, held, steps.table(), commit)
    console.print(main.markdown1)
    console.print(steps.table())


def _figures(results: Path, plans_seq0: list[Path]) -> None:
    """Figures 1 and 3 for the middle frame of the first turn window in seq 0's test split."""
    import numpy as np

    from stages.figures import plan_picture
    from stages.planning.pipeline import open_plans
    from stages.viz import write_png

    with open_plans(plans_seq0[0]) as f:
        turn, ids = f["turn_id"][...], f["frame"][...]
    first = np.nonzero(turn == turn[turn >= 0].min())[0] if (turn >= 0).any() else np.arange(len(ids))
    frame = int(ids[first[len(first) // 2]])
    title = f"seq 0 frame {frame} (test split)"
    write_png(str(results / "figure3.png"), plan_picture(plans_seq0, frame, title, scale=1, figure=3))
    ours = [p for p in plans_seq0 if p.name.startswith("ours_")]
    write_png(str(results / "figure1.png"), plan_picture(plans_seq0[:1] + ours, frame, title, scale=1, figure=1))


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


def _differences_text(summary: object, label: str) -> str:
    """Sentences naming the differences to the reference row whose intervals exclude 0."""
    from stages.metrics.registry import BY_KEY

    scores = summary.scores  # type: ignore[attr-defined]
    if not scores.reference:
        return ""
    lines = []
    for row, diffs in scores.differences.items():
        outside = [f"{BY_KEY[k].name} {d.value:+.2f} [{d.low:+.2f}, {d.high:+.2f}]" for k, d in diffs.items()
                   if d.outside_interval]  # fmt: skip
        inside = [BY_KEY[k].name for k, d in diffs.items() if not d.outside_interval]
        lines.append(f"* {row} - {scores.reference} ({label}): outside the interval: "
                     f"{'; '.join(outside) or 'none'}; within it: {', '.join(inside) or 'none'}.")  # fmt: skip
    return "\n".join(lines)


def _results_readme(
    opts: ReproduceOptions, source: str, root: Path, main: object, held: object, timing: str, commit: str
) -> None:
    c = main.scores.counts  # type: ignore[attr-defined]
    h = held.scores.counts  # type: ignore[attr-defined]
    data = "synthetic town (occplan synth)" if source == "synthetic" else f"KITTI-360 at {root}"
    text = f"""# Results

Produced by `make reproduce-table1` (`occplan reproduce --preset {opts.preset}`); not edited by hand.

* machine: {_machine()}
* preset: {opts.preset} (models: {", ".join(MODEL_DISPLAY)}; floor: {", ".join(FILL_DISPLAY.values())});
  seeds: training seed 0, synthetic towns seeded per sequence
* dataset: {data}, sequences {", ".join(map(str, SEQS))} (test split: {c["frames"]} frames, {c["turn_events"]} turn
  events); held-out sequence {HELDOUT_SEQ} (every frame: {h["frames"]} frames, {h["turn_events"]} turn events)
* BEV: {opts.size_px} px at {opts.m_per_px} m/px
* commit: {commit}

## Table 1 (test split of seqs {", ".join(map(str, SEQS))})

{main.markdown1}
Table 2 (hard / easy): `table2.md`. Paired differences with intervals: `differences.md`. Also as
CSV, JSON and LaTeX; per-frame scores in `score.h5`; figures: `figure1.png`, `figure3.png`,
`figures/turn_*.png`. The held-out sequence: `heldout.md` (and `heldout.table1.*` ...).

## Which differences the intervals support

{_differences_text(main, "test split")}
{_differences_text(held, "held-out sequence")}

## Time per stage

{timing}
"""
    opts.results.mkdir(parents=True, exist_ok=True)
    (opts.results / "README.md").write_text(text)
