"""Released weights (``weights/``): each table model's generator alone, its risk calibration, and
a manifest that says how they were made and how to check them.

A released model is an ``occplan.model`` file whose ``parts`` is ``generator``
(:mod:`stages.io.model_artifact`): the discriminators and PatchNCE heads are training state and
stay in ``models/``. The manifest (``weights/manifest.json``) names, per model, the file and its
SHA-256, the SHA-256 of its weights and of its configs (:func:`weights_sha256`,
:func:`config_sha256`: these do not change with the file's creation time or paths, so a
retraining on the same CPU kind reproduces them), the storage dtype, the command and commit that
trained it, its training frames and sequences, its val figures, and its calibration file.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import platform
import shutil
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from stages.core.errors import InputError
from stages.io import artifacts as A
from stages.io.calibration import read_calibration
from stages.io.model_artifact import model_parts, model_provenance, read_model, write_model

#: Models whose released generator is stored in float16. Pix2Pix's 256 px U-Net is 10.5 MB in
#: float32, over :data:`MAX_FILE_BYTES`; the others fit in float32 and are released bit for bit.
HALF_PRECISION: frozenset[str] = frozenset({"pix2pix"})
#: The largest released file, and the whole set (models and calibrations), in bytes.
MAX_FILE_BYTES = 10_000_000
MAX_SET_BYTES = 30_000_000
MANIFEST = "manifest.json"
MANIFEST_FORMAT = "occplan.weights-manifest"
MANIFEST_VERSION = 1
#: The training log's val figures a manifest repeats (the last epoch's).
VAL_FIGURES = ("val_road_iou_unknown", "val_miou_unknown", "val_branch_f1_pct", "val_road_islands_per_km2")


def release_state(state: Mapping[str, torch.Tensor], *, half: bool) -> dict[str, torch.Tensor]:
    """The generator entries of a model's state dict (``generator.*``), float tensors in float16
    when ``half``; other dtypes (a BatchNorm step counter) as they are."""
    out = {}
    for name, t in state.items():
        if name.startswith("generator."):
            out[name] = t.detach().cpu().half() if half and t.is_floating_point() else t.detach().cpu()
    return out


def weights_sha256(state: Mapping[str, torch.Tensor]) -> str:
    """Hex SHA-256 of a state dict: every entry in name order, its name, dtype, shape and bytes."""
    h = hashlib.sha256()
    for name in sorted(state):
        arr = np.ascontiguousarray(state[name].detach().cpu().numpy())
        h.update(f"{name}|{arr.dtype.str}|{arr.shape}|".encode())
        h.update(arr.tobytes())
    return h.hexdigest()


def config_sha256(model: str, config: Mapping[str, Any], train: Mapping[str, Any]) -> str:
    """Hex SHA-256 of a model's name, network config and training config (canonical JSON)."""
    text = json.dumps({"model": model, "config": config, "train": train}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def release_model_file(model_file: Path, out: Path, *, half: bool) -> None:
    """Write ``out``: the generator of the trained ``model_file`` (float16 when ``half``), with
    the trained file's configs, log, params and training inputs."""
    name, config, train, state, geom, log = read_model(model_file)
    params, inputs = model_provenance(model_file)
    params = {**params, "released_from": A.sha256_file(model_file), "storage": "float16" if half else "float32"}
    write_model(out, name, config, train, release_state(state, half=half), geom, log, params, inputs, force=True,
                parts="generator")  # fmt: skip


def _finite(v: Any) -> Any:
    return None if isinstance(v, float) and not math.isfinite(v) else v


def release_entry(weights_file: Path, calibration_file: Path | None) -> dict[str, Any]:
    """The manifest entry of one released file (and its calibration), read from the files."""
    if model_parts(weights_file) != "generator":
        raise InputError(weights_file, "is a training file (generator, discriminator, heads), not a released one")
    name, config, train, state, _, log = read_model(weights_file)
    params, inputs = model_provenance(weights_file)
    last = log[-1] if log else {}
    entry: dict[str, Any] = {
        "file": weights_file.name,
        "bytes": weights_file.stat().st_size,
        "sha256": A.sha256_file(weights_file),
        "weights_sha256": weights_sha256(state),
        "config_sha256": config_sha256(name, config, train),
        "storage": params.get("storage", "float32"),
        "generator_parameters": int(sum(t.numel() for t in state.values() if t.is_floating_point())),
        "trained_by": {
            k: params.get(k)
            for k in ("command", "commit", "preset", "epochs", "batch_size", "precision", "device", "world_size")
        },  # fmt: skip
        "training_frames": [{"path": Path(str(i.get("path"))).name, "sha256": i.get("sha256")} for i in inputs],
        "training_sequences": params.get("sequences", []),
        "val": {k.removeprefix("val_"): _finite(last.get(k)) for k in VAL_FIGURES if k in last},
        "val_epoch": last.get("epoch"),
    }
    if calibration_file is not None:
        read_calibration(calibration_file)  # checked: a release never ships a damaged calibration
        entry["calibration"] = {"file": calibration_file.name, "bytes": calibration_file.stat().st_size,
                                "sha256": A.sha256_file(calibration_file)}  # fmt: skip
    return entry


@dataclass(frozen=True)
class ReleaseResult:
    """What :func:`write_release` wrote, and how its hashes compare with the manifest it replaced."""

    manifest: dict[str, Any]
    #: ``model: "what differs"`` for each model whose weights or config hash differs from the
    #: previous manifest's (empty when there was none, or all agree).
    changed: dict[str, str]
    previous: bool


def write_release(out_dir: Path, released: Mapping[str, Path], calibrations: Mapping[str, Path],
                  cpu: str | None = None) -> ReleaseResult:  # fmt: skip
    """Copy the released files and calibrations into ``out_dir`` and write its manifest; compare
    each model's weights and config hashes with the manifest there before."""
    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        before = read_manifest(out_dir)
    except InputError:
        before = None
    for src in [*released.values(), *calibrations.values()]:
        if src.resolve() != (out_dir / src.name).resolve():
            tmp = out_dir / f".{src.name}.partial"
            shutil.copyfile(src, tmp)
            os.replace(tmp, out_dir / src.name)
    models = {
        name: release_entry(out_dir / f.name, out_dir / calibrations[name].name if name in calibrations else None)
        for name, f in released.items()
    }
    manifest = {"format": MANIFEST_FORMAT, "version": MANIFEST_VERSION, "cpu": cpu or cpu_kind(),
                "models": models}  # fmt: skip
    check_sizes(out_dir, manifest)
    for name, text in ((MANIFEST, json.dumps(manifest, indent=2, sort_keys=True) + "\n"),
                       ("README.md", manifest_markdown(manifest))):  # fmt: skip
        tmp = out_dir / f".{name}.partial"
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, out_dir / name)
    changed: dict[str, str] = {}
    if before is not None:
        for name, e in models.items():
            old = before["models"].get(name)
            if old is None:
                changed[name] = "not in the previous manifest"
                continue
            what = [k for k in ("weights_sha256", "config_sha256") if old.get(k) != e[k]]
            if what:
                changed[name] = " and ".join(f"{k} {old.get(k, '')[:12]} -> {e[k][:12]}" for k in what)
    return ReleaseResult(manifest, changed, before is not None)


def manifest_markdown(manifest: Mapping[str, Any]) -> str:
    """``weights/README.md``: the manifest for a reader, and how to use and remake the weights."""
    lines = [
        "# Released weights",
        "",
        "Written by `make weights` (`occplan reproduce --write-weights weights`) from the manifest beside it",
        "(`manifest.json`: every hash, the training frames and sequences). Each file is the generator",
        "of one table model of the quick preset, trained on the synthetic town's sequences 0, 2 and 3",
        "(never the held-out 9 that `make demo` drives), and its risk calibration, fitted on val.",
        "",
        f"Trained on: {manifest.get('cpu', '?')}.",
        "",
        "| model | file | MB | storage | generator parameters | val road IoU, unseen | val branch F1 % | trained at |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, e in manifest["models"].items():
        val = e.get("val", {})
        iou, f1 = val.get("road_iou_unknown"), val.get("branch_f1_pct")
        commit = str((e.get("trained_by") or {}).get("commit") or "not recorded")[:12]
        lines.append(f"| {name} | `{e['file']}` | {e['bytes'] / 1e6:.1f} | {e['storage']} | "
                     f"{e['generator_parameters']:,} | {'N/A' if iou is None else f'{iou:.3f}'} | "
                     f"{'N/A' if f1 is None else f'{f1:.1f}'} | {commit} |")  # fmt: skip
    lines += [
        "",
        "```bash",
        "occplan inpaint --model weights/ours.h5 --frames data/frames_seq09.h5 --split all --out ours.h5",
        "occplan plan --map ours.h5 --mode risk --calibration weights/ours.calibration.h5",
        "make reproduce-table1 FROM=weights   # the tables from these files, no training",
        "make weights                         # retrain them; says whether the hashes held",
        "```",
        "",
        "`weights_sha256` and `config_sha256` hash the numbers and the configs, not the files: a",
        'retraining on the same CPU kind reproduces them (docs/models.md, "Released weights").',
    ]
    return "\n".join(lines) + "\n"


def check_sizes(out_dir: Path, manifest: Mapping[str, Any]) -> None:
    """Refuse a release over :data:`MAX_FILE_BYTES` per file or :data:`MAX_SET_BYTES` in all."""
    total = 0
    for e in manifest["models"].values():
        for item in (e, e.get("calibration")):
            if item is None:
                continue
            if item["bytes"] > MAX_FILE_BYTES:
                raise InputError(out_dir / item["file"], f"is {item['bytes']:,} bytes, over the {MAX_FILE_BYTES:,} "
                                 "a released file may weigh")  # fmt: skip
            total += item["bytes"]
    if total > MAX_SET_BYTES:
        raise InputError(out_dir, f"the release is {total:,} bytes, over the {MAX_SET_BYTES:,} of a set")


def cpu_kind() -> str:
    """The CPU kind that training numerics depend on: architecture, model name, native bf16."""
    name = platform.machine()
    try:
        info = Path("/proc/cpuinfo").read_text(errors="replace")
        model = next((ln.split(":", 1)[1].strip() for ln in info.splitlines() if ln.startswith("model name")), "")
        flags = next((ln.split(":", 1)[1].split() for ln in info.splitlines() if ln.startswith("flags")), [])
        bf16 = "avx512_bf16" in flags or "amx_bf16" in flags
        avx = "avx512f" if "avx512f" in flags else "avx2" if "avx2" in flags else "no avx2"
        return f"{name} {model}, {avx}, {'native' if bf16 else 'no native'} bf16"
    except OSError:
        return name


def read_manifest(weights_dir: Path) -> dict[str, Any]:
    """The checked manifest of a release folder; one clear line when it is missing or damaged."""
    path = weights_dir / MANIFEST
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(path, "does not exist: not a release folder (make weights writes one)") from None
    except (OSError, ValueError, UnicodeDecodeError):
        raise InputError(path, "is not a JSON manifest") from None
    if not isinstance(manifest, dict) or manifest.get("format") != MANIFEST_FORMAT:
        raise InputError(path, f"is not an {MANIFEST_FORMAT} file")
    if manifest.get("version") != MANIFEST_VERSION:
        raise InputError(path, f"is version {manifest.get('version')!r}; this occplan reads {MANIFEST_VERSION}")
    models = manifest.get("models")
    entries_ok = isinstance(models, dict) and all(
        isinstance(e, dict) and isinstance(e.get("file"), str) and isinstance(e.get("sha256"), str)
        for e in models.values()
    )
    if not entries_ok:
        raise InputError(path, "is damaged: its models are not entries with a file and a sha256")
    return manifest


def released_files(weights_dir: Path, names: list[str]) -> tuple[dict[str, Path], dict[str, Path]]:
    """({model: released file}, {model: calibration file}) of a release folder, each file's
    SHA-256 checked against the manifest (one line naming the file that differs or is missing)."""
    manifest = read_manifest(weights_dir)
    models: dict[str, Path] = {}
    calibrations: dict[str, Path] = {}
    for name in names:
        entry = manifest["models"].get(name)
        if entry is None:
            raise InputError(weights_dir / MANIFEST, f"has no released {name} model")
        items = [(models, entry)] + ([(calibrations, entry["calibration"])] if "calibration" in entry else [])
        for into, item in items:
            path = weights_dir / str(item["file"])
            if not path.is_file():
                raise InputError(path, f"is missing: {MANIFEST} lists it")
            if A.sha256_file(path) != item.get("sha256"):
                raise InputError(path, f"is not the file {MANIFEST} lists (its SHA-256 differs)")
            into[name] = path
    return models, calibrations
