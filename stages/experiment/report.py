"""The Markdown an experiment writes besides the tables: ``results/README.md``, ``drive.md``,
``town_stats.md``, ``ablations.md``, the paper's figures, and the run's provenance (machine,
commit). Values with intervals are written by :mod:`stages.metrics.formatting`, as everywhere.
"""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
from dataclasses import dataclass
from pathlib import Path

from stages.core.catalog import FILL_DISPLAY
from stages.core.stats import Estimate
from stages.experiment.spec import PAPER, Experiment, RunOptions, Variant
from stages.metrics.formatting import value_interval, value_pm
from stages.pipelines.score import ScoreSummary


@dataclass(frozen=True)
class TrainedRow:
    """A trained row of the ablation tables: its name, model file and registered model."""

    row: str
    file: Path
    model: str


def machine() -> str:
    """CPU, cores, memory, GPU, Python and torch of this machine, in one line."""
    import torch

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
    gpu = f", GPU {torch.cuda.get_device_name(0)}" if torch.cuda.is_available() else ", no GPU"
    return f"{cpu}, {os.cpu_count()} cores{mem}{gpu}; Python {platform.python_version()}, torch {torch.__version__}"


def commit() -> str:
    """The commit of the code that runs (the checkout this package lies in, wherever the command
    runs), marked when it has uncommitted changes ("unknown" outside git)."""
    code = Path(__file__).resolve().parents[2]
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True,
                             cwd=code).stdout.strip()  # fmt: skip
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True, cwd=code
        ).stdout
        return out + (" (with uncommitted changes)" if dirty.strip() else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def figures(results: Path, plans_seq0: list[Path], spec: Experiment) -> None:
    """Figures 1 and 3 for the middle frame of the first turn window of Table 1's first sequence
    (``plans_seq0``: its plan files)."""
    import numpy as np

    from stages.io.plans import plan_frames
    from stages.pipelines.figures import plan_picture
    from stages.viz import write_png

    ids, turn = plan_frames(plans_seq0[0])
    first = np.nonzero(turn == turn[turn >= 0].min())[0] if (turn >= 0).any() else np.arange(len(ids))
    frame = int(ids[first[len(first) // 2]])
    where = "every frame" if spec.score_split == "all" else f"{spec.score_split} split"
    title = f"seq {spec.table_sequences[0]} frame {frame} ({where})"
    write_png(str(results / "figure3.png"), plan_picture(plans_seq0, frame, title, scale=1, figure=3))
    ours = [p for p in plans_seq0 if p.name.startswith("ours_")]
    write_png(str(results / "figure1.png"), plan_picture(plans_seq0[:1] + ours, frame, title, scale=1, figure=1))


def drive_results(results: Path, drives: dict[str, list[Path]], spec: Experiment) -> str:
    """``drive.md`` and ``drive.json``: the log-replay table, Table 1's frames pooled, and the
    paired differences of the spec's ``drive_differences``."""
    from stages.drive.metrics import paired_difference, summarise
    from stages.metrics.tables import finite_or_none
    from stages.pipelines.drive import drive_differences_table, drive_table, read_drive_frames

    frames = {name: read_drive_frames(files) for name, files in drives.items()}
    rows = {name: summarise(d) for name, d in frames.items()}
    diffs = {name: paired_difference(frames[a], frames[b]) for name, a, b in spec.drive_differences}
    md = (f"Log replays over the {spec.table_frames_text} (`occplan drive`: the car follows the recorded "
          "route whatever it plans); ± = half the 95 % interval (commitment: over turn events; safety: over "
          "turn events and location chunks). Commitment is safe commitment, as `occplan score`'s frames planned "
          "ahead count it (docs/drive.md).\n\n" + drive_table(rows) + "\nPaired differences on the same "
          "frames and turn events (both drives resampled with the same draws; 95 % interval in brackets, bold "
          "where it excludes 0):\n\n" + drive_differences_table(diffs))  # fmt: skip
    (results / "drive.md").write_text(md)
    doc = {**{k: v.as_json() for k, v in rows.items()},
           "differences": {k: {m: e.as_json() for m, e in d.items()} for k, d in diffs.items()}}  # fmt: skip
    (results / "drive.json").write_text(json.dumps(finite_or_none(doc), indent=1))
    return md


def town_statistics(results: Path, frames: dict[int, Path]) -> str:
    """``town_stats.md``: the class fractions of each sequence next to real KITTI-360."""
    from stages.pipelines.render import frames_statistics
    from stages.render.stats import statistics_rows

    cols = {seq: frames_statistics(path, every=10)[0] for seq, path in frames.items()}
    lines = ["| layer | class | KITTI-360 seq 0 | band | " + " | ".join(f"seq {s}" for s in cols) + " |",
             "|---|---|---|---|" + "---|" * len(cols)]  # fmt: skip
    per_seq = {seq: statistics_rows(f, with_other=False) for seq, f in cols.items()}
    for i, r in enumerate(next(iter(per_seq.values()))):
        cells = " | ".join(f"{per_seq[s][i].fraction:.3f}" for s in cols)
        lines.append(f"| {r.layer_name} | {r.group} | {r.reference_text} | {r.band_text} | {cells} |")
    md = ("Class fractions of the BEV windows (every 10th frame), as `occplan stats` prints them.\n\n"
          + "\n".join(lines) + "\n")  # fmt: skip
    (results / "town_stats.md").write_text(md)
    return md


def reliability_results(results: Path, checks: dict[str, Path]) -> str:
    """``reliability.md`` and ``reliability.png``: how calibrated each model's road probability
    is on the test splits, raw and under its calibration fitted on val."""
    from stages.core.calibration import band_labels
    from stages.io.calibration import read_reliability
    from stages.models.registry import display_name
    from stages.pipelines.figures import reliability_figure
    from stages.viz import write_png

    read = {display_name(k): read_reliability(f) for k, f in checks.items()}
    bands = band_labels()
    header = ["model", *[f"pixel ECE {b}" for b in bands], "pixel ECE, all unseen", "box ECE", "boxes off road (%)"]
    rows = []
    for name, (c, _) in read.items():
        cells = [f"{r:.3f} → {a:.3f}" for r, a in zip(c.band_ece_raw, c.band_ece_calibrated, strict=True)]
        cells += [f"{c.pixel_raw.ece:.3f} → {c.pixel_calibrated.ece:.3f}",
                  f"{c.box_raw.ece:.3f} → {c.box_calibrated.ece:.3f}", f"{c.box_off_road_pct:.1f}"]  # fmt: skip
        rows.append([name, *cells])
    any_check = next(iter(read.values()))[0]
    md = ("Expected calibration error (ECE) of each model's road probability on the test splits, raw → "
          "calibrated (temperatures per band of distance to the scan and the box map, fitted by "
          "`occplan calibrate` on the val splits; `occplan reliability`). Pixels: unseen by the "
          f"scan, known to GT ({any_check.pixel_raw.total:,} for each model). Boxes: poses on the model's "
          "drivable set, outcome = the car's box leaves GT's road by more than 0.3 m "
          f"({any_check.boxes:,} for the first model). Diagrams: `reliability.png`.\n\n"
          + _markdown_table(header, rows) + "\n")  # fmt: skip
    (results / "reliability.md").write_text(md)
    write_png(str(results / "reliability.png"), reliability_figure({n: c for n, (c, _) in read.items()}))
    return md


def _differences_text(summary: ScoreSummary, label: str) -> str:
    """Sentences naming the differences to the reference row whose intervals exclude 0."""
    from stages.metrics.registry import BY_KEY

    scores = summary.scores
    if not scores.reference:
        return ""
    lines = []
    for row, diffs in scores.differences.items():
        outside = [f"{BY_KEY[k].name} {value_interval(d.value, d.low, d.high)}" for k, d in diffs.items()
                   if d.outside_interval]  # fmt: skip
        inside = [BY_KEY[k].name for k, d in diffs.items() if not d.outside_interval]
        lines.append(f"* {row} - {scores.reference} ({label}): outside the interval: "
                     f"{'; '.join(outside) or 'none'}; within it: {', '.join(inside) or 'none'}.")  # fmt: skip
    return "\n".join(lines)


def _manifest_sha(weights_dir: Path) -> str:
    from stages.io.artifacts import sha256_file
    from stages.pipelines.release import MANIFEST

    return sha256_file(weights_dir / MANIFEST)


def results_readme(
    results: Path, opts: RunOptions, spec: Experiment, source: str, root: Path, main: ScoreSummary,
    held: ScoreSummary | None, drive_md: str, town_md: str, timing: str, commit_text: str, models: list[str],
    old_mask: ScoreSummary | None = None, reliability_md: str = "",
) -> None:  # fmt: skip
    """``results/README.md``: what produced the results, Table 1, what the intervals support, and
    (with ``old_mask``) Table 1 again under the planner's mask before issue 24."""
    from stages.models.registry import display_name

    c = main.scores.counts
    data = {"synthetic": "synthetic town (occplan synth)", "semantickitti": f"SemanticKITTI at {root}"}.get(
        source, f"KITTI-360 at {root}"
    )
    seqs = ", ".join(map(str, spec.sequences))
    scored = spec.table_frames_text
    model_rows = ", ".join(display_name(m) for m in models)
    fill_rows = ", ".join(FILL_DISPLAY[f] for f in spec.fills)
    held_line = ""
    if held is not None:
        h = held.scores.counts
        held_line = (f"; held-out sequence {spec.heldout} (every frame: {h['frames']} frames, {h['turn_events']} "
                     "turn events)")  # fmt: skip
    held_files = " The held-out sequence: `heldout.md` (and `heldout.table1.*` ...)." if held is not None else ""
    if opts.from_weights is not None:
        how = (f"`make reproduce-table1 FROM={opts.from_weights}` (`occplan reproduce --preset {opts.preset} "
               f"--from-weights {opts.from_weights}`)")  # fmt: skip
        sha = _manifest_sha(opts.from_weights)[:16]
        weights_line = (f"\n* models: the released generators and calibrations of `{opts.from_weights}/` "
                        f"(manifest SHA-256 {sha}; `make weights` trained them)")  # fmt: skip
    else:
        how = f"`make reproduce-table1` (`occplan reproduce --preset {opts.preset}`)"
        weights_line = "\n* models: trained by this run, inpainting with their released generators (`models/released/`)"
    text = f"""# Results

Produced by {how}; not edited by hand.

* machine: {machine()}
* preset: {opts.preset} (models: {model_rows}; floor: {fill_rows});
  seeds: training seed 0, synthetic towns seeded per sequence
* dataset: {data}, trained on sequences {seqs}; Table 1 on the {scored}: {c["frames"]} frames,
  {c["turn_events"]} turn events{held_line}
* BEV: {opts.size_px} px at {opts.m_per_px} m/px
* commit: {commit_text}{weights_line}

## Table 1 ({scored})

{main.markdown1}
Table 2 (hard / easy): `table2.md`. Paired differences with intervals: `differences.md`. Also as
CSV, JSON and LaTeX; per-frame scores in `score.h5`; figures: `figure1.png`, `figure3.png`,
`figures/turn_*.png`.{held_files}

## Which differences the intervals support

{_differences_text(main, spec.table_frames_text)}
{_differences_text(held, "held-out sequence") if held is not None else ""}

## Log replay (`drive.md`)

{drive_md}
A video of the risk-aware drive through the first turn of Table 1's seq {spec.table_sequences[0]}: `drive.mp4`
(H.264; still: `drive_frame.png`).
{_old_mask_text(old_mask)}
{_reliability_text(reliability_md)}
## The frames' classes against real KITTI-360 (`town_stats.md`)

{town_md}
## Time per stage

{timing}
"""
    (results / "README.md").write_text(text)


def _reliability_text(reliability_md: str) -> str:
    if not reliability_md:
        return ""
    return f"""
## Calibration of every model (`reliability.md`)

{reliability_md}
![Reliability of each model's road probability on test, per pixel and per car box](reliability.png)
"""


def _old_mask_text(old_mask: ScoreSummary | None) -> str:
    if old_mask is None:
        return ""
    return f"""
## The mask ablation (`mask_legacy.md`)

Every row of Table 1 planned again on the same maps with the planner's mask before issue 24
(`--mask legacy`: even closing kernels that grow the mask right and down; the closing, the
hole filling, the ego disc and a model's map may make what the scan saw as non-road
drivable). Table 1 above is the fixed mask; the risk-aware row is the fixed mask plus the
risk-aware planner. The yardstick (GT's drivable area and arms) is the same in both.

{old_mask.markdown1}"""


# ----------------------------------------------------------------- ablations

#: Metrics of the seed-spread, ablation and cleanup tables (keys of the metric registry).
SPREAD_KEYS = ("frechet_px", "aad_deg", "branch_f1_pct", "ahead_frames", "length_acc_pct", "compliant_pct",
               "noncompliant_10m_pct", "failed_pct")  # fmt: skip
#: Val figures of the diagnosis table: (key, header, format).
VAL_COLUMNS = (
    ("road_iou", "road IoU, unseen", "{:.3f}"),
    ("miou", "mIoU, unseen", "{:.3f}"),
    ("road_islands_per_km2", "road islands / km²", "{:.0f}"),
    ("road_holes_per_km2", "road holes / km²", "{:.0f}"),
    ("arms_per_frame", "arms / frame", "{:.2f}"),
    ("branch_f1_pct", "branch F1 %", "{:.1f}"),
    ("branch_ratio_pct", "branch ratio %", "{:.0f}"),
)
#: Per-epoch val columns of the training logs (work size): (log key, header, format).
EPOCH_COLUMNS = (
    ("val_road_iou_unknown", "road IoU", "{:.3f}"),
    ("val_miou_unknown", "mIoU", "{:.3f}"),
    ("val_road_islands_per_km2", "islands / km²", "{:.0f}"),
    ("val_road_holes_per_km2", "holes / km²", "{:.0f}"),
    ("val_branch_f1_pct", "branch F1 %", "{:.1f}"),
    ("val_branch_ratio_pct", "branch ratio %", "{:.0f}"),
)


def _fmt(value: float | None, spec: str) -> str:
    return "n/a" if value is None or (isinstance(value, float) and not math.isfinite(value)) else spec.format(value)


def _markdown_table(header: list[str], rows: list[list[str]]) -> str:
    from stages.metrics.tables import to_markdown

    return to_markdown(header, [[(cell, False) for cell in row] for row in rows])


def _val_table(val: dict[str, dict]) -> str:
    rows = [[row] + [_fmt(fig.get(k), f) for k, _, f in VAL_COLUMNS] for row, fig in val.items()]
    return _markdown_table(["row"] + [h for _, h, _ in VAL_COLUMNS], rows)


def _epoch_table(trained: dict[str, TrainedRow], seeded_keys: set[str]) -> str:
    from stages.io.model_artifact import read_model

    rows = []
    for key, t in trained.items():
        if key in seeded_keys:
            continue
        for entry in read_model(t.file)[5]:
            rows.append([t.row, str(int(entry["epoch"]) + 1)] + [_fmt(entry.get(k), f) for k, _, f in EPOCH_COLUMNS])
    return _markdown_table(["row", "epoch"] + [h for _, h, _ in EPOCH_COLUMNS], rows)


def _seed_table(table1: dict[str, dict[str, Estimate]], seeded: dict[str, list[str]]) -> str:
    """Per seeded model: each seed's value, the spread (max - min) and seed 0's interval width."""
    from stages.metrics.registry import BY_KEY

    n_extra = max((len(v) for v in seeded.values()), default=0)
    if not n_extra:
        return "Only seed 0 was trained (`--seeds 1`).\n"
    header = ["model", "metric", "seed 0 (± half 95 % interval)", *(f"seed {s + 1}" for s in range(n_extra)),
              "spread (max - min)", "spread / interval width"]  # fmt: skip
    rows = []
    for base, extra in seeded.items():
        names = [base, *extra]
        for key in SPREAD_KEYS:
            cells = [table1[n][key] for n in names if n in table1]
            values = [c.value for c in cells]
            if len(cells) != len(names) or not all(math.isfinite(v) for v in values):
                continue
            spread, width = max(values) - min(values), cells[0].high - cells[0].low
            rows.append([base, BY_KEY[key].name, value_pm(values[0], cells[0].low, cells[0].high),
                         *(f"{v:.2f}" for v in values[1:]), f"{spread:.2f}",
                         _fmt(spread / width if width > 0 else math.nan, "{:.2f}")])  # fmt: skip
    return _markdown_table(header, rows)


def _pairs_table(table1: dict[str, dict[str, Estimate]], pairs: list[tuple[str, str]]) -> str:
    """Per (row, reference): row - reference, paired differences on the same frames."""
    from stages.metrics.registry import BY_KEY
    from stages.metrics.score import paired_differences

    rows = []
    for row, ref in pairs:
        if row not in table1 or ref not in table1:
            continue
        pair = {r: {k: table1[r][k] for k in SPREAD_KEYS} for r in (ref, row)}
        d: dict[str, Estimate] = paired_differences(pair, ref)[row]
        rows.append([f"{row} - {ref}"] + [value_interval(d[k].value, d[k].low, d[k].high, bold=True)
                                          for k in SPREAD_KEYS])  # fmt: skip
    return _markdown_table(["difference"] + [BY_KEY[k].name for k in SPREAD_KEYS], rows)


def ablations_markdown(
    results: Path, summary: ScoreSummary, val: dict[str, dict], trained: dict[str, TrainedRow], spec: Experiment,
    opts: RunOptions, commit_text: str, variants: list[Variant], models: list[str],
) -> None:  # fmt: skip
    """``results/ablations.md``: val diagnosis, training curves, test, seeds, ablations, cleanup."""
    from stages.models.registry import display_name

    c = summary.scores.counts
    t1 = summary.scores.table1
    diffs = (results / "ablations.differences.md").read_text()
    seeded = {display_name(m): [v.row for v in variants if v.model == m and v.seed is not None] for m in spec.seeded}
    seed_keys = {v.key for v in variants if v.seed is not None}
    ablation_rows = [v.row for v in spec.variants if v.row != PAPER]
    cleanup_rows = [*(display_name(m) for m in models), *(FILL_DISPLAY[f] for f in spec.fills)] if spec.cleanup else []
    frames = int(next(iter(val.values()))["frames"]) if val else 0
    seeds_line = f"{opts.seeds} seeds of {', '.join(display_name(m) for m in spec.seeded)} (seed 0 is the tables')."
    text = f"""# Ablations, seeds and cleanup

Produced by `make reproduce-ablations` (`occplan reproduce --ablations --preset {opts.preset}`); not
edited by hand. Machine: {machine()}. Commit: {commit_text}. Every model is trained with the
same budget as the tables' (preset {opts.preset}). Rows: **Ours** is occplan's model, Table 1's:
the paper's model plus an L1 to the aggregated map (`w_target = 10`); **{PAPER}** is the
paper's objective exactly (`w_target = 0`), and each "Paper's ..." row changes one thing from it.

## Diagnosis on val ({frames} val frames, at the frames' size)

Class IoU on the pixels the scan did not see; speckle: road components and enclosed non-road
components smaller than a car, per km² of map; skeleton branches as the planner counts them,
bounded accuracy (mean over frames) and ratio of sums against GT. GT's own speckle is the
reference.

{_val_table(val)}
## Over training (val at the work size, each epoch; from the training logs)

{_epoch_table(trained, seed_keys)}
## Test ({c["frames"]} frames, {c["turn_events"]} turn events; ± = half the 95 % cluster-bootstrap interval)

{summary.markdown1}
{diffs}

## Seed to seed

{seeds_line} A spread larger than the interval width means the
bootstrap interval of one training run understates how much the row can move.

{_seed_table(t1, seeded)}
## What each part of the paper's model does (row - the paper's model, paired; bold where the interval excludes 0)

{_pairs_table(t1, [(r, PAPER) for r in ablation_rows] + [(display_name("ours"), PAPER)])}
## What cleanup changes (row + cleanup - row, paired; bold where the interval excludes 0)

{_pairs_table(t1, [(r + " + cleanup", r) for r in cleanup_rows])}"""
    (results / "ablations.md").write_text(text)
