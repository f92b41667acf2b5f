"""File-level model stages: ``occplan train`` (frames files -> ``occplan.model``) and
``occplan inpaint`` (model + frames file -> ``occplan.maps``)."""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from stages.core.errors import InputError, first_line
from stages.core.geometry import BevGeometry
from stages.core.splits import split_rows
from stages.io import artifacts as A
from stages.io.frames import open_frames, sequence_identity
from stages.io.maps import create_map_stacks, create_maps, set_inference, write_map_frames
from stages.io.model_artifact import model_parts, read_model, write_model
from stages.io.parts import FrameParts, frame_ranges, run_key
from stages.models.base import InpaintModel
from stages.models.data import load_pairs
from stages.models.inference import inpaint_all, measure_fps, predict_maps
from stages.models.registry import (
    PRESETS,
    SPECS,
    TrainConfig,
    build_model,
    config_from_dict,
    display_name,
    model_config,
)
from stages.models.training import cpu_bf16_native, init_distributed, train, training_precision


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise InputError(None, "--device cuda was asked for, but no CUDA device is available")
    if name not in ("cpu", "cuda"):
        raise InputError(None, f"--device must be auto, cpu or cuda, not {name!r}")
    if name == "cuda":
        return torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
    return torch.device(name)


def _resume_decision(
    run_dir: Path, model_name: str, key: str, *, resume: bool, force: bool, continue_same_run: bool = False
) -> bool:
    """Whether to continue from ``run_dir/last.pt``; refuses a checkpoint that does not fit."""
    ckpt, record_path = run_dir / "last.pt", run_dir / "run.json"
    try:
        record = json.loads(record_path.read_text())
    except (OSError, ValueError):
        record = {}
    # A finished run is not continued: its output was replaced for a reason the key may not see.
    interrupted = ckpt.exists() and not record.get("finished") and record.get("model") == model_name
    if force and not resume and not (continue_same_run and interrupted and record.get("key") == key):
        for p in (ckpt, record_path, run_dir / "losses.csv"):
            p.unlink(missing_ok=True)
        return False
    if not ckpt.exists():
        return False
    if record.get("model", model_name) != model_name:
        raise InputError(run_dir, f"holds a checkpoint of a {record['model']} model, not {model_name}; "
                         "pick another --run-dir or pass --force to start over")  # fmt: skip
    if resume or record.get("key") == key:
        return True
    raise InputError(
        run_dir, "holds a checkpoint of another training configuration or other frames; pass --resume to continue "
        "it anyway, --force to start over, or pick another --run-dir",
    )  # fmt: skip


def _write_run_record(run_dir: Path, model_name: str, key: str, *, finished: bool = False) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    tmp = run_dir / "run.json.partial"
    tmp.write_text(json.dumps({"model": model_name, "key": key, "finished": finished}))
    os.replace(tmp, run_dir / "run.json")


def resolve_training(
    model_name: str, preset: str, *, epochs: int | None = None, batch_size: int | None = None,
    seed: int | None = None, overrides: Mapping[str, Any] | None = None,
) -> tuple[Any, TrainConfig]:  # fmt: skip
    """The model config and the schedule a training runs with: the preset's, then the options.

    ``epochs`` keeps the preset's shape (half at a constant lr, half decaying to 0).
    """
    tcfg = PRESETS[preset].train
    if batch_size is not None:
        tcfg = replace(tcfg, batch_size=batch_size)
    if seed is not None:
        tcfg = replace(tcfg, seed=seed)
    if epochs is not None:
        tcfg = replace(tcfg, epochs_constant=(epochs + 1) // 2, epochs_decay=epochs // 2)
    return model_config(model_name, preset, **dict(overrides or {})), tcfg


@dataclass
class TrainSummary:
    model: str
    params: int
    train_frames: int
    val_frames: int
    epochs_run: int
    seconds: float
    images_per_s: float
    last: dict
    out: Path
    main_process: bool
    precision: str = "fp32"


def val_map_figures(work_geom: BevGeometry) -> Callable[[np.ndarray, np.ndarray, np.ndarray], dict[str, float]]:
    """The per-epoch validation figures of ``occplan train``: class IoU on unseen pixels, speckle
    and skeleton branches of the predicted work-size maps (:func:`stages.metrics.map_quality.map_quality`);
    GT's branches are computed once, on the first epoch."""
    from stages.metrics.map_quality import MapBranches, map_branches, map_quality
    from stages.models.common import N_KNOWN

    gt_branches: list[MapBranches] = []

    def figures(pred: np.ndarray, x: np.ndarray, y: np.ndarray) -> dict[str, float]:
        if not gt_branches:
            gt_branches.append(map_branches(y, work_geom, "gt"))
        return map_quality(pred, x, y, work_geom, N_KNOWN, gt_branches[0])

    return figures


def train_model(
    model_name: str,
    frames_files: list[Path],
    out: Path,
    *,
    preset: str = "quick",
    epochs: int | None = None,
    batch_size: int | None = None,
    device: str = "auto",
    resume: bool = False,
    run_dir: Path | None = None,
    seed: int | None = None,
    force: bool = False,
    continue_same_run: bool = False,
    overrides: Mapping[str, Any] | None = None,
    checkpoint_every_s: float = 600.0,
    progress: Callable[[int, int, dict], None] | None = None,
    on_epoch: Callable[[dict, int], None] | None = None,
    on_resumed: Callable[[Path], None] | None = None,
    provenance: Mapping[str, str] | None = None,
) -> TrainSummary:
    """Train ``model_name`` on the train split of ``frames_files`` and write ``out`` (occplan.model).

    ``provenance`` (e.g. the command and the code's commit) is stored in the file's params, where
    a release's manifest reads it.

    The run directory (default ``<out stem>.run/``) holds ``last.pt`` and ``run.json``. A rerun of
    the same configuration on the same frames continues from ``last.pt`` by itself (an interrupted
    run resumes); ``resume`` continues a checkpoint of the same model even if the configuration
    changed (e.g. more epochs); ``force`` starts over. ``force`` with ``continue_same_run``
    replaces ``out`` but continues a checkpoint of this exact run (same model, configs, frames
    and world size; bit for bit the same result on CPU), so a rerun of an interrupted
    ``occplan reproduce`` resumes its training; a checkpoint of another run, or of a run that
    finished, is discarded.
    """
    if out.exists() and not force and not resume:
        raise InputError(out, "already exists; pass --force to replace it (or --resume to continue its run)")
    dev = resolve_device(device)
    mcfg, tcfg = resolve_training(model_name, preset, epochs=epochs, batch_size=batch_size, seed=seed,
                                  overrides=overrides)  # fmt: skip
    train_x, train_y, geom = load_pairs(frames_files, "train", tcfg.work_px)
    sequences = []
    for p in frames_files:
        with open_frames(p) as f:
            sequences.append(sequence_identity(f))
    try:
        val_x, val_y, _ = load_pairs(frames_files, "val", tcfg.work_px)
    except InputError:
        val_x, val_y = np.zeros((0, *train_x.shape[1:]), np.uint8), np.zeros((0, *train_x.shape[1:]), np.uint8)
    if tcfg.val_frames and len(val_x) > tcfg.val_frames:  # evenly spread, the same every epoch
        keep = np.linspace(0, len(val_x) - 1, tcfg.val_frames).astype(int)
        val_x, val_y = val_x[keep], val_y[keep]
    torch.manual_seed(tcfg.seed)
    np.random.seed(tcfg.seed)
    model = build_model(model_name, mcfg)
    run_dir = run_dir or out.with_name(out.stem + ".run")
    inputs = [A.input_record(p) for p in frames_files]
    world = int(os.environ.get("WORLD_SIZE", "1"))
    precision = training_precision(tcfg, dev)
    # The precision is part of the run: a checkpoint of a bf16 run does not continue in fp32 on
    # a CPU without native bf16 (the result would be neither run's).
    key = run_key({"model": model_name, "config": asdict(mcfg), "train": asdict(tcfg), "world_size": world,
                   "precision": precision, "inputs": [i["sha256"] for i in inputs]})  # fmt: skip
    resume = _resume_decision(run_dir, model_name, key, resume=resume, force=force,
                              continue_same_run=continue_same_run)  # fmt: skip
    if resume and on_resumed is not None:
        on_resumed(run_dir / "last.pt")
    if init_distributed(dev).main:
        _write_run_record(run_dir, model_name, key)
    res = train(
        model, (train_x, train_y), (val_x, val_y), tcfg, run_dir, device=dev, resume=resume, progress=progress,
        on_epoch=on_epoch, checkpoint_every_s=checkpoint_every_s,
        val_figures=val_map_figures(BevGeometry(train_x.shape[-1], geom.m_per_px * geom.size_px / train_x.shape[-1])),
    )  # fmt: skip
    dd = init_distributed(dev)
    if dd.main:
        params = {"model": model_name, "preset": preset, "epochs": tcfg.epochs, "batch_size": tcfg.batch_size,
                  "device": str(dev), "world_size": dd.world, "run_dir": str(run_dir),
                  "precision": precision, "sequences": sequences, **dict(provenance or {})}  # fmt: skip
        write_model(
            out, model_name, asdict(mcfg), asdict(tcfg), model.state_dict(), geom, res.log, params,
            inputs, force=True,
        )  # fmt: skip
        _write_run_record(run_dir, model_name, key, finished=True)
    n_params = sum(p.numel() for p in model.generator_parameters())
    last = res.log[-1] if res.log else {}
    return TrainSummary(model_name, n_params, len(train_x), len(val_x), res.epochs_run, res.seconds, res.images_per_s,
                        last, out, dd.main, precision)  # fmt: skip


def _kind(t: torch.Tensor) -> str:
    return f"{str(t.dtype).removeprefix('torch.')} {tuple(t.shape)}"


def load_trained(path: Path, device: torch.device) -> tuple[InpaintModel, TrainConfig, BevGeometry, str]:
    """The model of an ``occplan.model`` file, its training config, frames geometry and name."""
    name, cfg, tcfg, state, geom, _ = read_model(path)
    if name not in SPECS:
        raise InputError(path, f"holds a model of unknown kind {name!r}")
    # Sizes come from the file: refuse absurd ones before allocating (a file must not exhaust memory).
    if any(isinstance(v, (int, float)) and not isinstance(v, bool) and abs(v) > 10_000 for v in cfg.values()):
        raise InputError(path, "has network sizes beyond any occplan preset (a value above 10,000)")
    try:
        model = build_model(name, config_from_dict(name, cfg))
        train_cfg = TrainConfig(**{k: v for k, v in tcfg.items() if k in TrainConfig.__dataclass_fields__})
        # load_state_dict would cast weights of another dtype (u1 -> float: zeroed layers) without a word.
        own = model.state_dict()
        generator_only = model_parts(path) == "generator"
        for key, tensor in state.items():
            if key in own and generator_only and tensor.dtype == torch.float16 and own[key].dtype == torch.float32:
                state[key] = tensor.float()  # released in half precision: widening is exact
            elif key in own and (tensor.dtype != own[key].dtype or tensor.shape != own[key].shape):
                raise InputError(path, f"weight {key!r} is {_kind(tensor)}, a {name} model has {_kind(own[key])}")
        missing, unexpected = model.load_state_dict(state, strict=False)
    except (TypeError, ValueError, RuntimeError) as err:  # bad config values, or weights of other shapes
        raise InputError(path, f"does not describe a loadable {name} model ({first_line(err)})") from None
    if generator_only:  # a released file: the discriminator and heads are training state, not shipped
        missing = [k for k in missing if k.startswith("generator.")]
    if missing or unexpected:
        raise InputError(
            path, f"weights do not fit a {name} model ({len(missing)} missing, {len(unexpected)} unexpected)"
        )
    model.to(device).eval()
    return model, train_cfg, geom, name


def _slicer(frames: np.ndarray) -> Callable[[int, int], np.ndarray]:
    """``(i, j) -> frames[i:j]``: how :func:`inpaint_all` reads its scans."""
    return lambda i, j: frames[i:j]


def _offset(progress: Callable[[int, int], None] | None, done: int, total: int) -> Callable[[int, int], None] | None:
    """A progress callback of one range that reports the whole run's count (``done`` frames before it)."""
    if progress is None:
        return None
    return lambda k, _: progress(done + k, total)


@dataclass
class InpaintSummary:
    frames: int
    fps: float
    device: str
    bf16: bool
    bf16_agreement: float | None
    out: Path
    resumed_frames: int = 0
    #: ``--bf16`` was asked for on a CPU that only emulates bf16 (several times slower): fp32 kept.
    bf16_emulated: bool = False
    #: One line when the frames render a sequence the model trained on (its scores are not
    #: those of a town it never saw), else None.
    trained_on: str | None = None


def trained_on_warning(model_file: Path, frames_file: Path, identity: dict[str, object]) -> str | None:
    """A one-line warning when ``frames_file`` (of :func:`~stages.io.frames.sequence_identity`
    ``identity``) renders a sequence ``model_file`` trained on, read from the model's
    provenance: the same source, sequence and dataset root, or the very file."""
    from stages.io.model_artifact import training_provenance

    seqs, shas = training_provenance(model_file)

    def same(s: dict) -> bool:
        roots = {str(Path(str(r)).resolve()) if r else "" for r in (s.get("root"), identity.get("root"))}
        return s.get("source") == identity["source"] and s.get("seq") == identity["seq"] and len(roots) == 1

    if not any(same(s) for s in seqs) and A.sha256_file(frames_file) not in shas:
        return None
    return (f"{frames_file} renders {identity['source']} sequence {identity['seq']}, which {model_file} was trained "
            "on (its train split): these maps are not of a town the model never saw")  # fmt: skip


#: Frames per resumable part of ``occplan inpaint``.
INPAINT_RANGE_FRAMES = 256


def _maps_part_datasets(size: int) -> dict[str, tuple[type, tuple[int, ...]]]:
    return {"pred": (np.uint8, (size, size)), "road_prob": (np.float16, (size, size))}


def inpaint_file(
    model_file: Path, frames_file: Path, out: Path, *, split: str = "test", device: str = "auto", bf16: bool = False,
    force: bool = False, progress: Callable[[int, int], None] | None = None, fps_runs: int = 20,
    row: str | None = None,
) -> InpaintSummary:  # fmt: skip
    """Inpaint the ``split`` frames of ``frames_file`` with ``model_file`` into ``out``
    (occplan.maps); ``row`` names the maps in the tables (default: the model's display name)."""
    if out.exists() and not force:
        raise InputError(out, "already exists; pass --force to replace it")
    dev = resolve_device(device)
    model, tcfg, model_geom, name = load_trained(model_file, dev)
    with open_frames(frames_file) as f:
        trained_on = trained_on_warning(model_file, frames_file, sequence_identity(f))
        geom = A.geometry_of(f)
        if geom != model_geom:
            raise InputError(
                model_file, f"was trained on {model_geom.size_px} px at {model_geom.m_per_px} m/px BEV images, "
                f"{frames_file} has {geom.size_px} px at {geom.m_per_px} m/px",
            )  # fmt: skip
        rows = split_rows(f["split"][...], split)
        if len(rows) == 0:
            raise InputError(frames_file, f"has no {split} frames")
        ids = f["frame"][...][rows]
        sample = f["lidar"][rows[: min(16, len(rows))]]
        n, size = len(rows), geom.size_px
        agreement = None
        emulated = bf16 and dev.type == "cpu" and not cpu_bf16_native()
        bf16 = bf16 and not emulated
        if bf16:  # offered only where it keeps the argmax of fp32
            p32, _ = predict_maps(model, sample, tcfg.work_px, dev)
            p16, _ = predict_maps(model, sample, tcfg.work_px, dev, bf16=True)
            agreement = float((p32 == p16).mean())
            bf16 = agreement >= 0.995
        params = {"model_file": str(model_file), "split": split, "bf16": bf16, "bf16_agreement": agreement,
                  "bf16_emulated": emulated}  # fmt: skip
        dev_name = torch.cuda.get_device_name(dev) if dev.type == "cuda" else f"cpu ({torch.get_num_threads()} threads)"
        row = row or display_name(name)
        with create_maps(out, frames_file=frames_file, model=row, geometry=geom, params=params, force=force,
                         model_file=model_file) as m:  # fmt: skip
            # Finished ranges go to <out>.parts/ first, so an interrupted run resumes there.
            key = A.sha256_file(model_file) + A.sha256_file(frames_file)
            parts = FrameParts(out, run_key({**params, "inputs": key}), _maps_part_datasets(size))
            ranges = frame_ranges(n, INPAINT_RANGE_FRAMES)
            finished = parts.done(ranges)
            resumed = sum(b - a for a, b in finished)
            done = resumed
            for a, b in ranges:
                if (a, b) in finished:
                    continue
                lidar = f["lidar"][rows[a:b]]
                pred, road = inpaint_all(model, _slicer(lidar), b - a, tcfg.work_px, dev, bf16=bf16,
                                         progress=_offset(progress, done, n))  # fmt: skip
                parts.write(a, b, {"pred": pred, "road_prob": road})
                done += b - a
            fps = measure_fps(model, sample, tcfg.work_px, dev, bf16=bf16, runs=fps_runs)
            set_inference(m, fps, dev_name)
            create_map_stacks(m, n, size)
            write_map_frames(m, ids)
            parts.copy_into(m, ranges)
    parts.remove()
    return InpaintSummary(n, fps, dev_name, bf16, agreement, out, resumed, emulated, trained_on)
