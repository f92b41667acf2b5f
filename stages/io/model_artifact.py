"""``occplan.model`` artifacts: weights as HDF5 datasets, never pickle.

Root attributes: ``model`` (name), ``config`` (JSON of the model's config dataclass),
``train`` (JSON of the training config), ``classes`` (JSON of the compact class table),
``frames_geometry`` (size and m/px of the frames it was trained on), ``log`` (JSON, one
entry per epoch), ``parts`` (:data:`WEIGHT_PARTS`) plus the contract's root attributes. Group
``weights/`` holds one dataset per ``state_dict`` entry (``.`` in names replaced by ``/``).

A ``training`` file holds every network (generator, discriminator, PatchNCE heads); a
``generator`` file (a released one, ``weights/``) holds ``generator/*`` alone, float32 or
float16: what inference needs, a third of the bytes.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from stages.core.errors import InputError
from stages.core.geometry import BevGeometry
from stages.core.labels import COMPACT_CLASSES
from stages.io.artifacts import create_artifact, create_checked_dataset, geometry_of, open_artifact

#: What a model file's weights hold: every network of the training, or the generator alone.
WEIGHT_PARTS = ("training", "generator")


def class_table() -> list[list[Any]]:
    return [[name, list(ids)] for name, ids in COMPACT_CLASSES]


def write_model(
    out: str | Path, model: str, config: dict, train: dict, state: dict[str, torch.Tensor], geometry: BevGeometry,
    log: list[dict], params: dict, inputs: list[dict], force: bool = True, parts: str = "training",
) -> None:  # fmt: skip
    if parts not in WEIGHT_PARTS:
        raise ValueError(f"parts must be one of {WEIGHT_PARTS}, not {parts!r}")
    with create_artifact(
        out, "occplan.model", stage="train", params=params, inputs=inputs, geometry=geometry, force=force
    ) as f:
        f.attrs["model"] = model
        f.attrs["config"] = json.dumps(config)
        f.attrs["train"] = json.dumps(train)
        f.attrs["classes"] = json.dumps(class_table())
        f.attrs["log"] = json.dumps(log)
        f.attrs["parts"] = parts
        g = f.create_group("weights")
        for name, tensor in state.items():
            create_checked_dataset(g, name.replace(".", "/"), tensor.detach().cpu().numpy(), whole=True)


def model_parts(path: str | Path) -> str:
    """The file's :data:`WEIGHT_PARTS` entry ("training" for a file written before they were named)."""
    with open_artifact(path, "occplan.model") as f:
        return _parts(path, f)


def _parts(path: str | Path, f: Any) -> str:
    parts = f.attrs.get("parts", "training")
    if parts not in WEIGHT_PARTS:
        raise InputError(path, f"is damaged: its parts attribute is {parts!r}, not one of {', '.join(WEIGHT_PARTS)}")
    return str(parts)


def read_model(path: str | Path) -> tuple[str, dict, dict, dict[str, torch.Tensor], BevGeometry, list[dict]]:
    """(model name, config, train config, state dict, frames geometry, log), checked. A
    ``generator`` file's state holds ``generator.*`` entries only."""
    with open_artifact(path, "occplan.model") as f:
        parts = _parts(path, f)
        try:
            classes = json.loads(f.attrs.get("classes", "[]"))
            config, train = json.loads(f.attrs["config"]), json.loads(f.attrs["train"])
            log = json.loads(f.attrs.get("log", "[]"))
        except (ValueError, TypeError):
            raise InputError(path, "is damaged: its config, train, classes or log attribute is not JSON") from None
        if classes != class_table():
            raise InputError(path, "was trained on another class set than this occplan's label table")
        if not isinstance(config, dict) or not isinstance(train, dict):
            raise InputError(path, "is damaged: its config and train attributes are not JSON objects")
        state: dict[str, torch.Tensor] = {}

        def visit(name: str, obj: object) -> None:
            if hasattr(obj, "dtype"):
                try:
                    arr = np.asarray(obj[...])  # type: ignore[index]
                except (OSError, RuntimeError):
                    raise InputError(path, f"is damaged: weight {name!r} cannot be read") from None
                if arr.dtype.kind not in "fiub":  # opaque, object or string data is never turned into weights
                    raise InputError(path, f"weight {name!r} is not a numeric array (dtype {arr.dtype})")
                if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
                    raise InputError(path, f"weight {name!r} holds NaN or infinite values")
                # ascontiguousarray makes a 0-d array 1-d: keep the stored shape (a BatchNorm step counter is 0-d)
                state[name.replace("/", ".")] = torch.from_numpy(np.ascontiguousarray(arr).reshape(arr.shape))

        if "weights" not in f:
            raise InputError(path, "has no weights group")
        f["weights"].visititems(visit)
        if parts == "generator" and any(not k.startswith("generator.") for k in state):
            raise InputError(path, "says it holds the generator alone but has weights of other networks")
        return str(f.attrs["model"]), config, train, state, geometry_of(f), log


def model_provenance(path: str | Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """(params, inputs) of a model file, checked JSON (a params object, a list of input records)."""
    with open_artifact(path, "occplan.model") as f:
        try:
            params = json.loads(f.attrs.get("params", "{}"))
            inputs = json.loads(f.attrs.get("inputs", "[]"))
        except (ValueError, TypeError):
            raise InputError(path, "is damaged: its params or inputs attribute is not JSON") from None
    params = params if isinstance(params, dict) else {}
    inputs = [i for i in inputs if isinstance(i, dict)] if isinstance(inputs, list) else []
    return params, inputs


def training_provenance(path: str | Path) -> tuple[list[dict], set[str]]:
    """The sequences a model trained on (``params.sequences``: source, seq, root; empty for a
    model file written before they were recorded) and its input files' SHA-256."""
    params, inputs = model_provenance(path)
    seqs = params.get("sequences", [])
    shas = {str(i.get("sha256")) for i in inputs}
    return [s for s in seqs if isinstance(s, dict)] if isinstance(seqs, list) else [], shas
