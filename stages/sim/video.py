"""A closed-loop episode as a video: what the car saw, the map it planned on and its plan, and the
scene's GT with the car's trail; the outcome on the last frames."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from stages.core import labels as L
from stages.core.geometry import BevGeometry, invert_rigid
from stages.drive.video import PLAN_RGB, DriveVideo, _label, _poly
from stages.sim.episode import Episode
from stages.sim.loop import EpisodeResult
from stages.sim.navigation import goal_px_of
from stages.sim.world import SceneRaster
from stages.viz import BLUE, GOAL_RGB, START_RGB, draw_ego_and_goal

TRAIL_RGB = (255, 60, 60)
ROUTE_RGB = (255, 255, 255)
#: Frames the outcome is held for at the end (1 s at 10 Hz).
HOLD_FRAMES = 10


def _world_to_px(xy: np.ndarray, world_from_ego: np.ndarray, geom: BevGeometry) -> np.ndarray:
    ego = invert_rigid(np.asarray(world_from_ego, np.float64))
    return geom.ego_to_px(np.asarray(xy, np.float64)[:, :2] @ ego[:2, :2].T + ego[:2, 3])


class SimVideo:
    """Collects an episode's steps (``run_episode``'s ``on_step``) and writes ``path`` (.mp4 or .gif)."""

    def __init__(self, path: Path, raster: SceneRaster, geom: BevGeometry, row: str, scale: int = 2) -> None:
        self.raster, self.geom, self.row, self.scale = raster, geom, row, scale
        self.video = DriveVideo(path, scale=scale)
        self.last: np.ndarray | None = None
        self.route_xy: np.ndarray | None = None

    def add(self, info: dict) -> None:
        """Draw one step and append it."""
        geom, s = self.geom, self.scale
        step, wfe = info["step"], info["world_from_ego"]
        up = lambda a: cv2.resize(a, None, fx=s, fy=s, interpolation=cv2.INTER_NEAREST)  # noqa: E731
        goal = step.local_goal
        scan = draw_ego_and_goal(up(L.colorize(info["scan"])), geom, goal, s)
        target = goal_px_of(info["target"], wfe, geom)
        if geom.inside(target):
            cv2.drawMarker(scan, (int(target[0] * s), int(target[1] * s)), GOAL_RGB, cv2.MARKER_CROSS, 12, 2)
        planned = up(L.colorize(step.class_map))
        if step.graph.skeleton.any():
            planned[up(step.graph.skeleton.astype(np.uint8)) > 0] = BLUE
        _poly(planned, step.plan.path, s, PLAN_RGB, 2)
        planned = draw_ego_and_goal(planned, geom, goal, s)
        gt = up(L.colorize(self.raster.gt_bev(wfe, geom)))
        if self.route_xy is not None:
            _poly(gt, _world_to_px(self.route_xy, wfe, geom), s, ROUTE_RGB, 1)
        _poly(gt, _world_to_px(info["trail"][:, 1:3], wfe, geom), s, TRAIL_RGB, 2)
        _poly(gt, step.plan.path, s, PLAN_RGB, 2)
        cx, cy = geom.ego_px
        cv2.circle(gt, (int(cx * s), int(cy * s)), 3 * s, START_RGB, -1, cv2.LINE_AA)
        gap = np.full((scan.shape[0] + 24, 6, 3), 255, np.uint8)
        body = np.concatenate([_label(scan, "scan (what the car sees); + the navigation target"), gap,
                               _label(planned, f"{self.row}: map, skeleton, plan"), gap,
                               _label(gt, "scene GT: route (white), trail (red), plan (cyan)")], axis=1)  # fmt: skip
        speed = float(info["trail"][-1, 4])
        status = step.plan.status + (" (reused)" if step.reused else "")
        text = (
            f"t {info['t_s']:5.1f} s   {speed * 3.6:4.0f} km/h   next: {info['turn'] or 'destination'}   plan {status}"
        )
        head = np.full((30, body.shape[1], 3), 255, np.uint8)
        cv2.putText(head, text, (6, 21), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
        img = np.concatenate([head, body], axis=0)
        self.last = img
        self.video.add_image(img, 0 if info["turn"] in ("left", "right") else -1)

    def start(self, episode: Episode) -> None:
        """Show ``episode``'s route (for the reader; the car never sees it)."""
        self.route_xy = episode.route.xy

    def finish(self, episode: Episode, result: EpisodeResult) -> None:
        """Hold the last frame with the episode's outcome."""
        if self.last is None:
            return
        img = self.last.copy()  # the header becomes the outcome (every frame keeps one size)
        img[:30] = (0, 150, 0) if result.outcome == "reached" else (200, 0, 0)
        text = (f"{result.outcome}: route completion {100 * result.route_completion:.0f} %, "
                f"{result.distance_m:.0f} m in {result.time_s:.1f} s")  # fmt: skip
        cv2.putText(img, text, (6, 21), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1, cv2.LINE_AA)
        for _ in range(HOLD_FRAMES):
            self.video.add_image(img)

    def close(self) -> Path:
        """Finish the file; returns its path."""
        return self.video.close()

    @property
    def still(self) -> np.ndarray | None:
        return self.video.still
