"""Names the CLI offers as choices, importable without torch (torch takes ~1.5 s to import).

:mod:`stages.models.registry` checks on import that its models and presets are exactly these,
so a model added there and here appears in ``--help`` and in the tables without other edits.
"""

from __future__ import annotations

#: Trainable models: CLI name -> table row name.
MODEL_DISPLAY: dict[str, str] = {
    "ours": "Ours",
    "pix2pix": "Pix2Pix",
    "pix2pixhd": "Pix2PixHD",
    "deepfillv2": "DeepFillv2",
}
#: Training presets (:data:`stages.models.registry.PRESETS`).
PRESET_NAMES: tuple[str, ...] = ("quick", "paper")
#: Non-learned fills of the scan (:mod:`stages.models.fill`): CLI name -> table row name.
FILL_DISPLAY: dict[str, str] = {"nearest": "Nearest fill"}
#: Town styles of ``occplan synth --style`` (:data:`stages.synth.town.TOWN_STYLES`).
TOWN_STYLE_NAMES: tuple[str, ...] = ("mixed", "inner-city", "suburb")
