"""Class statistics of BEV frames: what a model sees, compared with real KITTI-360.

The fractions are per-frame shares of the whole window's pixels, averaged over frames, for
the aggregated map (GT) and the single scan (OL). :data:`KITTI360_SEQ0` holds the same
figures measured on real KITTI-360 (sequence 0, one street, the 15 public frames of the
authors' repository, in occplan's 256 px @ 0.4 m/px heading-up window); :data:`BANDS` are
the ranges the synthetic town's defaults must stay in (docs/data.md says how they were set:
one street is not a city, so they are a direction, not numbers to hit).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages.core import labels as L

#: Class groups reported: name -> KITTI-360 ids.
GROUPS: dict[str, tuple[int, ...]] = {
    "unknown": (L.UNLABELED,),
    "road": (L.ROAD,),
    "sidewalk": (L.SIDEWALK,),
    "parking": (L.PARKING,),
    "building": (L.BUILDING, 34),  # garage is a building in KITTI-360's train classes
    "wall/fence": (L.WALL, L.FENCE, 35),
    "terrain": (L.TERRAIN,),
    "ground": (L.GROUND,),
    "car": (L.CAR,),
    "other vehicle": (L.TRUCK, 28, 29, 30, 43),
    "pole/sign": (L.POLE, 19, L.TRAFFIC_SIGN, 37),
}

#: Real KITTI-360, sequence 0 (issue 13's table): (layer, group) -> fraction of pixels.
KITTI360_SEQ0: dict[tuple[str, str], float] = {
    ("gt", "unknown"): 0.60, ("gt", "road"): 0.13, ("gt", "sidewalk"): 0.05, ("gt", "building"): 0.15,
    ("gt", "terrain"): 0.003, ("gt", "car"): 0.036,
    ("lidar", "unknown"): 0.93, ("lidar", "car"): 0.011, ("lidar", "terrain"): 0.002, ("lidar", "building"): 0.022,
}  # fmt: skip

#: The synthetic default town must stay within these (low, high) fractions (docs/data.md).
BANDS: dict[tuple[str, str], tuple[float, float]] = {
    ("gt", "unknown"): (0.40, 0.75), ("gt", "road"): (0.07, 0.22), ("gt", "sidewalk"): (0.03, 0.12),
    ("gt", "building"): (0.05, 0.25), ("gt", "terrain"): (0.0, 0.03), ("gt", "car"): (0.012, 0.07),
    ("lidar", "unknown"): (0.85, 0.97), ("lidar", "car"): (0.004, 0.025), ("lidar", "terrain"): (0.0, 0.01),
    ("lidar", "building"): (0.008, 0.05),
}  # fmt: skip


def group_shares(counts: np.ndarray) -> dict[str, float]:
    """Each group's share of a (256,) histogram of KITTI-360 ids; ``other`` takes the rest."""
    share = np.asarray(counts, np.float64) / max(float(np.sum(counts)), 1.0)
    out = {name: float(share[list(ids)].sum()) for name, ids in GROUPS.items()}
    out["other"] = max(0.0, 1.0 - sum(out.values()))
    return out


@dataclass(frozen=True)
class StatisticsRow:
    """One line of the class-fraction table (``occplan stats``, ``results/town_stats.md``)."""

    layer: str
    group: str
    fraction: float
    reference: float | None
    band: tuple[float, float] | None

    @property
    def layer_name(self) -> str:
        """``GT`` (aggregated map) or ``OL`` (scan)."""
        return "GT" if self.layer == "gt" else "OL"

    @property
    def reference_text(self) -> str:
        return "" if self.reference is None else f"{self.reference:.3f}"

    @property
    def band_text(self) -> str:
        return "" if self.band is None else f"{self.band[0]:.3f}-{self.band[1]:.3f}"

    @property
    def outside_band(self) -> bool:
        return self.band is not None and not self.band[0] <= self.fraction <= self.band[1]


def statistics_rows(fractions: dict[str, dict[str, float]], *, with_other: bool = True) -> list[StatisticsRow]:
    """The table's lines, GT then OL, each class group (and ``other``), with the reference and band."""
    groups = [*GROUPS, "other"] if with_other else list(GROUPS)
    return [StatisticsRow(layer, g, fractions[layer][g], KITTI360_SEQ0.get((layer, g)), BANDS.get((layer, g)))
            for layer in ("gt", "lidar") for g in groups]  # fmt: skip


@dataclass(frozen=True)
class PointShareRow:
    """One SemanticKITTI class: its share of a sequence's labelled points and the published one."""

    raw_id: int
    name: str
    share: float
    published: float

    @property
    def ratio(self) -> float:
        """share / published (NaN where the published share is 0)."""
        return self.share / self.published if self.published > 0 else float("nan")


def point_share_rows(counts: np.ndarray) -> list[PointShareRow]:
    """Per class of :data:`stages.core.labels.SEMANTICKITTI_LABELS`, its share of ``counts``
    ((65536,) points per raw id) next to :data:`stages.core.labels.SEMANTICKITTI_CONTENT`."""
    total = max(int(counts.sum()), 1)
    return [PointShareRow(raw, name, float(counts[raw]) / total, L.SEMANTICKITTI_CONTENT.get(raw, float("nan")))
            for raw, (name, _) in L.SEMANTICKITTI_LABELS.items()]  # fmt: skip
