"""KITTI-360 label table: the single source of truth for ids, names, colours and class sets.

Artifacts store KITTI-360 ``labels.py`` ids as ``uint8`` (0 = unlabeled = unknown).
Models work on a compact class set (:data:`COMPACT_CLASSES`); :func:`to_compact` and
:func:`from_compact` convert between the two.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Label:
    name: str
    id: int
    train_id: int  # 255 = ignored in KITTI-360's 2D/3D benchmarks
    color: tuple[int, int, int]


# Facts from KITTI-360's labels.py (see ../shared/REFERENCES.md, section 2).
LABELS: tuple[Label, ...] = (
    Label("unlabeled", 0, 255, (0, 0, 0)),
    Label("ego vehicle", 1, 255, (0, 0, 0)),
    Label("rectification border", 2, 255, (0, 0, 0)),
    Label("out of roi", 3, 255, (0, 0, 0)),
    Label("static", 4, 255, (0, 0, 0)),
    Label("dynamic", 5, 255, (111, 74, 0)),
    Label("ground", 6, 255, (81, 0, 81)),
    Label("road", 7, 0, (128, 64, 128)),
    Label("sidewalk", 8, 1, (244, 35, 232)),
    Label("parking", 9, 255, (250, 170, 160)),
    Label("rail track", 10, 255, (230, 150, 140)),
    Label("building", 11, 2, (70, 70, 70)),
    Label("wall", 12, 3, (102, 102, 156)),
    Label("fence", 13, 4, (190, 153, 153)),
    Label("guard rail", 14, 255, (180, 165, 180)),
    Label("bridge", 15, 255, (150, 100, 100)),
    Label("tunnel", 16, 255, (150, 120, 90)),
    Label("pole", 17, 5, (153, 153, 153)),
    Label("polegroup", 18, 255, (153, 153, 153)),
    Label("traffic light", 19, 6, (250, 170, 30)),
    Label("traffic sign", 20, 7, (220, 220, 0)),
    Label("vegetation", 21, 8, (107, 142, 35)),
    Label("terrain", 22, 9, (152, 251, 152)),
    Label("sky", 23, 10, (70, 130, 180)),
    Label("person", 24, 11, (220, 20, 60)),
    Label("rider", 25, 12, (255, 0, 0)),
    Label("car", 26, 13, (0, 0, 142)),
    Label("truck", 27, 14, (0, 0, 70)),
    Label("bus", 28, 15, (0, 60, 100)),
    Label("caravan", 29, 255, (0, 0, 90)),
    Label("trailer", 30, 255, (0, 0, 110)),
    Label("train", 31, 16, (0, 80, 100)),
    Label("motorcycle", 32, 17, (0, 0, 230)),
    Label("bicycle", 33, 18, (119, 11, 32)),
    Label("garage", 34, 2, (64, 128, 128)),
    Label("gate", 35, 4, (190, 153, 153)),
    Label("stop", 36, 255, (150, 120, 90)),
    Label("smallpole", 37, 5, (153, 153, 153)),
    Label("lamp", 38, 255, (0, 64, 64)),
    Label("trash bin", 39, 255, (0, 128, 192)),
    Label("vending machine", 40, 255, (128, 64, 0)),
    Label("box", 41, 255, (64, 64, 128)),
    Label("unknown construction", 42, 255, (102, 0, 0)),
    Label("unknown vehicle", 43, 255, (51, 0, 51)),
    Label("unknown object", 44, 255, (32, 32, 32)),
)


UNLABELED = 0
GROUND = 6
ROAD = 7
SIDEWALK = 8
PARKING = 9
RAIL_TRACK = 10
BUILDING = 11
WALL = 12
FENCE = 13
POLE = 17
TRAFFIC_SIGN = 20
VEGETATION = 21
TERRAIN = 22
SKY = 23
CAR = 26
TRUCK = 27

#: SemanticKITTI's raw label ids (semantic-kitti-api's ``labels``, not its ``learning_map``, which
#: folds the moving classes into static ones and lane markings into road) -> occplan's ids: one
#: table, read by the SemanticKITTI renderer (:mod:`stages.render.semantickitti`).
SEMANTICKITTI_LABELS: dict[int, tuple[str, int]] = {
    0: ("unlabeled", UNLABELED), 1: ("outlier", UNLABELED),
    10: ("car", CAR), 11: ("bicycle", 33), 13: ("bus", 28), 15: ("motorcycle", 32), 16: ("on-rails", 31),
    18: ("truck", TRUCK), 20: ("other-vehicle", 43),
    30: ("person", 24), 31: ("bicyclist", 25), 32: ("motorcyclist", 25),
    40: ("road", ROAD), 44: ("parking", PARKING), 48: ("sidewalk", SIDEWALK), 49: ("other-ground", GROUND),
    50: ("building", BUILDING), 51: ("fence", FENCE), 52: ("other-structure", WALL),
    60: ("lane-marking", ROAD),  # paint on the road: road to a planner
    70: ("vegetation", VEGETATION), 71: ("trunk", VEGETATION),  # KITTI-360 labels trunks vegetation too
    72: ("terrain", TERRAIN), 80: ("pole", POLE), 81: ("traffic-sign", TRAFFIC_SIGN), 99: ("other-object", 44),
    252: ("moving-car", CAR), 253: ("moving-bicyclist", 25), 254: ("moving-person", 24),
    255: ("moving-motorcyclist", 25), 256: ("moving-on-rails", 31), 257: ("moving-bus", 28),
    258: ("moving-truck", TRUCK), 259: ("moving-other-vehicle", 43),
}  # fmt: skip
#: SemanticKITTI's published per-point class ratios: each raw id's share of all labelled points
#: of sequences 00-10 (semantic-kitti-api, ``config/semantic-kitti.yaml``, ``content``).
SEMANTICKITTI_CONTENT: dict[int, float] = {
    0: 0.018889854628292943, 1: 0.0002937197336781505, 10: 0.040818519255974316, 11: 0.00016609538710764618,
    13: 2.7879693665067774e-05, 15: 0.00039838616015114444, 16: 0.0, 18: 0.0020633612104619787,
    20: 0.0016218197275284021, 30: 0.00017698551338515307, 31: 1.1065903904919655e-08,
    32: 5.532951952459828e-09, 40: 0.1987493871255525, 44: 0.014717169549888214, 48: 0.14392298360372,
    49: 0.0039048553037472045, 50: 0.1326861944777486, 51: 0.0723592229456223, 52: 0.002395131480328884,
    60: 4.7084144280367186e-05, 70: 0.26681502148037506, 71: 0.006035012012626033, 72: 0.07814222006271769,
    80: 0.002855498193863172, 81: 0.0006155958086189918, 99: 0.009923127583046915, 252: 0.001789309418528068,
    253: 0.00012709999297008662, 254: 0.00016059776092534436, 255: 3.745553104802113e-05, 256: 0.0,
    257: 0.00011351574470342043, 258: 0.00010157861367183268, 259: 4.3840131989471124e-05,
}  # fmt: skip
#: Raw ids from this one up are moving objects: obstacles of their class in a scan, left out of
#: the aggregated map.
SEMANTICKITTI_MOVING = 252
#: Lookups by raw (uint16) id: occplan id, and whether SemanticKITTI defines the id at all.
SEMANTICKITTI_TO_ID = np.zeros(1 << 16, dtype=np.uint8)
SEMANTICKITTI_KNOWN = np.zeros(1 << 16, dtype=bool)
for _raw, (_name, _id) in SEMANTICKITTI_LABELS.items():
    SEMANTICKITTI_TO_ID[_raw], SEMANTICKITTI_KNOWN[_raw] = _id, True
#: occplan id -> the static SemanticKITTI id that maps onto it (the synthetic town written in
#: SemanticKITTI's layout); 0 (unlabeled) for a class SemanticKITTI does not have (sky).
ID_TO_SEMANTICKITTI = np.zeros(256, dtype=np.uint16)
for _raw, (_name, _id) in sorted(SEMANTICKITTI_LABELS.items(), reverse=True):
    if _raw < SEMANTICKITTI_MOVING and _raw > 1:
        ID_TO_SEMANTICKITTI[_id] = _raw  # the lowest raw id of a class wins (road: 40, not lane-marking's 60)

#: Classes removed at render time: vegetation hides the road from above (the paper drops it),
#: and sky points are sensor artefacts.
DROPPED_AT_RENDER: tuple[int, ...] = (VEGETATION, SKY)

#: Free space for the planner by default, as in the authors' code: road only.
DEFAULT_FREE_IDS: tuple[int, ...] = (ROAD,)

#: The surfaces a car drives or stands over (a kerb is off road, not contact).
GROUND_LEVEL_IDS: tuple[int, ...] = (GROUND, ROAD, SIDEWALK, PARKING, RAIL_TRACK, TERRAIN)
#: What a car touches: every world class that is not ground-level or dropped at render (not
#: unlabeled, ego vehicle, rectification border or out of roi, ids 0-3).
OBSTACLE_IDS: tuple[int, ...] = tuple(
    lab.id for lab in LABELS if lab.id > 3 and lab.id not in GROUND_LEVEL_IDS + DROPPED_AT_RENDER
)
#: Lookup by uint8 id: ``IS_OBSTACLE[class_map]`` (a table read, where ``np.isin`` sorts and searches).
IS_OBSTACLE = np.zeros(256, dtype=bool)
IS_OBSTACLE[list(OBSTACLE_IDS)] = True

# Palette indexed by id; ids outside the table draw black.
PALETTE = np.zeros((256, 3), dtype=np.uint8)
for _lab in LABELS:
    PALETTE[_lab.id] = _lab.color


# Compact model class set: index -> (name, KITTI-360 ids it gathers). Index 0 is "unknown".
COMPACT_CLASSES: tuple[tuple[str, tuple[int, ...]], ...] = (
    ("unknown", (0,)),
    ("road", (7,)),
    ("sidewalk", (8,)),
    ("parking", (9,)),
    ("ground/terrain", (6, 22)),
    ("building", (11, 34)),
    ("wall", (12,)),
    ("fence", (13, 14, 35)),
    ("pole/sign/light", (17, 18, 19, 20, 37, 38)),
    ("car", (26, 29, 30, 43)),
    ("truck/bus", (27, 28)),
    ("other", (10, 15, 16, 24, 25, 31, 32, 33, 36, 39, 40, 41, 42, 44, 1, 2, 3, 4, 5)),
)

_ID_TO_COMPACT = np.zeros(256, dtype=np.uint8)
_COMPACT_TO_ID = np.zeros(len(COMPACT_CLASSES), dtype=np.uint8)
for _i, (_name, _ids) in enumerate(COMPACT_CLASSES):
    _ID_TO_COMPACT[list(_ids)] = _i
    _COMPACT_TO_ID[_i] = _ids[0]
# Dropped classes never reach a BEV image; if they do, they are unknown to a model.
_ID_TO_COMPACT[list(DROPPED_AT_RENDER)] = 0


def to_compact(ids: np.ndarray) -> np.ndarray:
    """Map KITTI-360 ids (uint8, any shape) to compact class indices (uint8, same shape)."""
    return _ID_TO_COMPACT[np.asarray(ids, dtype=np.uint8)]


def from_compact(classes: np.ndarray) -> np.ndarray:
    """Map compact class indices back to the first KITTI-360 id of each class (uint8)."""
    return _COMPACT_TO_ID[np.asarray(classes, dtype=np.uint8)]


def colorize(ids: np.ndarray) -> np.ndarray:
    """KITTI-360 palette image: (H, W) uint8 ids -> (H, W, 3) uint8 RGB; unknown is black."""
    return PALETTE[np.asarray(ids, dtype=np.uint8)]
