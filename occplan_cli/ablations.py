"""``occplan reproduce --ablations`` (``make reproduce-ablations``): what the paper's model owes to
each of its parts, what occplan's addition changes, how far seeds move the rows, and what
cleaning the maps changes.

Starts where ``reproduce`` starts (synth, render, the four trained models; steps up to date are
skipped), then, each with the quick budget of the tables' models:

* the paper's model (ours without occplan's L1 to the target, ``w_target = 0``) and its
  ablations: without PatchNCE, without the inpainting L1 (Eq. 2), one discriminator scale,
  the U-Net generator;
* seeds 1 and 2 of ours, of the best baseline (Pix2PixHD) and of DeepFillv2 (whose quick training
  once hung on its seed), beside the tables' seed 0;
* every table model's maps cleaned (``occplan clean``), each its own row.

Everything is chosen and diagnosed on val (map quality at the frames' size); the test split is
scored once, with the same metrics and intervals as Table 1. Writes ``results/ablations.md``
and ``results/ablations.{table1,differences}.*`` and ``ablations.score.h5``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from occplan_cli.common import console
from occplan_cli.reproduce import (
    MODEL_ORDER,
    SEQS,
    Prepared,
    ReproduceOptions,
    _machine,
    plan_maps,
    plan_model_row,
    plan_own_layers,
    prepare,
    resume_interrupted,
    training_identity,
)
from stages.catalog import FILL_DISPLAY, MODEL_DISPLAY

#: The paper's model: ours without occplan's L1 to the target (the reference of the ablations).
PAPER = "Paper's model"
#: Ablations: (file key, row, config overrides of ours). Each ablation of the paper's model
#: changes one thing from it.
ABLATIONS: tuple[tuple[str, str, dict[str, object]], ...] = (
    ("ours_paper", PAPER, {"w_target": 0.0}),
    ("ours_paper_no_nce", "Paper's w/o PatchNCE", {"w_target": 0.0, "w_nce": 0.0}),
    ("ours_paper_no_l1", "Paper's w/o inpainting L1", {"w_target": 0.0, "w_l1": 0.0}),
    ("ours_paper_one_d", "Paper's, 1 D scale", {"w_target": 0.0, "num_d": 1}),
    ("ours_paper_unet", "Paper's, U-Net G", {"w_target": 0.0, "generator": "unet"}),
)
#: Models trained with more seeds (ours, the best baseline of Table 1, and DeepFillv2, whose
#: quick training once depended on its seed), and the extra seeds.
SEEDED = ("ours", "pix2pixhd", "deepfillv2")
EXTRA_SEEDS = (1, 2)
#: Metrics of the seed-spread and cleanup tables (keys of the metric registry).
SPREAD_KEYS = ("frechet_px", "aad_deg", "branch_acc_pct", "ahead_frames", "length_acc_pct", "unsafe_plans_pct",
               "failed_pct")  # fmt: skip
#: Val figures of the diagnosis table: (key, header, format).
VAL_COLUMNS = (
    ("road_iou", "road IoU, unseen", "{:.3f}"),
    ("miou", "mIoU, unseen", "{:.3f}"),
    ("road_islands_per_km2", "road islands / km²", "{:.0f}"),
    ("road_holes_per_km2", "road holes / km²", "{:.0f}"),
    ("branches_per_frame", "branches / frame", "{:.2f}"),
    ("branch_acc_pct", "branch acc %", "{:.1f}"),
    ("branch_ratio_pct", "branch ratio %", "{:.0f}"),
)
#: Per-epoch val columns of the training logs (work size): (log key, header, format).
EPOCH_COLUMNS = (
    ("val_road_iou_unknown", "road IoU", "{:.3f}"),
    ("val_miou_unknown", "mIoU", "{:.3f}"),
    ("val_road_islands_per_km2", "islands / km²", "{:.0f}"),
    ("val_road_holes_per_km2", "holes / km²", "{:.0f}"),
    ("val_branch_acc_pct", "branch acc %", "{:.1f}"),
    ("val_branch_ratio_pct", "branch ratio %", "{:.0f}"),
)


def _extra_seeds(opts: ReproduceOptions) -> tuple[int, ...]:
    """The seeds trained beside seed 0: ``opts.seeds - 1`` of :data:`EXTRA_SEEDS`."""
    return EXTRA_SEEDS[: max(opts.seeds - 1, 0)]


def _train_variants(p: Prepared, opts: ReproduceOptions) -> dict[str, tuple[str, Path]]:
    """Every trained row of the ablation tables: {file key: (row name, model file)}."""
    from stages.models.pipeline import train_model

    rows = {name: (MODEL_DISPLAY[name], p.model_files[name]) for name in MODEL_ORDER}
    jobs = [(key, row, "ours", overrides, None) for key, row, overrides in ABLATIONS]
    jobs += [(f"{m}_seed{s}", f"{MODEL_DISPLAY[m]} seed {s}", m, {}, s) for m in SEEDED for s in _extra_seeds(opts)]
    for key, row, model, overrides, seed in jobs:
        out = opts.models / f"{key}.h5"
        extra = {"overrides": overrides} if overrides else {}
        p.steps.run(f"train {key}", out, train_model, p.train_files, model_name=model, frames_files=p.train_files,
                    out=out, preset=opts.preset, epochs=opts.epochs, device=opts.device, force=True,
                    run_dir=out.with_name(out.stem + ".run"), seed=seed,
                    identity=training_identity(model, opts.preset, overrides),
                    call_options=resume_interrupted(opts), **extra)  # fmt: skip
        rows[key] = (row, out)
    return rows


def _val_rows(p: Prepared, opts: ReproduceOptions, trained: dict[str, tuple[str, Path]]) -> dict[str, dict]:
    """The val diagnosis of every row (and its cleaned maps, for the table models), GT's as reference."""
    from stages.models.diagnosis import val_diagnosis

    val_dir = opts.data / "ablations_val"
    jobs: list[tuple[str, dict]] = [("GT (reference)", {})]
    for key, (row, model) in trained.items():
        jobs.append((row, {"model_file": model}))
        if key in MODEL_ORDER:
            jobs.append((row + " + cleanup", {"model_file": model, "clean": True}))
    for fill, row in FILL_DISPLAY.items():
        jobs += [(row, {"fill": fill}), (row + " + cleanup", {"fill": fill, "clean": True})]
    out: dict[str, dict] = {}
    for row, kwargs in jobs:
        target = val_dir / (row.lower().replace(" ", "_").replace(",", "").replace("/", "") + ".json")
        inputs = list(p.train_files) + ([kwargs["model_file"]] if "model_file" in kwargs else [])
        extra = {"device": opts.device} if "model_file" in kwargs else {}
        p.steps.run(f"val diagnosis {row}", target, val_diagnosis, inputs, frames_files=p.train_files, out=target,
                    **kwargs, **extra)  # fmt: skip
        out[row] = json.loads(target.read_text())
    return out


def _test_plans(p: Prepared, opts: ReproduceOptions, trained: dict[str, tuple[str, Path]]) -> list[Path]:
    """OL/GT, every trained row, and the cleaned maps of every table model and fill, on test."""
    from stages.postprocess import clean_maps_file

    plans: list[Path] = []
    for seq in SEQS:
        plans.append(plan_own_layers(p, opts, seq, "test"))
        sources = [(key, model, None if key in MODEL_ORDER else row) for key, (row, model) in trained.items()]
        sources += [(fill, None, None) for fill in FILL_DISPLAY]
        for key, model, row in sources:
            maps, plan = plan_model_row(p, opts, seq, key, model, "test", row)
            plans.append(plan)
            if key in MODEL_ORDER or key in FILL_DISPLAY:
                clean = opts.data / f"{key}_clean_seq{seq:02d}.h5"
                p.steps.run(f"clean {key} seq {seq}", clean, clean_maps_file, [maps], maps_file=maps, out=clean,
                            force=True)  # fmt: skip
                plans.append(plan_maps(p, opts, seq, f"{key}_clean", clean))
    return plans


def _fmt(value: float | None, spec: str) -> str:
    return "n/a" if value is None or (isinstance(value, float) and not math.isfinite(value)) else spec.format(value)


def _val_table(val: dict[str, dict]) -> str:
    lines = ["| row | " + " | ".join(h for _, h, _ in VAL_COLUMNS) + " |", "|---|" + "---|" * len(VAL_COLUMNS)]
    for row, fig in val.items():
        lines.append(f"| {row} | " + " | ".join(_fmt(fig.get(k), f) for k, _, f in VAL_COLUMNS) + " |")
    return "\n".join(lines) + "\n"


def _epoch_table(trained: dict[str, tuple[str, Path]]) -> str:
    from stages.io.model_artifact import read_model

    lines = ["| row | epoch | " + " | ".join(h for _, h, _ in EPOCH_COLUMNS) + " |",
             "|---|---|" + "---|" * len(EPOCH_COLUMNS)]  # fmt: skip
    for key, (row, model) in trained.items():
        if "_seed" in key:
            continue
        for entry in read_model(model)[5]:
            cells = " | ".join(_fmt(entry.get(k), f) for k, _, f in EPOCH_COLUMNS)
            lines.append(f"| {row} | {int(entry['epoch']) + 1} | {cells} |")
    return "\n".join(lines) + "\n"


def _seed_table(scores: object, trained: dict[str, tuple[str, Path]], extra: tuple[int, ...]) -> str:
    """Per seeded model: each seed's value, the spread (max - min) and seed 0's interval width."""
    from stages.metrics.registry import BY_KEY

    if not extra:
        return "Only seed 0 was trained (`--seeds 1`).\n"
    t1 = scores.table1  # type: ignore[attr-defined]
    seeds = " | ".join(f"seed {s}" for s in extra)
    lines = [f"| model | metric | seed 0 (± half 95 % interval) | {seeds} | spread (max - min) | spread / interval "
             "width |", "|---|---|---|" + "---|" * (len(extra) + 2)]  # fmt: skip
    for model in SEEDED:
        names = [trained[model][0]] + [trained[f"{model}_seed{s}"][0] for s in extra]
        for key in SPREAD_KEYS:
            cells = [t1[n][key] for n in names if n in t1]
            if len(cells) != len(names):
                continue
            values = [c.value for c in cells]
            spread = max(values) - min(values)
            width = cells[0].high - cells[0].low
            ratio = spread / width if width > 0 else math.nan
            if not all(math.isfinite(v) for v in values):
                continue
            lines.append(f"| {names[0]} | {BY_KEY[key].name} | {values[0]:.2f} ± {_fmt(width / 2, '{:.2f}')} | "
                         + " | ".join(f"{v:.2f}" for v in values[1:])
                         + f" | {spread:.2f} | {_fmt(ratio, '{:.2f}')} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def _pairs_table(scores: object, pairs: list[tuple[str, str]]) -> str:
    """Per (row, reference): row - reference, paired differences on the same frames."""
    from stages.metrics.registry import BY_KEY
    from stages.metrics.score import paired_differences

    t1 = scores.table1  # type: ignore[attr-defined]
    lines = ["| difference | " + " | ".join(BY_KEY[k].name for k in SPREAD_KEYS) + " |",
             "|---|" + "---|" * len(SPREAD_KEYS)]  # fmt: skip
    for row, ref in pairs:
        if row not in t1 or ref not in t1:
            continue
        pair = {r: {k: t1[r][k] for k in SPREAD_KEYS} for r in (ref, row)}
        d = paired_differences(pair, ref)[row]
        lines.append(f"| {row} - {ref} | " + " | ".join(_difference_text(d[k]) for k in SPREAD_KEYS) + " |")
    return "\n".join(lines) + "\n"


def _ablation_pairs() -> list[tuple[str, str]]:
    """Each ablation, and occplan's Ours, against the paper's model."""
    return [(row, PAPER) for _, row, _ in ABLATIONS[1:]] + [(MODEL_DISPLAY["ours"], PAPER)]


def _cleanup_pairs() -> list[tuple[str, str]]:
    """Each table row's ``+ cleanup`` against the row itself."""
    return [(row + " + cleanup", row) for row in [*(MODEL_DISPLAY[m] for m in MODEL_ORDER), *FILL_DISPLAY.values()]]


def _difference_text(d: object) -> str:
    """``+1.23 [+0.10, +2.40]``, bold where the interval excludes 0; n/a where there is none."""
    value, low, high = d.value, d.low, d.high  # type: ignore[attr-defined]
    if not math.isfinite(value):
        return "n/a"
    bold = "**" if d.outside_interval else ""  # type: ignore[attr-defined]
    interval = f" [{low:+.2f}, {high:+.2f}]" if math.isfinite(low) else ""
    return f"{bold}{value:+.2f}{bold}{interval}"


def run_ablations(opts: ReproduceOptions) -> None:
    """The ablation study (see the module docstring)."""
    from stages.metrics.pipeline import score_plans

    p = prepare(opts)
    trained = _train_variants(p, opts)
    val = _val_rows(p, opts, trained)
    plans = _test_plans(p, opts, trained)
    summary = score_plans(plans, opts.results, split="test", force=True, name="ablations", figures_on=False)
    c = summary.scores.counts
    diffs = (opts.results / "ablations.differences.md").read_text()
    seeds_line = f"{opts.seeds} seeds of {', '.join(MODEL_DISPLAY[m] for m in SEEDED)} (seed 0 is the tables')."
    text = f"""# Ablations, seeds and cleanup

Produced by `make reproduce-ablations` (`occplan reproduce --ablations --preset {opts.preset}`); not
edited by hand. Machine: {_machine()}. Commit: {p.commit}. Every model is trained with the
same budget as the tables' (preset {opts.preset}). Rows: **Ours** is occplan's model, Table 1's:
the paper's model plus an L1 to the aggregated map (`w_target = 10`); **{PAPER}** is the
paper's objective exactly (`w_target = 0`), and each "Paper's ..." row changes one thing from it.

## Diagnosis on val ({int(next(iter(val.values()))["frames"])} val frames, at the frames' size)

Class IoU on the pixels the scan did not see; speckle: road components and enclosed non-road
components smaller than a car, per km² of map; skeleton branches as the planner counts them,
bounded accuracy (mean over frames) and ratio of sums against GT. GT's own speckle is the
reference.

{_val_table(val)}
## Over training (val at the work size, each epoch; from the training logs)

{_epoch_table(trained)}
## Test ({c["frames"]} frames, {c["turn_events"]} turn events; ± = half the 95 % cluster-bootstrap interval)

{summary.markdown1}
{diffs}

## Seed to seed

{seeds_line} A spread larger than the interval width means the
bootstrap interval of one training run understates how much the row can move.

{_seed_table(summary.scores, trained, _extra_seeds(opts))}
## What each part of the paper's model does (row - the paper's model, paired; bold where the interval excludes 0)

{_pairs_table(summary.scores, _ablation_pairs())}
## What cleanup changes (row + cleanup - row, paired; bold where the interval excludes 0)

{_pairs_table(summary.scores, _cleanup_pairs())}"""
    (opts.results / "ablations.md").write_text(text)
    console.print(summary.markdown1)
    console.print(p.steps.table())
