"""One runner for every :class:`~stages.experiment.spec.Experiment`.

synth (without KITTI-360) -> render every sequence -> train every model (and variant) ->
release each table model's generator (:mod:`stages.pipelines.release`; or read the released
weights, ``--from-weights``) -> inpaint each test split (and the held-out sequence), plus the fills -> plan every row ->
drives -> score -> the report. Every step calls the function its subcommand calls and goes
through the step memo (:mod:`stages.experiment.steps`), so a rerun skips what is up to date
and an interrupted run resumes. The results folder is written beside its target and moved
into place at the end (:func:`stages.io.folders.staged_folder`): a killed run leaves the old
results or the new ones, never a mix.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from stages.core.catalog import FILL_DISPLAY
from stages.experiment import report
from stages.experiment.spec import EXTRA_SEEDS, Experiment, RunOptions, Variant
from stages.experiment.steps import StepCall, Steps, training_identity
from stages.io.folders import staged_folder
from stages.io.frames import frames_path
from stages.planning.modes import mode_spec

if TYPE_CHECKING:
    from stages.pipelines.release import ReleaseResult

Log = Callable[[str], None]


def drive_frames_file(frames_file: Path, out: Path, *, layer: str, mode: str, model_file: Path | None,
                      split: str = "test", device: str = "auto", first: int | None = None, last: int | None = None,
                      video: Path | None = None, still: Path | None = None, rule: str = "fixed",
                      calibration_file: Path | None = None) -> None:  # fmt: skip
    """One ``occplan drive`` run, with plain arguments the step memo can record."""
    from stages.io.calibration import read_calibration
    from stages.pipelines.drive import drive_with_video
    from stages.planning.online import DriveConfig

    cal = read_calibration(calibration_file)[0] if calibration_file is not None else None
    drive_with_video(frames_file, out, DriveConfig(layer=layer, mode=mode, rule=rule, calibration=cal),
                     model_file=model_file, split=split, device=device, first=first, last=last, video=video,
                     still=still)  # fmt: skip


def plan_risk_file(map_file: Path, out: Path, *, calibration_file: Path, row: str, workers: int) -> None:
    """``occplan plan --mode risk --calibration FILE`` with plain arguments the step memo can record."""
    from stages.io.calibration import read_calibration
    from stages.pipelines.plan import plan_file

    plan_file(map_file, out, mode="risk", calibration=read_calibration(calibration_file)[0], row=row, force=True,
              workers=workers)  # fmt: skip


@dataclass
class Prepared:
    """What every experiment starts from: frames and the trained models of the tables."""

    steps: Steps
    commit: str
    source: str
    root: Path
    frames: dict[int, Path]
    train_files: list[Path]
    #: The released generator of each table model: what every map of the tables is inpainted with.
    model_files: dict[str, Path]
    #: The released calibrations (``--from-weights``): used instead of fitting them again.
    released_calibrations: dict[str, Path] = field(default_factory=dict)


def table_models(spec: Experiment) -> list[str]:
    """The models of the spec's rows, in table order (every registered model by default)."""
    from stages.models.registry import model_names

    return list(spec.models) if spec.models is not None else model_names()


def _resume_interrupted(opts: RunOptions) -> dict[str, bool]:
    """A rerun after an interruption continues a training's checkpoint (the same result, bit
    for bit on CPU), unless ``force`` asked to start everything over."""
    return {"continue_same_run": not opts.force}


def _train(p: Prepared, opts: RunOptions, key: str, model: str, variant: Variant | None = None) -> Path:
    """The training step of a table model (``variant`` None) or of an ablation variant."""
    from stages.pipelines.models import train_model

    out = opts.models / f"{key}.h5"
    overrides = dict(variant.overrides) if variant is not None and variant.overrides else None
    extra: dict[str, Any] = {"overrides": overrides} if overrides else {}
    if variant is not None:  # a variant's step has always named its seed (None: the preset's), so keys stay
        extra["seed"] = variant.seed
    p.steps.run(f"train {key}", out, train_model, p.train_files, model_name=model, frames_files=p.train_files,
                out=out, preset=opts.preset, epochs=opts.epochs, device=opts.device, force=True,
                run_dir=out.with_name(out.stem + ".run"), identity=training_identity(model, opts.preset, overrides),
                call_options={**_resume_interrupted(opts), "provenance": {"command": "occplan reproduce",
                                                                          "commit": p.commit}},
                **extra)  # fmt: skip
    return out


def _release(p: Prepared, opts: RunOptions, key: str, trained: Path) -> Path:
    """The release step of a table model: its generator alone, in the storage the release gives
    it (:data:`stages.pipelines.release.HALF_PRECISION`)."""
    from stages.pipelines.release import HALF_PRECISION, release_model_file

    out = opts.models / "released" / f"{key}.h5"
    p.steps.run(f"release {key}", out, release_model_file, [trained], model_file=trained, out=out,
                half=key in HALF_PRECISION)  # fmt: skip
    return out


def prepare(spec: Experiment, opts: RunOptions, log: Log) -> Prepared:
    """synth (without KITTI-360) -> render every sequence -> train every model of the tables."""
    from stages.core.geometry import BevGeometry
    from stages.pipelines.render import render_sequence
    from stages.synth.generate import generate_sequence, marker_path, sequence_spec

    commit = report.commit()  # at the start: the code that runs, even if the tree changes meanwhile
    released: tuple[dict[str, Path], dict[str, Path]] | None = None
    if opts.from_weights is not None:  # checked before hours of work begin
        from stages.pipelines.release import released_files

        released = released_files(opts.from_weights, table_models(spec))
    steps = Steps(opts.data / "reproduce-steps.json", opts.force, log)
    geom = BevGeometry(opts.size_px, opts.m_per_px)
    extra = [s for s in (*spec.table_sequences, *((spec.heldout,) if spec.heldout is not None else ()))
             if s not in spec.sequences]  # fmt: skip
    seqs = (*spec.sequences, *dict.fromkeys(extra))
    render_cfg: dict[str, Any] = {}
    if opts.semantickitti is not None:
        from stages.render.semantickitti import SemanticKittiConfig, SemanticKittiSequence

        root, source = opts.semantickitti, "semantickitti"
        for seq in seqs:  # every sequence is checked before hours of work begin: one line if one is not whole
            SemanticKittiSequence(root, seq)
        render_cfg = {"cfg": SemanticKittiConfig()}
    elif opts.kitti360 is not None:
        root, source = opts.kitti360, "kitti360"
    else:
        root, source = opts.data / "synthetic" / "KITTI-360", "synthetic"
        calls = []
        for seq in seqs:
            n = opts.heldout_frames if seq == spec.heldout else opts.synth_frames
            synth = sequence_spec(seq, frames=n, azimuth_res_deg=opts.azimuth_res_deg)
            calls.append(StepCall(f"synth seq {seq}", marker_path(root, seq), generate_sequence, [],
                                  {"root": root, "seq": seq, "spec": synth}))  # fmt: skip
        # The towns are independent: generated side by side, the longest first (1.4x on 2 cores).
        calls.sort(key=lambda c: -c.kwargs["spec"].n_frames)
        steps.run_concurrently(calls, opts.workers)
    frames = {seq: frames_path(seq, opts.data, source) for seq in seqs}
    for seq in seqs:
        # A real copy is not hashed (hundreds of GB): its frames are rerun with --force.
        marker = [marker_path(root, seq)] if source == "synthetic" else []
        steps.run(f"render seq {seq}", frames[seq], render_sequence, marker, root=root, seq=seq, out=frames[seq],
                  geom=geom, workers=opts.workers, force=True, source=source, **render_cfg)  # fmt: skip
    p = Prepared(steps, commit, source, root, frames, [frames[s] for s in spec.sequences], {})
    if released is not None:
        p.model_files, p.released_calibrations = released
    else:
        p.model_files = {name: _release(p, opts, name, _train(p, opts, name, name)) for name in table_models(spec)}
    return p


def plan_own_layers(p: Prepared, opts: RunOptions, seq: int, split: str, rule: str = "fixed") -> Path:
    """OL and GT plans of one sequence's ``split`` (the file every row is scored against), under
    mask rule ``rule``."""
    from stages.pipelines.plan import plan_file

    own = opts.data / f"frames_seq{seq:02d}{_rule_suffix(rule)}.plan.h5"
    p.steps.run(f"plan seq {seq} OL+GT{_rule_suffix(rule)}", own, plan_file, [p.frames[seq]], map_file=p.frames[seq],
                out=own, split=split, rule=rule, force=True, workers=opts.workers)  # fmt: skip
    return own


def _rule_suffix(rule: str) -> str:
    return "" if rule == "fixed" else f"_{rule}"


def plan_model_row(p: Prepared, opts: RunOptions, seq: int, key: str, model: Path | None, split: str,
                   row: str | None = None) -> tuple[Path, Path]:  # fmt: skip
    """Maps of one row on one sequence (a model's inpainting, or the fill ``key`` when ``model``
    is None) and their plans; ``row`` renames a model's row (ablations, seeds)."""
    from stages.pipelines.fill import fill_file
    from stages.pipelines.models import inpaint_file

    maps = opts.data / f"{key}_seq{seq:02d}.h5"
    frames = p.frames[seq]
    if model is not None:
        extra: dict[str, Any] = {"row": row} if row is not None else {}  # the table rows' keys stay as they were
        p.steps.run(f"inpaint {key} seq {seq}", maps, inpaint_file, [model, frames], model_file=model,
                    frames_file=frames, out=maps, split=split, device=opts.device, force=True,
                    fps_runs=opts.fps_runs, **extra)  # fmt: skip
    else:
        p.steps.run(f"inpaint {key} seq {seq}", maps, fill_file, [frames], frames_file=frames, out=maps,
                    method=key, split=split, force=True)  # fmt: skip
    return maps, plan_maps(p, opts, seq, key, maps)


def plan_maps(p: Prepared, opts: RunOptions, seq: int, key: str, maps: Path, rule: str = "fixed") -> Path:
    """The plans of one maps file under mask rule ``rule``."""
    from stages.pipelines.plan import plan_file

    mplan = opts.data / f"{key}_seq{seq:02d}{_rule_suffix(rule)}.plan.h5"
    p.steps.run(f"plan {key} seq {seq}{_rule_suffix(rule)}", mplan, plan_file, [maps], map_file=maps, out=mplan,
                rule=rule, force=True, workers=opts.workers)  # fmt: skip
    return mplan


def calibration_of(p: Prepared, opts: RunOptions, spec: Experiment, key: str) -> Path:
    """The risk calibration of table model ``key``, fitted on the val splits of the training
    sequences (its maps of them, inpainted for this), never on test; the released one with
    ``--from-weights``."""
    from stages.pipelines.calibrate import calibrate_file
    from stages.pipelines.models import inpaint_file

    if key in p.released_calibrations:
        return p.released_calibrations[key]
    model = p.model_files[key]
    val_maps = []
    for seq in spec.sequences:
        maps = opts.data / f"{key}_val_seq{seq:02d}.h5"
        p.steps.run(f"inpaint {key} val seq {seq}", maps, inpaint_file, [model, p.frames[seq]], model_file=model,
                    frames_file=p.frames[seq], out=maps, split="val", device=opts.device, force=True,
                    fps_runs=opts.fps_runs)  # fmt: skip
        val_maps.append(maps)
    out = opts.data / f"{key}.calibration.h5"
    p.steps.run(f"calibrate {key}", out, calibrate_file, val_maps, map_files=val_maps, out=out, split="val",
                force=True)  # fmt: skip
    return out


def reliability_of(p: Prepared, opts: RunOptions, spec: Experiment, key: str, calibration: Path) -> Path:
    """How calibrated table model ``key`` is on Table 1's frames, raw and under its val calibration."""
    from stages.pipelines.calibrate import reliability_file

    maps = [opts.data / f"{key}_seq{seq:02d}.h5" for seq in spec.table_sequences]
    out = opts.data / f"{key}.reliability.h5"
    p.steps.run(f"reliability {key}", out, reliability_file, [*maps, calibration], map_files=maps, out=out,
                calibration_file=calibration, split=spec.score_split, force=True)  # fmt: skip
    return out


def _risk_rows(p: Prepared, opts: RunOptions, spec: Experiment, seq: int, calibrations: dict[str, Path]) -> list[Path]:
    """The risk-aware rows of one sequence: each risk model's maps planned with ``--mode risk``."""
    from stages.models.registry import display_name

    out = []
    for key, cal in calibrations.items():
        maps = opts.data / f"{key}_seq{seq:02d}.h5"
        target = opts.data / f"{key}_risk_seq{seq:02d}.plan.h5"
        p.steps.run(f"plan {key} risk seq {seq}", target, plan_risk_file, [maps, cal], map_file=maps, out=target,
                    calibration_file=cal, row=f"{display_name(key)}, risk-aware", workers=opts.workers)  # fmt: skip
        out.append(target)
    return out


def _legacy_plans(p: Prepared, opts: RunOptions, spec: Experiment, seq: int) -> list[Path]:
    """OL/GT and every model and fill row of one of Table 1's sequences under the mask before
    issue 24 (their maps are the tables' own): the ablation that separates the mask fix from
    the risk-aware planner."""
    plans = [plan_own_layers(p, opts, seq, spec.score_split, rule="legacy")]
    for key in [*table_models(spec), *spec.fills]:
        plans.append(plan_maps(p, opts, seq, key, opts.data / f"{key}_seq{seq:02d}.h5", rule="legacy"))
    return plans


def _rows_plans(p: Prepared, opts: RunOptions, spec: Experiment, seq: int, split: str) -> list[Path]:
    """OL/GT and every model and fill row of one sequence."""
    plans = [plan_own_layers(p, opts, seq, split)]
    rows: list[tuple[str, Path | None]] = [(m, p.model_files[m]) for m in table_models(spec)]
    rows += [(fill, None) for fill in spec.fills]
    return plans + [plan_model_row(p, opts, seq, key, model, split)[1] for key, model in rows]


def _drives(p: Prepared, opts: RunOptions, spec: Experiment, calibrations: dict[str, Path]) -> dict[str, list[Path]]:
    """Every drive of the spec over Table 1's frames of each sequence: {label: drive files}."""
    out: dict[str, list[Path]] = {}
    # The drives' keys stay what they were for the test split (the memo of earlier runs holds).
    split: dict[str, Any] = {} if spec.score_split == "test" else {"split": spec.score_split}
    for d in spec.drives:
        model_file = p.model_files[d.model] if d.model else None
        cal = calibrations.get(d.model or "") if mode_spec(d.mode).takes_calibration else None
        for seq in spec.table_sequences:
            target = opts.data / f"drive_{d.key}_seq{seq:02d}.h5"
            inputs = [p.frames[seq]] + ([model_file] if model_file else []) + ([cal] if cal else [])
            p.steps.run(f"drive {d.row} seq {seq}", target, drive_frames_file, inputs, frames_file=p.frames[seq],
                        out=target, layer=d.layer, mode=d.mode, model_file=model_file, device=opts.device,
                        calibration_file=cal, **split)  # fmt: skip
            out.setdefault(d.label, []).append(target)
    return out


def _drive_video(p: Prepared, opts: RunOptions, spec: Experiment, results: Path, calibrations: dict[str, Path]) -> None:
    """A video of the spec's first risk-aware drive of a model through the first turn window of
    the first sequence's test split, and a still, copied into ``results``."""
    from stages.io.frames import turn_windows

    prob = [d for d in spec.drives if mode_spec(d.mode).takes_calibration and d.model]
    if not prob:
        return
    seq = spec.table_sequences[0]
    windows = turn_windows(p.frames[seq], split=spec.score_split)
    if not windows:
        return
    first, last = windows[0][0] - 20, windows[0][1] + 25
    out = opts.data / f"drive_video_seq{seq:02d}.h5"
    video, still = out.with_suffix(".mp4"), out.with_suffix(".png")
    model_file = p.model_files[prob[0].model or ""]
    cal = calibrations.get(prob[0].model or "")
    p.steps.run(f"drive video seq {seq}", out, drive_frames_file, [p.frames[seq], model_file, *([cal] if cal else [])],
                frames_file=p.frames[seq], out=out, layer="pred", mode=prob[0].mode, model_file=model_file,
                split=spec.score_split, device=opts.device, first=first, last=last, video=video, still=still,
                calibration_file=cal)  # fmt: skip
    for src, name in ((video, "drive.mp4"), (still, "drive_frame.png")):
        if src.exists():
            shutil.copyfile(src, results / name)


@dataclass
class ExperimentResult:
    """What ``occplan reproduce`` prints at the end: Table 1, further Markdown, the time per stage."""

    table1_markdown: str
    extra_markdown: list[str]
    steps_table: str


def run_table1(spec: Experiment, opts: RunOptions, log: Log) -> ExperimentResult:
    """Tables 1 and 2, the held-out table, the drives and the README of ``results/``."""
    from stages.pipelines.score import score_plans

    p = prepare(spec, opts, log)
    plans = {seq: _rows_plans(p, opts, spec, seq, spec.score_split) for seq in spec.table_sequences}
    held_plans = _rows_plans(p, opts, spec, spec.heldout, "all") if spec.heldout is not None else []
    # A spec of other rows (a trial model's) keeps only the risk rows of models it trains.
    calibrated = [k for k in (table_models(spec) if spec.reliability else spec.risk_models) if k in p.model_files]
    every_calibration = {key: calibration_of(p, opts, spec, key) for key in calibrated}
    checks = {key: reliability_of(p, opts, spec, key, cal) for key, cal in every_calibration.items()}
    calibrations = {k: c for k, c in every_calibration.items() if k in spec.risk_models}
    for seq in spec.table_sequences:
        plans[seq] += _risk_rows(p, opts, spec, seq, calibrations)
    if spec.heldout is not None:
        held_plans += _risk_rows(p, opts, spec, spec.heldout, calibrations)
    legacy = (
        [f for seq in spec.table_sequences for f in _legacy_plans(p, opts, spec, seq)] if spec.mask_ablation else []
    )
    drives = _drives(p, opts, spec, calibrations)
    with staged_folder(opts.results) as results:
        _drive_video(p, opts, spec, results, calibrations)
        t = time.perf_counter()
        main = score_plans(sum(plans.values(), []), results, split=spec.score_split, force=True, staged=False)
        held = (score_plans(held_plans, results, split="all", force=True, name="heldout", staged=False)
                if held_plans else None)  # fmt: skip
        old_mask = (score_plans(legacy, results, split=spec.score_split, force=True, name="mask_legacy",
                                figures_on=False, staged=False) if legacy else None)  # fmt: skip
        report.figures(results, plans[spec.table_sequences[0]], spec)
        drive_md = report.drive_results(results, drives, spec)
        town_md = report.town_statistics(results, p.frames)
        reliability_md = report.reliability_results(results, checks) if checks else ""
        p.steps.add_time("score+figures", time.perf_counter() - t)
        report.results_readme(results, opts, spec, p.source, p.root, main, held, drive_md, town_md, p.steps.table(),
                              p.commit, table_models(spec), old_mask, reliability_md)  # fmt: skip
    return ExperimentResult(main.markdown1, [drive_md], p.steps.table())


def _variants(spec: Experiment, opts: RunOptions) -> list[Variant]:
    """The spec's variants and the extra seeds of its seeded models."""
    from stages.models.registry import display_name

    seeds = EXTRA_SEEDS[: max(opts.seeds - 1, 0)]
    return [*spec.variants, *(Variant(f"{m}_seed{s}", f"{display_name(m)} seed {s}", m, {}, s)
                              for m in spec.seeded for s in seeds)]  # fmt: skip


def run_ablations(spec: Experiment, opts: RunOptions, log: Log) -> ExperimentResult:
    """The ablation study of ``results/ablations.md`` (:data:`stages.experiment.spec.ABLATIONS`)."""
    from stages.models.registry import display_name
    from stages.pipelines.score import score_plans

    p = prepare(spec, opts, log)
    trained = {m: report.TrainedRow(display_name(m), f, m) for m, f in p.model_files.items()}
    variants = _variants(spec, opts)
    for v in variants:
        out = _train(p, opts, v.key, v.model, v)
        trained[v.key] = report.TrainedRow(v.row, out, v.model)
    val = _val_rows(p, opts, spec, trained) if spec.val_diagnosis else {}
    plans = _ablation_plans(p, opts, spec, trained)
    with staged_folder(opts.results) as results:
        summary = score_plans(
            plans, results, split="test", force=True, name="ablations", figures_on=False, staged=False
        )
        report.ablations_markdown(results, summary, val, trained, spec, opts, p.commit, variants, table_models(spec))
    return ExperimentResult(summary.markdown1, [], p.steps.table())


def _val_rows(
    p: Prepared, opts: RunOptions, spec: Experiment, trained: dict[str, report.TrainedRow]
) -> dict[str, dict]:
    """The val diagnosis of every row (and its cleaned maps, for the table models), GT's as reference."""
    import json

    from stages.pipelines.diagnosis import val_diagnosis

    val_dir = opts.data / "ablations_val"
    models = table_models(spec)
    jobs: list[tuple[str, dict]] = [("GT (reference)", {})]
    for key, t in trained.items():
        jobs.append((t.row, {"model_file": t.file}))
        if key in models and spec.cleanup:
            jobs.append((t.row + " + cleanup", {"model_file": t.file, "clean": True}))
    for fill in spec.fills:
        row = FILL_DISPLAY[fill]
        jobs += [(row, {"fill": fill})] + (
            [(row + " + cleanup", {"fill": fill, "clean": True})] if spec.cleanup else []
        )
    out: dict[str, dict] = {}
    for row, kwargs in jobs:
        target = val_dir / (row.lower().replace(" ", "_").replace(",", "").replace("/", "") + ".json")
        inputs = list(p.train_files) + ([kwargs["model_file"]] if "model_file" in kwargs else [])
        extra: dict[str, Any] = {"device": opts.device} if "model_file" in kwargs else {}
        p.steps.run(f"val diagnosis {row}", target, val_diagnosis, inputs, frames_files=p.train_files, out=target,
                    **kwargs, **extra)  # fmt: skip
        out[row] = json.loads(target.read_text())
    return out


def _ablation_plans(
    p: Prepared, opts: RunOptions, spec: Experiment, trained: dict[str, report.TrainedRow]
) -> list[Path]:
    """OL/GT, every trained row, and the cleaned maps of every table model and fill, on test."""
    from stages.pipelines.postprocess import clean_maps_file

    models = table_models(spec)
    plans: list[Path] = []
    for seq in spec.sequences:
        plans.append(plan_own_layers(p, opts, seq, "test"))
        sources: list[tuple[str, Path | None, str | None]] = [
            (key, t.file, None if key in models else t.row) for key, t in trained.items()
        ]
        sources += [(fill, None, None) for fill in spec.fills]
        for key, model, row in sources:
            maps, plan = plan_model_row(p, opts, seq, key, model, "test", row)
            plans.append(plan)
            if spec.cleanup and (key in models or key in spec.fills):
                clean = opts.data / f"{key}_clean_seq{seq:02d}.h5"
                p.steps.run(f"clean {key} seq {seq}", clean, clean_maps_file, [maps], maps_file=maps, out=clean,
                            force=True)  # fmt: skip
                plans.append(plan_maps(p, opts, seq, f"{key}_clean", clean))
    return plans


def run_study(name: str, opts: RunOptions, log: Log) -> str:
    """Study ``name`` (:mod:`stages.experiment.studies`) on what the tables are made from: the
    preparation of :data:`~stages.experiment.spec.TABLE1` (synth, render, train), every table
    model's val maps and calibration, then the study as one more step of the memo (rerun when an
    input's content, the study or its version changes); ``results/studies/NAME.md`` and its
    pictures. Returns the study's Markdown."""
    from stages.experiment.spec import TABLE1
    from stages.experiment.studies import StudyInputs, picture_path, study, write_study

    s = study(name)
    p = prepare(TABLE1, opts, log)
    calibrations = {key: calibration_of(p, opts, TABLE1, key) for key in p.model_files}
    val_maps = {key: [opts.data / f"{key}_val_seq{seq:02d}.h5" for seq in TABLE1.sequences] for key in p.model_files}
    frames = {seq: p.frames[seq] for seq in TABLE1.sequences}
    work = opts.data / "studies"
    study_inputs = StudyInputs(frames, dict(p.model_files), val_maps, calibrations, work, opts.device)
    out = work / f"{s.name}.md"
    files = [*frames.values(), *p.model_files.values(), *(m for v in val_maps.values() for m in v),
             *calibrations.values()]  # fmt: skip
    p.steps.run(f"study {name}", out, write_study, files, identity={"study": name, "version": s.version},
                study_name=name, out=out, study_inputs=study_inputs)  # fmt: skip
    with staged_folder(opts.results) as results:
        target = results / "studies"
        target.mkdir(exist_ok=True)
        for src in [out, *sorted(work.glob(f"{picture_path(out, '*').name}"))]:
            shutil.copyfile(src, target / src.name)
    return out.read_text(encoding="utf-8")


def run_release(out_dir: Path, opts: RunOptions, log: Log) -> ReleaseResult:
    """``make weights``: the tables' preparation (synth, render, train, release) and every table
    model's calibration, copied into ``out_dir`` with their manifest."""
    from stages.experiment.spec import TABLE1
    from stages.pipelines.release import write_release

    if opts.from_weights is not None:
        raise ValueError("a release is made from training, not from released weights")
    p = prepare(TABLE1, opts, log)
    calibrations = {key: calibration_of(p, opts, TABLE1, key) for key in p.model_files}
    return write_release(out_dir, p.model_files, calibrations)


def run_experiment(spec: Experiment, opts: RunOptions, log: Log) -> ExperimentResult:
    """Run ``spec`` (its ``name`` picks the report)."""
    if spec.name == "ablations":
        return run_ablations(spec, opts, log)
    return run_table1(spec, opts, log)
