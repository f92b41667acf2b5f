"""Names the CLI offers as choices, importable without torch (torch takes ~1.5 s to import).

The models are not here: each declares itself in its own file (:mod:`stages.models.spec`) and
:mod:`stages.models.registry` collects them. :mod:`stages.models.registry` checks on import
that its presets are exactly :data:`PRESET_NAMES`.
"""

from __future__ import annotations

from typing import Literal, get_args

#: Frames a command processes (:func:`stages.core.splits.split_rows`).
SplitName = Literal["all", "train", "val", "test"]
#: Planner profiles (:func:`stages.planning.hybrid_astar.profile_config`).
ProfileName = Literal["default", "paper"]
#: Training presets (:data:`stages.models.registry.PRESETS`).
PresetName = Literal["quick", "paper"]
#: Non-learned fills of the scan (:data:`stages.fill.FILLS`).
FillName = Literal["nearest"]
#: Town styles of ``occplan synth --style`` (:data:`stages.synth.town.TOWN_STYLES`).
StyleName = Literal["mixed", "inner-city", "suburb"]
#: Layers a drive can plan on (:class:`stages.planning.online.DriveConfig`).
LayerName = Literal["lidar", "gt", "pred"]
#: Planner modes (:mod:`stages.planning.risk`): the argmax map, or a chance constraint on the
#: car's box being off road.
ModeName = Literal["argmax", "risk"]
#: How the planner's mask treats what the scan saw (:data:`stages.planning.skeleton.CLOSING_M`).
MaskRuleName = Literal["fixed", "legacy"]
#: How ``occplan release`` stores weights (:data:`stages.pipelines.release.HALF_PRECISION`).
StorageName = Literal["auto", "float32", "float16"]
#: Where torch runs.
DeviceName = Literal["auto", "cpu", "cuda"]
#: Datasets ``occplan render`` reads (:mod:`stages.io.kitti360`, :mod:`stages.io.semantickitti`).
DatasetName = Literal["kitti360", "semantickitti"]
#: Studies of ``occplan reproduce --study`` (:data:`stages.experiment.studies.STUDY_MODULES`).
StudyName = Literal[
    "risk",
    "topology",
    "seen-obstacles",
    "own-obstacles",
    "val-table1",
    "road-iou-by-distance",
    "work-size-ceiling",
    "bf16",
    "branches",
]

SPLIT_CHOICES: tuple[str, ...] = get_args(SplitName)
PROFILE_NAMES: tuple[str, ...] = get_args(ProfileName)
PRESET_NAMES: tuple[str, ...] = get_args(PresetName)
TOWN_STYLE_NAMES: tuple[str, ...] = get_args(StyleName)
LAYER_NAMES: tuple[str, ...] = get_args(LayerName)
MODE_NAMES: tuple[str, ...] = get_args(ModeName)
MASK_RULE_NAMES: tuple[str, ...] = get_args(MaskRuleName)
STUDY_NAMES: tuple[str, ...] = get_args(StudyName)
#: Non-learned fills: CLI name -> table row name.
FILL_DISPLAY: dict[str, str] = {"nearest": "Nearest fill"}
assert tuple(FILL_DISPLAY) == get_args(FillName)
