"""The models by name, and the training presets: the one place their sizes and schedules live."""

from __future__ import annotations

import importlib
from dataclasses import dataclass, fields, replace
from typing import Any

from stages.core.catalog import PRESET_NAMES
from stages.models.base import InpaintModel
from stages.models.spec import ModelSpec

#: Every model's module (each ends with ``SPEC = ModelSpec(...)``): a new model is its file
#: and one line here.
MODEL_MODULES: tuple[str, ...] = (
    "stages.models.deepfillv2",
    "stages.models.pix2pix",
    "stages.models.pix2pixhd",
    "stages.models.ours",
)

#: The registered models by name.
SPECS: dict[str, ModelSpec] = {}


def register(spec: ModelSpec) -> ModelSpec:
    """Add a model (the registry does it for :data:`MODEL_MODULES`; a test may add a trial one)."""
    if spec.name in SPECS and SPECS[spec.name] is not spec:
        raise ValueError(f"a model named {spec.name!r} is registered already")
    SPECS[spec.name] = spec
    return spec


def unregister(name: str) -> None:
    """Remove a model added with :func:`register` (tests)."""
    SPECS.pop(name, None)


for _module in MODEL_MODULES:
    register(importlib.import_module(_module).SPEC)


def model_names() -> list[str]:
    """The registered models in table order."""
    return sorted(SPECS, key=lambda n: (SPECS[n].order, n))


def display_name(name: str) -> str:
    """A model's row in the tables (the name itself for an unknown model)."""
    spec = SPECS.get(name)
    return spec.display if spec else name


def spec_of(name: str) -> ModelSpec:
    """The spec of a registered model.

    Raises
    ------
    ValueError
        For a name no module registered.
    """
    if name not in SPECS:
        raise ValueError(f"unknown model {name!r}; choose from {', '.join(model_names())}")
    return SPECS[name]


@dataclass(frozen=True)
class TrainConfig:
    """Schedule and data options shared by every model.

    Attributes
    ----------
    epochs_constant, epochs_decay : int
        lr constant, then linear to 0 (the paper: 100 + 100).
    work_px : int
        Side the networks see; frames are pooled down to it (class-aware) and predictions
        are expanded back to the frames' size. 0: the frames' own size (no pooling; a network
        may still run part of itself at half size and bring its output back with a learned
        full-size branch, :mod:`stages.models.full_size`).
    images_per_epoch : int
        Images an epoch visits (a fresh random subset each epoch); 0 = every train frame.
        Lets the quick preset train for a fixed time however many frames the data has.
    cpu_bf16 : bool
        bfloat16 autocast on a CPU that runs bf16 natively (AMX / AVX-512 BF16: the quick
        models train ~1.6x faster; docs/models.md has the agreement check); on any other CPU
        the training runs in fp32, where emulated bf16 is ~9x slower
        (:func:`stages.models.training.training_precision`).
    val_frames : int
        Validation each epoch on at most this many val frames (evenly spread); 0 = all.
    """

    epochs_constant: int = 100
    epochs_decay: int = 100
    batch_size: int = 1
    lr: float = 2e-4
    beta1: float = 0.5
    beta2: float = 0.999
    work_px: int = 256
    seed: int = 0
    images_per_epoch: int = 0
    cpu_bf16: bool = False
    val_frames: int = 0

    @property
    def epochs(self) -> int:
        return self.epochs_constant + self.epochs_decay


@dataclass(frozen=True)
class Preset:
    """A training schedule and which network sizes every model takes under it.

    Attributes
    ----------
    train : TrainConfig
        The schedule.
    sizes : str
        ``"reference"``: each model's config defaults (the paper's networks); ``"quick"``:
        each spec's :attr:`~stages.models.spec.ModelSpec.quick` overrides.
    """

    train: TrainConfig
    sizes: str = "reference"


#: ``paper``: the paper's schedule and the reference network sizes at 256 px (a GPU job).
#: ``quick``: CPU-sized networks whose outputs have the frames' size (256 px: each model's
#: core runs at half size or is a small full-size network, plus a full-size branch; the spec's
#: ``quick`` sizes) and a short schedule that still learns: 6 epochs of 1,200 images drawn
#: afresh from the train split each epoch (7,200 images per model, whatever the data's size),
#: bfloat16 autocast where the CPU runs it natively; the discriminators are kept small on
#: purpose (at ngf 16 a 64-channel D was ~80 % of a step) and judge the full-size maps.
PRESETS: dict[str, Preset] = {
    "paper": Preset(TrainConfig()),
    "quick": Preset(
        TrainConfig(
            epochs_constant=3,
            epochs_decay=3,
            batch_size=4,
            lr=2e-4,
            work_px=0,
            images_per_epoch=1200,
            cpu_bf16=True,
            val_frames=400,
        ),
        sizes="quick",
    ),
}
assert set(PRESETS) == set(PRESET_NAMES), "stages/core/catalog.py must list every preset of PRESETS"
#: The Adam learning rate of DeepFillv2 in its paper is 1e-4; occplan trains every baseline with
#: the same schedule as ours, as the paper did ("the same ... lr, Adam optimizer, epochs").


def model_config(model: str, preset: str, **overrides: Any) -> Any:
    """The config of ``model`` under ``preset``'s network sizes, with ``overrides`` on top.

    Raises
    ------
    ValueError
        For an unknown model or preset.
    """
    spec = spec_of(model)
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose from {', '.join(PRESETS)}")
    cfg = spec.config(**(dict(spec.quick) if PRESETS[preset].sizes == "quick" else {}))
    return replace(cfg, **overrides) if overrides else cfg


def build_model(model: str, cfg: Any) -> InpaintModel:
    """The network of ``model`` built from its config."""
    return spec_of(model).model(cfg)


def config_from_dict(model: str, values: dict[str, Any]) -> Any:
    """A model's config from the JSON a model file holds (keys the config no longer has are dropped)."""
    cfg_cls = spec_of(model).config
    known = {f.name for f in fields(cfg_cls)}
    return cfg_cls(**{k: v for k, v in values.items() if k in known})
