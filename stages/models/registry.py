"""The models by name, and the training presets: the one place their sizes and schedules live."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

from stages.catalog import MODEL_DISPLAY, PRESET_NAMES
from stages.models.base import InpaintModel
from stages.models.deepfillv2 import DeepFillV2Config, DeepFillV2Model
from stages.models.ours import OursConfig, OursModel
from stages.models.pix2pix import Pix2PixConfig, Pix2PixModel
from stages.models.pix2pixhd import Pix2PixHDConfig, Pix2PixHDModel

MODELS: dict[str, tuple[type, type[InpaintModel]]] = {
    "ours": (OursConfig, OursModel),
    "pix2pix": (Pix2PixConfig, Pix2PixModel),
    "pix2pixhd": (Pix2PixHDConfig, Pix2PixHDModel),
    "deepfillv2": (DeepFillV2Config, DeepFillV2Model),
}
#: Row names in the tables.
DISPLAY = MODEL_DISPLAY
assert set(MODELS) == set(MODEL_DISPLAY), "stages/catalog.py must list every model of MODELS"


@dataclass(frozen=True)
class TrainConfig:
    """Schedule and data options shared by every model.

    Attributes
    ----------
    epochs_constant, epochs_decay : int
        lr constant, then linear to 0 (the paper: 100 + 100).
    work_px : int
        Side the networks see; frames are pooled down to it (class-aware) and predictions
        are expanded back to the frames' size.
    images_per_epoch : int
        Images an epoch visits (a fresh random subset each epoch); 0 = every train frame.
        Lets the quick preset train for a fixed time however many frames the data has.
    cpu_bf16 : bool
        bfloat16 autocast on the CPU (where the CPU has AMX / AVX-512 BF16 it runs the
        quick models ~1.6x faster; docs/models.md has the agreement check).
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
    train: TrainConfig
    model: dict[str, dict[str, Any]] = field(default_factory=dict)


#: ``paper``: the paper's schedule and the reference network sizes at 256 px (a GPU job).
#: ``quick``: CPU-sized networks at 128 px and a short schedule that still learns: 6 epochs of
#: 1,200 images drawn afresh from the train split each epoch (7,200 images per model, whatever
#: the data's size), bfloat16 autocast on the CPU; the discriminators are kept small on purpose
#: (at ngf 16 a 64-channel D was ~80 % of a step).
PRESETS: dict[str, Preset] = {
    "paper": Preset(TrainConfig(), {}),
    "quick": Preset(
        TrainConfig(
            epochs_constant=3,
            epochs_decay=3,
            batch_size=4,
            lr=2e-4,
            work_px=128,
            images_per_epoch=1200,
            cpu_bf16=True,
            val_frames=400,
        ),
        {
            "ours": {
                "ngf": 16,
                "n_downsample": 3,
                "n_blocks": 3,
                "ndf": 16,
                "n_layers_d": 2,
                "num_d": 2,
                "nce_patches": 128,
            },
            "pix2pixhd": {"ngf": 16, "n_downsample": 3, "n_blocks": 3, "ndf": 16, "n_layers_d": 2, "num_d": 2},
            "pix2pix": {"ngf": 16, "num_downs": 7, "ndf": 16, "n_layers_d": 2},
            "deepfillv2": {"cnum": 12, "d_cnum": 16},
        },
    ),
}
assert set(PRESETS) == set(PRESET_NAMES), "stages/catalog.py must list every preset of PRESETS"
#: The Adam learning rate of DeepFillv2 in its paper is 1e-4; occplan trains every baseline with
#: the same schedule as ours, as the paper did ("the same ... lr, Adam optimizer, epochs").


def model_config(model: str, preset: str, **overrides: Any) -> Any:
    if model not in MODELS:
        raise ValueError(f"unknown model {model!r}; choose from {', '.join(MODELS)}")
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose from {', '.join(PRESETS)}")
    cfg_cls, _ = MODELS[model]
    cfg = cfg_cls(**PRESETS[preset].model.get(model, {}))
    return replace(cfg, **overrides) if overrides else cfg


def build_model(model: str, cfg: Any) -> InpaintModel:
    _, cls = MODELS[model]
    return cls(cfg)


def config_to_dict(cfg: Any) -> dict[str, Any]:
    return asdict(cfg)


def config_from_dict(model: str, values: dict[str, Any]) -> Any:
    cfg_cls, _ = MODELS[model]
    known = {f.name for f in fields(cfg_cls)}
    return cfg_cls(**{k: v for k, v in values.items() if k in known})
