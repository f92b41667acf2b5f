"""Pictures of BEV images: palette, ego and goal markers, side-by-side panels (arrays in, arrays out)."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from stages.core import labels as L
from stages.core.geometry import BevGeometry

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

    Parameters
    ----------
    lidar, gt
        (H, W) uint8 KITTI-360 ids.
    goal_px
        (2,) goal (px, py) or None.
    scale
        integer upscaling (nearest) so single pixels stay visible.

    Returns
    -------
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


def write_png(path: str | os.PathLike, rgb: np.ndarray) -> None:
    """Write an RGB image (H, W, 3) uint8 as PNG, through a partial file beside it, so a kill
    never leaves half a picture at ``path`` (raises OSError when it cannot)."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    partial = target.with_name(f"{target.stem}.partial{target.suffix}")  # cv2 picks the format by suffix
    if not cv2.imwrite(str(partial), np.ascontiguousarray(rgb[:, :, ::-1])):
        partial.unlink(missing_ok=True)
        raise OSError(f"could not write {path}")
    os.replace(partial, target)


BLUE = (30, 90, 255)


@dataclass
class PlanPanel:
    """What one column of the planning figure shows (one layer of one frame)."""

    name: str
    layer: str  # lidar, gt or pred
    class_map: np.ndarray  # (H, W) uint8 ids
    drivable: np.ndarray  # (H, W) bool
    skeleton: np.ndarray  # (H, W) bool
    waypoints: np.ndarray  # (K, 2) px, py
    path: np.ndarray  # (P, 3) px, py, theta
    start: tuple[float, float, float]
    local_goal: np.ndarray | None
    goal_px: np.ndarray
    status: str


def _dot(img: np.ndarray, p: np.ndarray | Sequence[float], scale: int, rgb: tuple[int, int, int], r: int) -> None:
    cv2.circle(img, (int(round(float(p[0]) * scale)), int(round(float(p[1]) * scale))), r, rgb, -1, cv2.LINE_AA)


def _panel_images(p: PlanPanel, geom: BevGeometry, scale: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Semantic map (ego, goal), skeleton with waypoints on the drivable mask, path on it."""
    r = max(2, 2 * scale)
    up = lambda a: cv2.resize(a, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)  # noqa: E731
    sem = draw_ego_and_goal(up(L.colorize(p.class_map)), geom, p.goal_px, scale)
    sk: np.ndarray = np.zeros((*p.drivable.shape, 3), np.uint8)
    sk[p.drivable] = (70, 70, 70)
    sk = up(sk)
    sk[up(p.skeleton.astype(np.uint8)) > 0] = BLUE
    for w in p.waypoints:
        _dot(sk, w, scale, BLUE, r + 1)
    pl: np.ndarray = np.zeros((*p.drivable.shape, 3), np.uint8)
    pl[p.drivable] = (255, 255, 255)
    pl = up(pl)
    for q in p.path:
        _dot(pl, q, scale, BLUE, max(1, r - 1))
    _dot(pl, p.start, scale, START_RGB, r + 2)
    if p.local_goal is not None:
        _dot(pl, p.local_goal, scale, GOAL_RGB, r + 2)
    return sem, sk, pl


def figure1(lidar: PlanPanel, model: PlanPanel, geom: BevGeometry, title: str, scale: int = 2) -> np.ndarray:
    """The paper's Figure 1: lidar BEV | inpainted BEV | skeleton with waypoints | planned path."""
    sem_l, _, _ = _panel_images(lidar, geom, scale)
    sem_m, sk, pl = _panel_images(model, geom, scale)
    tiles = [_title(sem_l, "(1) lidar scan (OL)"), _title(sem_m, f"(2) {model.name}"),
             _title(sk, "(3) skeleton + waypoints"), _title(pl, f"(4) path: {model.status}")]  # fmt: skip
    gap = np.full((tiles[0].shape[0], 8, 3), 255, np.uint8)
    body = np.concatenate([tiles[0], gap, tiles[1], gap, tiles[2], gap, tiles[3]], axis=1)
    head = np.full((30, body.shape[1], 3), 255, dtype=np.uint8)
    cv2.putText(head, title, (6, 21), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([head, body], axis=0)


def plan_figure(panels: list[PlanPanel], geom: BevGeometry, title: str, scale: int = 2) -> np.ndarray:
    """The paper's Figure 1 / 3 layout: a column per layer; rows = semantic map (ego white, goal
    green), skeleton with waypoints (blue), planned path (blue nodes, start pink, goal green)."""
    cols = []
    for p in panels:
        sem, sk, pl = _panel_images(p, geom, scale)
        gap = np.full((6, sem.shape[1], 3), 255, np.uint8)
        col = np.concatenate([_title(sem, p.name), gap, sk, gap, _title(pl, f"path: {p.status}")], axis=0)
        cols.append(col)
        cols.append(np.full((col.shape[0], 8, 3), 255, np.uint8))
    body = np.concatenate(cols[:-1], axis=1)
    head = np.full((30, body.shape[1], 3), 255, dtype=np.uint8)
    cv2.putText(head, title, (6, 21), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([head, body], axis=0)


PALETTE_LINES = [
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
]


def line_plot(
    series: dict[str, tuple[np.ndarray, np.ndarray]],
    title: str,
    xlabel: str,
    ylabel: str,
    size: tuple[int, int] = (480, 300),
) -> np.ndarray:
    """A small line plot (RGB uint8, ``size`` = (width, height)): one line per series, legend top right.

    NaN values break the line. Deterministic: same inputs, same pixels.
    """
    w, h = size
    img = np.full((h, w, 3), 255, np.uint8)
    left, right, top, bottom = 54, 12, 26, 40
    xs = [x for x, _ in series.values() if len(x)]
    ys = [y[np.isfinite(y)] for _, y in series.values() if np.isfinite(y).any()]
    x0, x1 = (min(float(x.min()) for x in xs), max(float(x.max()) for x in xs)) if xs else (0.0, 1.0)
    y0, y1 = (min(float(y.min()) for y in ys), max(float(y.max()) for y in ys)) if ys else (0.0, 1.0)
    if x1 <= x0:
        x1 = x0 + 1.0
    if y1 <= y0:
        y1 = y0 + 1.0
    pad = 0.05 * (y1 - y0)
    y0, y1 = y0 - pad, y1 + pad
    to_px = lambda x, y: (
        int(left + (x - x0) / (x1 - x0) * (w - left - right)),
        int(h - bottom - (y - y0) / (y1 - y0) * (h - top - bottom)),
    )  # noqa: E731
    cv2.rectangle(img, (left, top), (w - right, h - bottom), (0, 0, 0), 1)
    font = cv2.FONT_HERSHEY_SIMPLEX
    for k in range(5):
        yv = y0 + (y1 - y0) * k / 4
        _, py = to_px(x0, yv)
        cv2.line(img, (left - 3, py), (left, py), (0, 0, 0), 1)
        cv2.putText(img, f"{yv:.3g}", (2, py + 4), font, 0.33, (0, 0, 0), 1, cv2.LINE_AA)
        xv = x0 + (x1 - x0) * k / 4
        px, _ = to_px(xv, y0)
        cv2.line(img, (px, h - bottom), (px, h - bottom + 3), (0, 0, 0), 1)
        cv2.putText(img, f"{xv:.0f}", (px - 8, h - bottom + 14), font, 0.33, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, title, (left, 18), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, xlabel, (w // 2 - 30, h - 8), font, 0.38, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, ylabel, (left + 4, top + 12), font, 0.33, (90, 90, 90), 1, cv2.LINE_AA)
    for k, (name, (x, y)) in enumerate(series.items()):
        color = PALETTE_LINES[k % len(PALETTE_LINES)]
        pts = [to_px(float(a), float(b)) if np.isfinite(b) else None for a, b in zip(x, y, strict=True)]
        for a, b in zip(pts, pts[1:], strict=False):
            if a is not None and b is not None:
                cv2.line(img, a, b, color, 2, cv2.LINE_AA)
        for a in pts:
            if a is not None:
                cv2.circle(img, a, 2, color, -1, cv2.LINE_AA)
        ly = top + 14 + 14 * k
        cv2.line(img, (w - right - 90, ly - 4), (w - right - 74, ly - 4), color, 2)
        cv2.putText(img, name, (w - right - 70, ly), font, 0.36, (0, 0, 0), 1, cv2.LINE_AA)
    return img


def grid(images: list[np.ndarray], cols: int) -> np.ndarray:
    """Tile equally sized RGB images into a grid with white gaps."""
    h, w = images[0].shape[:2]
    rows = (len(images) + cols - 1) // cols
    out = np.full((rows * (h + 6), cols * (w + 6), 3), 255, np.uint8)
    for k, im in enumerate(images):
        r, c = divmod(k, cols)
        out[r * (h + 6) : r * (h + 6) + h, c * (w + 6) : c * (w + 6) + w] = im
    return out
