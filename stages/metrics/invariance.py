"""Motions of a map that mean nothing, for the invariance suite of the yardstick.

GT scored against itself moved by a pixel, turned by a degree about the ego, pooled 2x and
back, or scaled by a few per cent must score (nearly) full marks: a metric that drops under
such motions cannot rank models whose differences are smaller than its noise. Each motion is a
:class:`Motion`: it moves a class map (nearest neighbour, unknown where nothing comes in) and
maps points and directions of the moved map back into the original's frame, so what a metric
found on the moved map can be compared with what it found on the original.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from stages.core.geometry import BevGeometry
from stages.planning.hybrid_astar import PlannerConfig


@dataclass(frozen=True)
class Motion:
    """A similarity about the ego (shift ``dx, dy`` px, rotation ``deg`` counter-clockwise on
    screen, ``scale``) or a pooling round trip (``pool`` > 1: every ``pool``-th pixel, then each
    repeated; a resolution change, not a motion of the scene)."""

    name: str
    dx: float = 0.0
    dy: float = 0.0
    deg: float = 0.0
    scale: float = 1.0
    pool: int = 1

    def matrix(self, ego: tuple[float, float]) -> np.ndarray:
        """2x3 forward map of pixel coordinates (x, y) -> moved map coordinates."""
        a = math.radians(self.deg)
        # Counter-clockwise on screen with y down: x' = c x + s y, y' = -s x + c y about the ego.
        c, s = math.cos(a) * self.scale, math.sin(a) * self.scale
        ex, ey = ego
        return np.array([[c, s, ex - c * ex - s * ey + self.dx], [-s, c, ey + s * ex - c * ey + self.dy]])

    def apply(self, class_map: np.ndarray, ego: tuple[float, float]) -> np.ndarray:
        """The moved class map (H, W), same dtype; pixels that come from outside are unknown (0)."""
        if self.pool > 1:
            p = self.pool
            small = class_map[p // 2 :: p, p // 2 :: p]
            return np.repeat(np.repeat(small, p, axis=0), p, axis=1)[: class_map.shape[0], : class_map.shape[1]]
        h, w = class_map.shape
        # cv2's centre convention is the pixel centre at integer coordinates, as ours.
        return cv2.warpAffine(class_map, self.matrix(ego), (w, h), flags=cv2.INTER_NEAREST,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=0)  # fmt: skip

    def points_back(self, xy: np.ndarray, ego: tuple[float, float]) -> np.ndarray:
        """(N, 2) points of the moved map -> the original's frame."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        if self.pool > 1:
            return xy
        m = self.matrix(ego)
        inv = cv2.invertAffineTransform(m)
        return xy @ inv[:, :2].T + inv[:, 2]

    def angles_back(self, theta: np.ndarray) -> np.ndarray:
        """Planner angles of the moved map -> the original's (the rotation undone)."""
        return np.asarray(theta, dtype=np.float64) - (0.0 if self.pool > 1 else math.radians(self.deg))

    def poses_back(self, path: np.ndarray, ego: tuple[float, float]) -> np.ndarray:
        """(K, 3) poses ``px, py, theta`` of the moved map -> the original's frame."""
        path = np.asarray(path, dtype=np.float64).reshape(-1, 3)
        return np.column_stack([self.points_back(path[:, :2], ego), self.angles_back(path[:, 2])])


#: The suite's motions; ``target`` is the branch F1 (%) each must keep (issue 23's targets).
MOTIONS: tuple[tuple[Motion, float], ...] = (
    (Motion("shift 1 px", dx=1.0), 97.0),
    (Motion("shift 2 px", dx=1.0, dy=-2.0), 97.0),
    (Motion("rotate 1 deg", deg=1.0), 97.0),
    (Motion("rotate -3 deg", deg=-3.0), 97.0),
    (Motion("rotate 3 deg", deg=3.0), 97.0),
    (Motion("pool 2x", pool=2), 93.0),
    (Motion("scale 0.95", scale=0.95), 93.0),
    (Motion("scale 1.05", scale=1.05), 93.0),
)


def branch_f1_under(motion: Motion, gt_maps: list[np.ndarray], geom: BevGeometry) -> np.ndarray:
    """(N,) branch F1 (%) of each GT class map's arms against the arms of its moved copy
    (mapped back; arms GT cannot verify left out, as ``score`` does)."""
    from stages.planning.arms import Arms, match_arms
    from stages.planning.frame import skeletonize_frame

    ego = geom.ego_px
    out = np.zeros(len(gt_maps))
    for k, gt in enumerate(gt_maps):
        a0 = skeletonize_frame(gt, "gt", geom).arms
        a1 = skeletonize_frame(motion.apply(gt, ego), "gt", geom).arms
        back = Arms(motion.points_back(a1.exit_px, ego), motion.angles_back(a1.direction_rad), a1.width_m, a1.ring_m)
        out[k] = 100.0 * match_arms(back.flag_unknown(gt), a0).f1
    return out


def plan_shift_m(motion: Motion, gt_maps: list[np.ndarray], goals_px: np.ndarray, geom: BevGeometry,
                 cfg: PlannerConfig) -> np.ndarray:  # fmt: skip
    """(N,) Frechet distance (m) between GT's plan and the plan on the moved GT (goal moved with
    it, path moved back); NaN where either plan failed."""
    from stages.metrics.paths import discrete_frechet, resample_xy
    from stages.planning.frame import plan_frame, skeletonize_frame

    ego = geom.ego_px
    out = np.full(len(gt_maps), np.nan)
    for k, gt in enumerate(gt_maps):
        fs0 = skeletonize_frame(gt, "gt", geom)
        _, r0 = plan_frame(fs0.drivable, fs0.graph, goals_px[k], geom, cfg)
        moved = motion.apply(gt, ego)
        goal1 = goals_px[k] if motion.pool > 1 else cv2.transform(goals_px[k].reshape(1, 1, 2).astype(np.float64),
                                                                  motion.matrix(ego)).reshape(2)  # fmt: skip
        fs1 = skeletonize_frame(moved, "gt", geom)
        _, r1 = plan_frame(fs1.drivable, fs1.graph, goal1, geom, cfg)
        if r0.success and r1.success:
            back = motion.poses_back(r1.path, ego)
            out[k] = discrete_frechet(resample_xy(r0.path), resample_xy(back)) * geom.m_per_px
    return out
