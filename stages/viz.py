"""Pictures of BEV images: palette, ego and goal markers, side-by-side panels (arrays in, arrays out)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from stages import labels as L
from stages.geometry import BevGeometry

EGO_RGB = (255, 255, 255)
GOAL_RGB = (0, 255, 0)
START_RGB = (255, 105, 180)


def draw_ego_and_goal(rgb: np.ndarray, geom: BevGeometry, goal_px: np.ndarray | None, scale: int) -> np.ndarray:
    """Mark the ego (white dot, heading arrow) and the goal (green dot) on an upscaled image."""
    out = rgb.copy()
    cx, cy = geom.ego_px
    ego = (int(round(cx * scale)), int(round(cy * scale)))
    r = max(2, 3 * scale)
    cv2.circle(out, ego, r, EGO_RGB, -1, cv2.LINE_AA)
    tip = (ego[0], int(ego[1] - 4 * r))
    cv2.arrowedLine(out, ego, tip, EGO_RGB, max(1, scale // 2), cv2.LINE_AA, tipLength=0.35)
    if goal_px is not None and np.all(np.isfinite(goal_px)):
        g = (int(round(float(goal_px[0]) * scale)), int(round(float(goal_px[1]) * scale)))
        cv2.circle(out, g, r, GOAL_RGB, -1, cv2.LINE_AA)
        cv2.circle(out, g, r, (0, 0, 0), 1, cv2.LINE_AA)
    return out


def _title(panel: np.ndarray, text: str) -> np.ndarray:
    bar = np.full((28, panel.shape[1], 3), 255, dtype=np.uint8)
    cv2.putText(bar, text, (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([bar, panel], axis=0)


def legend(ids: np.ndarray, width: int) -> np.ndarray:
    """A strip naming the classes present in ``ids`` with their palette colours."""
    present = [lab for lab in L.LABELS if lab.id in set(np.unique(ids).tolist())]
    per_row = max(1, width // 150)
    rows = max(1, math.ceil(len(present) / per_row))
    strip = np.full((rows * 22 + 6, width, 3), 255, dtype=np.uint8)
    for k, lab in enumerate(present):
        x, y = 6 + (k % per_row) * 150, 6 + (k // per_row) * 22
        cv2.rectangle(strip, (x, y), (x + 14, y + 14), lab.color, -1)
        cv2.rectangle(strip, (x, y), (x + 14, y + 14), (0, 0, 0), 1)
        name = "unknown" if lab.id == 0 else lab.name
        cv2.putText(strip, name, (x + 20, y + 12), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
    return strip


def frame_pair_figure(
    lidar: np.ndarray, gt: np.ndarray, geom: BevGeometry, goal_px: np.ndarray | None, title: str, scale: int = 2
) -> np.ndarray:
    """OL | GT side by side in the KITTI-360 palette, ego and goal marked, with a legend.

    Args:
        lidar, gt: (H, W) uint8 KITTI-360 ids.
        goal_px: (2,) goal (px, py) or None.
        scale: integer upscaling (nearest) so single pixels stay visible.

    Returns:
        (H', W', 3) uint8 RGB.
    """
    panels = []
    for name, ids in (("OL: lidar scan", lidar), ("GT: aggregated map", gt)):
        rgb = cv2.resize(L.colorize(ids), None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
        rgb = draw_ego_and_goal(rgb, geom, goal_px, scale)
        panels.append(_title(rgb, name))
    gap = np.full((panels[0].shape[0], 8, 3), 255, dtype=np.uint8)
    body = np.concatenate([panels[0], gap, panels[1]], axis=1)
    head = np.full((30, body.shape[1], 3), 255, dtype=np.uint8)
    cv2.putText(head, title, (6, 21), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([head, body, legend(np.concatenate([lidar.ravel(), gt.ravel()]), body.shape[1])], axis=0)


def write_png(path: str, rgb: np.ndarray) -> None:
    """Write an RGB image as PNG (raises OSError when it cannot)."""
    if not cv2.imwrite(path, np.ascontiguousarray(rgb[:, :, ::-1])):
        raise OSError(f"could not write {path}")


BLUE = (30, 90, 255)


@dataclass
class PlanPanel:
    """What one column of the planning figure shows (one layer of one frame)."""

    name: str
    class_map: np.ndarray  # (H, W) uint8 ids
    drivable: np.ndarray  # (H, W) bool
    skeleton: np.ndarray  # (H, W) bool
    waypoints: np.ndarray  # (K, 2) px, py
    path: np.ndarray  # (P, 3) px, py, theta
    start: tuple[float, float, float]
    local_goal: np.ndarray | None
    goal_px: np.ndarray
    status: str


def _dot(img: np.ndarray, p: np.ndarray | tuple[float, float], scale: int, rgb: tuple[int, int, int], r: int) -> None:
    cv2.circle(img, (int(round(float(p[0]) * scale)), int(round(float(p[1]) * scale))), r, rgb, -1, cv2.LINE_AA)


def plan_figure(panels: list[PlanPanel], geom: BevGeometry, title: str, scale: int = 2) -> np.ndarray:
    """The paper's Figure 1 / 3 layout: a column per layer; rows = semantic map (ego white, goal
    green), skeleton with waypoints (blue), planned path (blue nodes, start pink, goal green)."""
    cols = []
    r = max(2, 2 * scale)
    for p in panels:
        up = lambda a: cv2.resize(a, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)  # noqa: E731
        sem = draw_ego_and_goal(up(L.colorize(p.class_map)), geom, p.goal_px, scale)
        sk = np.zeros((*p.drivable.shape, 3), np.uint8)
        sk[p.drivable] = (70, 70, 70)
        sk = up(sk)
        sk[up(p.skeleton.astype(np.uint8)) > 0] = BLUE
        for w in p.waypoints:
            _dot(sk, w, scale, BLUE, r + 1)
        pl = np.zeros((*p.drivable.shape, 3), np.uint8)
        pl[p.drivable] = (255, 255, 255)
        pl = up(pl)
        for q in p.path:
            _dot(pl, q, scale, BLUE, max(1, r - 1))
        _dot(pl, p.start, scale, START_RGB, r + 2)
        if p.local_goal is not None:
            _dot(pl, p.local_goal, scale, GOAL_RGB, r + 2)
        gap = np.full((6, sem.shape[1], 3), 255, np.uint8)
        col = np.concatenate([_title(sem, p.name), gap, sk, gap, _title(pl, f"path: {p.status}")], axis=0)
        cols.append(col)
        cols.append(np.full((col.shape[0], 8, 3), 255, np.uint8))
    body = np.concatenate(cols[:-1], axis=1)
    head = np.full((30, body.shape[1], 3), 255, dtype=np.uint8)
    cv2.putText(head, title, (6, 21), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([head, body], axis=0)
