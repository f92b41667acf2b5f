"""Pictures of BEV images: palette, ego and goal markers, side-by-side panels (arrays in, arrays out)."""

from __future__ import annotations

import math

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
