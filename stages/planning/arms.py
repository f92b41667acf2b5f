"""Road arms: the ways a car can leave its surroundings, and their matching by direction.

The paper's branch column asks how many "different turns can be taken at an intersection". A
count of skeleton branches answers another question (how many twigs the skeleton has) and
moves when the map is turned by 3 degrees: notches where parked cars meet the kerb, a road
leaving the view raggedly, a junction drawn as two. Arms answer the paper's question, and two
maps' arms can be matched, so a side street on the wrong side is wrong.

**Definition.** Take the drivable area the car can reach (the planner's mask) and circles
about the ego at the radii :attr:`ArmConfig.rings_m` (15, 25, 35 and 45 m: the outermost stays
5 m inside the default 102 m view). An **arm** is a run of that area on a circle, joined to the
ego inside it, at least a car wide (:data:`~stages.core.geometry.CAR_WIDTH_M` of arc) once gaps
narrower than a car are bridged (a notch or a lidar gap does not make two roads). Its
direction is the angle, seen from the ego, of the run's middle; its *exit* is that point.

* On each ring a straight road through the view has two arms (ahead, behind); a T-junction
  inside the ring three; a crossing four; a Y three. The road the car came along is an arm, in
  every map alike.
* A twig, a parked-car notch or a dead-end stub does not reach the next ring: no arm there. A
  road that leaves the view raggedly crosses each ring once: one arm.
* Why rings: the near rings ask what the scan shows (a scan's road mask ends where its lidar
  rings on the ground grow sparser than the closing, about 32 m out in the synthetic town, so
  OL scores 0 on a 45 m ring alone and 93-99 % on a 20-30 m one), the far ones what only a
  prediction can show; their union ranks both.
* Why circles about the ego and not the junctions' own arms: junction detection flips under
  motions that mean nothing (two skeleton junctions merged or not, a junction near the border
  kept or not), and every arm of a flipped junction is lost with it. Measured on 100 val
  frames of seq 0 (``occplan reproduce --study branches``): junction-anchored arms kept 93-95 % F1 under a
  3 degree turn and 83-90 % under 5 % scaling; a 46 m circle keeps 99.5 % and 97 %.

**Matching.** Arms of two maps of the same frame are matched one to one, ring by ring, by
direction (within :attr:`ArmConfig.match_deg`), closest directions first. Precision and recall against GT's arms
and their F1 are the branch accuracy (a frame where neither map has an arm scores 1). GT knows
only part of the view: an unmatched arm whose exit lies on a pixel GT does not know is
*unverifiable* (GT cannot say the road is not there) and counts neither way
(:meth:`Arms.flag_unknown`).

Angles follow the planner: radians, 0 = image right, counter-clockwise on screen.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from stages.core import labels as L
from stages.core.geometry import CAR_WIDTH_M


@dataclass(frozen=True)
class ArmConfig:
    """Sizes of :func:`road_arms` and :func:`match_arms`.

    Attributes
    ----------
    rings_m : tuple of float
        The circles' radii (m); a ring that does not fit ``reach_m`` inside the view is skipped.
    reach_m : float
        The circles stay this far (m) inside the view's border (a border of unknown pixels a
        few metres deep cannot hide an arm).
    min_width_m : float
        Narrowest arm (m of arc): a car's width.
    match_deg : float
        Arms match when their directions differ by at most this (deg).
    """

    rings_m: tuple[float, ...] = (15.0, 25.0, 35.0, 45.0)
    reach_m: float = 5.0
    min_width_m: float = CAR_WIDTH_M
    match_deg: float = 30.0


@dataclass(frozen=True)
class Arms:
    """The arms of one map.

    Attributes
    ----------
    exit_px : (A, 2) float64
        Where each arm crosses its ring, ``px, py``.
    direction_rad : (A,) float64
        Its direction seen from the ego (planner angles).
    width_m : (A,) float64
        Its arc on the ring (m, gaps narrower than a car bridged).
    ring_m : (A,) float64
        The ring's radius (m).
    unknown_to_gt : (A,) bool
        Its exit lies on a pixel GT does not know (:meth:`flag_unknown`); all False until set.
    """

    exit_px: np.ndarray
    direction_rad: np.ndarray
    width_m: np.ndarray
    ring_m: np.ndarray
    unknown_to_gt: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))

    def __post_init__(self) -> None:
        if len(self.unknown_to_gt) != len(self.direction_rad):
            object.__setattr__(self, "unknown_to_gt", np.zeros(len(self.direction_rad), bool))

    def __len__(self) -> int:
        return len(self.direction_rad)

    def on_ring(self, ring_m: float) -> Arms:
        """The arms of one ring."""
        k = np.abs(self.ring_m - ring_m) <= 1e-8 + 1e-5 * abs(ring_m)  # np.isclose's rule, without its overhead
        return Arms(self.exit_px[k], self.direction_rad[k], self.width_m[k], self.ring_m[k], self.unknown_to_gt[k])

    def as_rows(self) -> np.ndarray:
        """(A, 5) float32 rows ``exit px, exit py, direction_rad, width_m, ring_m`` (how artifacts store them)."""
        rows = np.column_stack([self.exit_px, self.direction_rad, self.width_m, self.ring_m])
        return rows.astype(np.float32).reshape(-1, 5)

    @classmethod
    def from_rows(cls, rows: np.ndarray) -> Arms:
        rows = np.asarray(rows, dtype=np.float64).reshape(-1, 5)
        return cls(rows[:, :2], rows[:, 2], rows[:, 3], rows[:, 4])

    @classmethod
    def none(cls) -> Arms:
        return cls(np.zeros((0, 2)), np.zeros(0), np.zeros(0), np.zeros(0))

    def flag_unknown(self, gt: np.ndarray) -> Arms:
        """These arms with ``unknown_to_gt`` set from the GT class map ``gt`` (H, W) uint8 of the frame."""
        h, w = gt.shape
        c = np.clip(np.floor(self.exit_px[:, 0] + 0.5).astype(int), 0, w - 1)
        r = np.clip(np.floor(self.exit_px[:, 1] + 0.5).astype(int), 0, h - 1)
        return Arms(self.exit_px, self.direction_rad, self.width_m, self.ring_m, gt[r, c] == L.UNLABELED)

    @classmethod
    def concatenate(cls, parts: list[Arms]) -> Arms:
        if not parts:
            return cls.none()
        return cls(*(np.concatenate([getattr(p, k) for p in parts]) for k in
                     ("exit_px", "direction_rad", "width_m", "ring_m", "unknown_to_gt")))  # fmt: skip


def rings_px(shape: tuple[int, int], ego_px: tuple[float, float], m_per_px: float,
             cfg: ArmConfig = ArmConfig()) -> list[float]:  # noqa: B008  # fmt: skip
    """The radii (px) of the rings that fit ``reach_m`` inside the view about the ego."""
    h, w = shape
    ex, ey = ego_px
    limit = float(min(ex, ey, w - 1 - ex, h - 1 - ey)) - cfg.reach_m / m_per_px
    return [r / m_per_px for r in cfg.rings_m if r / m_per_px <= limit]


def _bridge_gaps(on: np.ndarray, max_gap: int) -> np.ndarray:
    """``on`` (N,) bool, circular, with its False runs shorter than ``max_gap`` set True."""
    shift = int(np.argmax(on))  # start on a True sample: no gap wraps past the start
    rolled = np.roll(on, -shift)
    edges = np.diff(np.concatenate([[1], rolled.astype(np.int8), [1]]))
    out = rolled.copy()
    for a, b in zip(np.nonzero(edges == -1)[0], np.nonzero(edges == 1)[0], strict=True):
        if b - a < max_gap:
            out[a:b] = True
    return np.roll(out, shift)


def _runs(on: np.ndarray, min_len: int) -> list[tuple[int, int]]:
    """Circular runs ``(start, length)`` of True in ``on`` (N,), gaps under ``min_len`` bridged,
    at least ``min_len`` long."""
    n = len(on)
    if not on.any():
        return []
    on = _bridge_gaps(on, min_len)
    if on.all():
        return [(0, n)]
    shift = int(np.argmin(on))  # start on a False sample: no run wraps past the start
    edges = np.diff(np.concatenate([[0], np.roll(on, -shift).astype(np.int8), [0]]))
    starts, ends = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]
    return [((int(a) + shift) % n, int(b - a)) for a, b in zip(starts, ends, strict=True) if b - a >= min_len]


@functools.lru_cache(maxsize=16)
def _disc(h: int, w: int, cx: float, cy: float, radius: float) -> np.ndarray:
    """(H, W) uint8 disc, 1 inside (every frame of a file has the same ones)."""
    yy, xx = np.ogrid[:h, :w]
    return ((xx - cx) ** 2 + (yy - cy) ** 2 <= radius**2).astype(np.uint8)


def road_arms(drivable: np.ndarray, ego_px: tuple[float, float], m_per_px: float,
              cfg: ArmConfig = ArmConfig()) -> Arms:  # noqa: B008  # fmt: skip
    """The arms of a map on every ring (module docstring).

    Parameters
    ----------
    drivable : (H, W) bool
        The drivable area the car can reach (:func:`~stages.planning.skeleton.drivable_mask`).
    ego_px : (2,) float
        The ego (px, py).
    m_per_px : float
        Metres per pixel.
    """
    radii = rings_px(drivable.shape, ego_px, m_per_px, cfg)
    if not radii or not drivable.any():
        return Arms.none()
    cx, cy = float(ego_px[0]), float(ego_px[1])
    h, w = drivable.shape
    d8 = drivable.astype(np.uint8)
    parts = []
    for radius in radii:
        # Joined to the ego inside this ring: a parallel street the ring crosses is not an arm.
        # Only the ring's bounding square is labelled (the near rings are a fraction of the view).
        a = int(math.ceil(radius)) + 2
        y0, y1 = max(int(cy) - a, 0), min(int(cy) + a + 1, h)
        x0, x1 = max(int(cx) - a, 0), min(int(cx) + a + 1, w)
        disc = _disc(y1 - y0, x1 - x0, cx - x0, cy - y0, radius + 1.0)
        _, lab = cv2.connectedComponents(cv2.bitwise_and(d8[y0:y1, x0:x1], disc), connectivity=8)
        at_ego = lab[int(np.clip(round(cy), y0, y1 - 1)) - y0, int(np.clip(round(cx), x0, x1 - 1)) - x0]
        if at_ego == 0:
            return Arms.none()
        found = _ring_arms(lab == at_ego, cx - x0, cy - y0, radius, m_per_px, cfg)
        found.exit_px[:, 0] += x0
        found.exit_px[:, 1] += y0
        parts.append(found)
    return Arms.concatenate(parts)


def _ring_arms(joined: np.ndarray, cx: float, cy: float, radius: float, m_per_px: float, cfg: ArmConfig) -> Arms:
    h, w = joined.shape
    n = max(int(math.ceil(2 * math.pi * radius / 0.5)), 16)  # a sample every half pixel of arc
    t = np.arange(n) * (2 * math.pi / n)
    x, y = cx + radius * np.cos(t), cy - radius * np.sin(t)  # planner angles: y grows downwards
    on = joined[np.clip(np.floor(y + 0.5).astype(int), 0, h - 1), np.clip(np.floor(x + 0.5).astype(int), 0, w - 1)]
    step_px = 2 * math.pi * radius / n
    runs = _runs(on, int(math.ceil(cfg.min_width_m / m_per_px / step_px)))
    if not runs:
        return Arms.none()
    mid = np.array([(t[s] + (length - 1) * math.pi / n) % (2 * math.pi) for s, length in runs])
    exits = np.stack([cx + radius * np.cos(mid), cy - radius * np.sin(mid)], axis=1)
    widths = np.array([length * step_px * m_per_px for _, length in runs])
    return Arms(exits, mid, widths, np.full(len(runs), radius * m_per_px))


@dataclass(frozen=True)
class ArmMatch:
    """How a map's arms match GT's: counts, and the precision, recall and F1 they give."""

    matched: int
    predicted: int
    gt: int

    @property
    def precision(self) -> float:
        return self.matched / self.predicted if self.predicted else (1.0 if self.gt == 0 else 0.0)

    @property
    def recall(self) -> float:
        return self.matched / self.gt if self.gt else (1.0 if self.predicted == 0 else 0.0)

    @property
    def f1(self) -> float:
        """2 TP / (2 TP + FP + FN); 1 where neither map has an arm."""
        total = self.predicted + self.gt
        return 2.0 * self.matched / total if total else 1.0


def match_arms(arms: Arms, gt: Arms, cfg: ArmConfig = ArmConfig()) -> ArmMatch:  # noqa: B008
    """Match ``arms`` to ``gt`` one to one, ring by ring, by direction (within ``match_deg``),
    the closest directions first (greedy; optimal for the few arms of a ring). Unmatched arms of
    ``arms`` that are :attr:`Arms.unknown_to_gt` are unverifiable and left out of the counts."""
    matched, predicted = 0, 0
    for ring in np.unique(np.concatenate([np.round(arms.ring_m, 3), np.round(gt.ring_m, 3)])):
        m, p = _match_ring(arms.on_ring(float(ring)), gt.on_ring(float(ring)), cfg)
        matched, predicted = matched + m, predicted + p
    return ArmMatch(matched, predicted, len(gt))


def _match_ring(arms: Arms, gt: Arms, cfg: ArmConfig) -> tuple[int, int]:
    """(matched, counted) arms of one ring."""
    matched, used = 0, np.zeros(len(arms), bool)
    if len(arms) and len(gt):
        diff = np.abs((arms.direction_rad[:, None] - gt.direction_rad[None, :] + math.pi) % (2 * math.pi) - math.pi)
        cost = np.where(diff <= math.radians(cfg.match_deg), diff, np.inf)
        while np.isfinite(cost).any():
            a, b = np.unravel_index(int(np.argmin(cost)), cost.shape)
            matched += 1
            used[a] = True
            cost[a, :] = np.inf
            cost[:, b] = np.inf
    return matched, len(arms) - int(np.sum(~used & arms.unknown_to_gt))
