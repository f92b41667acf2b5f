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
#: Closed-loop drives over the test splits: (row, layer, model, planner mode).
DRIVES = (("OL", "lidar", None, "argmax"), ("GT", "gt", None, "argmax"), ("Ours", "pred", "ours", "argmax"),
          ("Ours, probability-aware", "pred", "ours", "prob"))  # fmt: skip


def drive_frames_file(frames_file: Path, out: Path, *, layer: str, mode: str, model_file: Path | None,
                      split: str = "test", device: str = "auto", first: int | None = None, last: int | None = None,
                      video: Path | None = None, still: Path | None = None) -> None:  # fmt: skip
    """One ``occplan drive`` run (what the subcommand does), with plain arguments the step memo
    can record."""
    from stages.drive.online import DriveConfig
    from stages.drive.pipeline import drive_file, model_predictor
    from stages.drive.video import DriveVideo
    from stages.viz import write_png

    predictor, row = model_predictor(model_file, device) if model_file else (None, {"lidar": "OL", "gt": "GT"}[layer])
    writer = DriveVideo(video) if video is not None else None
    drive_file(frames_file, out, DriveConfig(layer=layer, mode=mode), predictor=predictor, row=row, split=split,
               first=first, last=last, force=True, on_frame=writer.add if writer else None)  # fmt: skip
    if writer is not None:
        writer.close()
        if still is not None and writer.still is not None:
            still.parent.mkdir(parents=True, exist_ok=True)
            write_png(str(still), writer.still)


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
    #: Seeds of ours and the best baseline in the ablations (seed 0 is the tables').
    seeds: int = 3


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

    def run(self, name: str, target: Path, fn: Callable[..., object], inputs: list[Path], *,
            identity: object = None, call_options: dict | None = None, **kwargs: object) -> None:  # fmt: skip
        """``fn(**kwargs)`` writes ``target`` from ``inputs``; skipped when ``target`` is what the
        same call on the same inputs wrote before.

        ``identity`` is what the call resolves to beyond its arguments (a training's model and
        schedule configs, code defaults filled in): when it changes, the step reruns, though no
        argument did. A record written before identities were kept is trusted once and takes
        the current identity. ``call_options`` change how the step runs, not what it writes
        (e.g. continue an interrupted training): they are passed to ``fn`` but are not in the key.
        """
        key = run_key({"fn": f"{fn.__module__}.{fn.__qualname__}", "kwargs": kwargs,
                       "inputs": [self._hash(Path(p)) for p in inputs]})  # fmt: skip
        ident = None if identity is None else run_key({"identity": identity})
        record = self.memo.get(str(target)) or {}
        fresh = (not self.force and (record.get("key"), record.get("sha256")) == (key, self._hash(target))
                 and record.get("identity", ident) == ident)  # fmt: skip
        t = time.perf_counter()
        if fresh:
            console.print(f"[green]up to date[/] {name}")
            if record.get("identity") != ident:
                self._save(target, {**record, "identity": ident})
        else:
            console.print(f"[bold]run[/] {name}")
            fn(**kwargs, **(call_options or {}))
            record = {"key": key, "sha256": self._hash(target), "seconds": time.perf_counter() - t}
            self._save(target, record if ident is None else {**record, "identity": ident})
            console.print(f"  {name}: {time.perf_counter() - t:.1f} s")
        # A step found up to date reports what it took when it ran (recorded in the memo).
        self.timings.append((name, float(record.get("seconds", time.perf_counter() - t)), fresh))

    def _save(self, target: Path, record: dict) -> None:
        self.memo[str(target)] = record
        self.memo_path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.memo_path.with_name(self.memo_path.name + ".partial")
        tmp.write_text(json.dumps(self.memo, indent=1, sort_keys=True))
        os.replace(tmp, self.memo_path)

    def table(self) -> str:
        """Seconds per stage (what each step took when it ran, whichever invocation ran it)."""
        stages: dict[str, float] = {}
        for name, seconds, _ in self.timings:
            stages[name.split(" ")[0]] = stages.get(name.split(" ")[0], 0.0) + seconds
        lines = ["| stage | seconds |", "|---|---|"] + [f"| {k} | {v:.0f} |" for k, v in stages.items()]
        lines.append(f"| **total** | **{sum(stages.values()):.0f}** |")
        reused = sum(fresh for *_, fresh in self.timings)
        if reused:
            lines.append(f"\n{reused} of {len(self.timings)} steps were up to date in this invocation; their "
                         "times are those of the invocation that ran them.")  # fmt: skip
        return "\n".join(lines)


def resume_interrupted(opts: ReproduceOptions) -> dict:
    """How a training step runs: a rerun after an interruption continues the run's checkpoint
    (the same result, bit for bit on CPU), unless ``--force`` asked to start everything over."""
    return {"continue_same_run": not opts.force}


def training_identity(model: str, preset: str, overrides: dict | None = None) -> dict:
    """The resolved model and schedule configs of a training (code defaults included), for the
    step memo: a new default of ``OursConfig`` must retrain, though no argument changed."""
    from dataclasses import asdict

    from stages.models.registry import PRESETS, model_config

    return {"model": asdict(model_config(model, preset, **(overrides or {}))), "train": asdict(PRESETS[preset].train)}


@dataclass
class Prepared:
    """What every target of ``occplan reproduce`` starts from: frames and the trained models."""

    steps: Steps
    commit: str
    source: str
    root: Path
    frames: dict[int, Path]
    train_files: list[Path]
    model_files: dict[str, Path]


def prepare(opts: ReproduceOptions) -> Prepared:
    """synth (without KITTI-360) -> render every sequence -> train every model of the tables."""
    from stages.geometry import BevGeometry
    from stages.models.pipeline import train_model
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
                  run_dir=out.with_name(out.stem + ".run"), identity=training_identity(name, opts.preset),
                  call_options=resume_interrupted(opts))  # fmt: skip
    return Prepared(steps, commit, source, root, frames, train_files, model_files)


def plan_own_layers(p: Prepared, opts: ReproduceOptions, seq: int, split: str) -> Path:
    """OL and GT plans of one sequence's ``split`` (the file every row is scored against)."""
    from stages.planning.pipeline import plan_file

    own = opts.data / f"frames_seq{seq:02d}.plan.h5"
    p.steps.run(f"plan seq {seq} OL+GT", own, plan_file, [p.frames[seq]], map_file=p.frames[seq], out=own,
                split=split, force=True, workers=opts.workers)  # fmt: skip
    return own


def plan_model_row(
    p: Prepared, opts: ReproduceOptions, seq: int, key: str, model: Path | None, split: str, row: str | None = None
) -> tuple[Path, Path]:
    """Maps of one row on one sequence (a model's inpainting, or the fill ``key`` when ``model``
    is None) and their plans; ``row`` renames a model's row (ablations, seeds)."""
    from stages.fill import fill_file
    from stages.models.pipeline import inpaint_file

    maps = opts.data / f"{key}_seq{seq:02d}.h5"
    frames = p.frames[seq]
    if model is not None:
        extra = {"row": row} if row is not None else {}  # the table rows' step keys stay as they were
        p.steps.run(f"inpaint {key} seq {seq}", maps, inpaint_file, [model, frames], model_file=model,
                    frames_file=frames, out=maps, split=split, device=opts.device, force=True,
                    fps_runs=opts.fps_runs, **extra)  # fmt: skip
    else:
        p.steps.run(f"inpaint {key} seq {seq}", maps, fill_file, [frames], frames_file=frames, out=maps,
                    method=key, split=split, force=True)  # fmt: skip
    return maps, plan_maps(p, opts, seq, key, maps)


def plan_maps(p: Prepared, opts: ReproduceOptions, seq: int, key: str, maps: Path) -> Path:
    """The plans of one maps file."""
    from stages.planning.pipeline import plan_file

    mplan = opts.data / f"{key}_seq{seq:02d}.plan.h5"
    p.steps.run(f"plan {key} seq {seq}", mplan, plan_file, [maps], map_file=maps, out=mplan, force=True,
                workers=opts.workers)  # fmt: skip
    return mplan


def run_reproduce(opts: ReproduceOptions) -> None:
    """The whole experiment (see the module docstring)."""
    from stages.metrics.pipeline import score_plans

    p = prepare(opts)
    steps, frames, model_files = p.steps, p.frames, p.model_files
    plans: dict[int, list[Path]] = {}
    for seq in (*SEQS, HELDOUT_SEQ):
        split = "all" if seq == HELDOUT_SEQ else "test"
        plans[seq] = [plan_own_layers(p, opts, seq, split)]
        rows = [(name, model_files[name]) for name in MODEL_ORDER] + [(fill, None) for fill in FILL_DISPLAY]
        for name, model in rows:
            plans[seq].append(plan_model_row(p, opts, seq, name, model, split)[1])
    drives: dict[str, list[Path]] = {}
    for row, layer, model, mode in DRIVES:
        key = row.split(",")[0].lower() + ("_prob" if mode == "prob" else "")
        for seq in SEQS:
            out = opts.data / f"drive_{key}_seq{seq:02d}.h5"
            model_file = model_files[model] if model else None
            inputs = [frames[seq]] + ([model_file] if model_file else [])
            steps.run(f"drive {row} seq {seq}", out, drive_frames_file, inputs, frames_file=frames[seq], out=out,
                      layer=layer, mode=mode, model_file=model_file, device=opts.device)  # fmt: skip
            drives.setdefault(f"{row} ({mode})", []).append(out)
    _drive_video(steps, opts, frames[SEQS[0]], model_files["ours"])
    t = time.perf_counter()
    main = score_plans(sum((plans[s] for s in SEQS), []), opts.results, split="test", force=True)
    held = score_plans(plans[HELDOUT_SEQ], opts.results, split="all", force=True, name="heldout")
    _figures(opts.results, plans[SEQS[0]])
    drive_md = _drive_results(opts.results, drives)
    town_md = _town_statistics(opts.results, frames)
    steps.timings.append(("score+figures", time.perf_counter() - t, False))
    _results_readme(opts, p.source, p.root, main, held, drive_md, town_md, steps.table(), p.commit)
    console.print(main.markdown1)
    console.print(drive_md)
    console.print(steps.table())


def _drive_video(steps: Steps, opts: ReproduceOptions, frames_file: Path, ours: Path) -> None:
    """A video of the probability-aware Ours drive through the first turn window of seq 0's test
    split (and a still for the README)."""
    from stages.io.frames import open_frames

    with open_frames(frames_file) as f:
        ids, turn, split = f["frame"][...], f["turn_id"][...], f["split"][...]
    test_turn = ids[(split == 2) & (turn >= 0)]
    if not len(test_turn):
        return
    first_turn = turn[(split == 2) & (turn >= 0)][0]
    window = ids[(split == 2) & (turn == first_turn)]
    first, last = int(window.min()) - 20, int(window.max()) + 25
    out = opts.data / "drive_video_seq00.h5"
    steps.run("drive video seq 0", out, drive_frames_file, [frames_file, ours], frames_file=frames_file, out=out,
              layer="pred", mode="prob", model_file=ours, split="test", device=opts.device, first=first,
              last=last, video=opts.results / "drive.mp4", still=opts.results / "drive_frame.png")  # fmt: skip


#: Drives compared pairwise on the same frames in ``results/drive.md``: (name, base row, other row).
DRIVE_DIFFERENCES = (
    ("Ours probability-aware - Ours argmax", "Ours (argmax)", "Ours, probability-aware (prob)"),
    ("Ours argmax - OL", "OL (argmax)", "Ours (argmax)"),
)


def _drive_results(results: Path, drives: dict[str, list[Path]]) -> str:
    """``results/drive.md`` and ``drive.json``: the closed-loop table, every test split pooled, and
    the paired differences of :data:`DRIVE_DIFFERENCES`."""
    import json

    from stages.drive.metrics import paired_difference, summarise
    from stages.drive.pipeline import drive_differences_table, drive_table, read_drive_frames
    from stages.metrics.tables import finite_or_none

    frames = {name: read_drive_frames(files) for name, files in drives.items()}
    rows = {name: summarise(d) for name, d in frames.items()}
    diffs = {name: paired_difference(frames[a], frames[b]) for name, a, b in DRIVE_DIFFERENCES}
    md = (f"Closed-loop drives over the test splits of seqs {', '.join(map(str, SEQS))} (`occplan drive`); "
          "± = half the 95 % interval (commitment: over turn events; safety: over turn events and location "
          "chunks).\n\n" + drive_table(rows) + "\nPaired differences on the same frames and turn events "
          "(both drives resampled with the same draws; 95 % interval in brackets, bold where it excludes "
          "0):\n\n" + drive_differences_table(diffs))  # fmt: skip
    (results / "drive.md").write_text(md)
    (results / "drive.json").write_text(json.dumps(finite_or_none({**rows, "differences": diffs}), indent=1))
    return md


def _town_statistics(results: Path, frames: dict[int, Path]) -> str:
    """``results/town_stats.md``: the class fractions of each sequence next to real KITTI-360."""
    from stages.render.stats import BANDS, GROUPS, KITTI360_SEQ0, frames_statistics

    cols = {seq: frames_statistics(path, every=10)[0] for seq, path in frames.items()}
    lines = ["| layer | class | KITTI-360 seq 0 | band | " + " | ".join(f"seq {s}" for s in cols) + " |",
             "|---|---|---|---|" + "---|" * len(cols)]  # fmt: skip
    for layer in ("gt", "lidar"):
        for group in GROUPS:
            ref, band = KITTI360_SEQ0.get((layer, group)), BANDS.get((layer, group))
            cells = [f"{cols[s][layer][group]:.3f}" for s in cols]
            ref_text = "" if ref is None else f"{ref:.3f}"
            band_text = "" if band is None else f"{band[0]:.3f}-{band[1]:.3f}"
            name = "GT" if layer == "gt" else "OL"
            lines.append(f"| {name} | {group} | {ref_text} | {band_text} | " + " | ".join(cells) + " |")
    md = ("Class fractions of the BEV windows (every 10th frame), as `occplan stats` prints them.\n\n"
          + "\n".join(lines) + "\n")  # fmt: skip
    (results / "town_stats.md").write_text(md)
    return md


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
    opts: ReproduceOptions,
    source: str,
    root: Path,
    main: object,
    held: object,
    drive_md: str,
    town_md: str,
    timing: str,
    commit: str,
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

## Closed loop (`drive.md`)

{drive_md}
A video of the probability-aware drive through the first test turn of seq 0: `drive.mp4`
(still: `drive_frame.png`).

## The synthetic town against real KITTI-360 (`town_stats.md`)

{town_md}
## Time per stage

{timing}
"""
    opts.results.mkdir(parents=True, exist_ok=True)
    (opts.results / "README.md").write_text(text)
