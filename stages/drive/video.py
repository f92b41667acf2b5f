"""A drive as a video: per frame, the scan | the map planned on, its skeleton and the plan | the
GT map with the plan and the car's actual future path; a header names the frame, the turn
event and how far its entry is, the plan's status and the latency.

MP4 in H.264 (``libx264``, ``yuv420p``, ``+faststart``: what browsers and repository previews
play) through the ffmpeg that the imageio-ffmpeg package ships; an animated GIF through Pillow
only when the path ends in ``.gif``. The file is written beside its target and moved into place
when it is finished, so an interrupted drive leaves no half-written video.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Generator
from pathlib import Path

import cv2
import numpy as np

from stages.core import labels as L
from stages.viz import BLUE, GOAL_RGB, START_RGB, draw_ego_and_goal

PLAN_RGB = (0, 220, 255)
ROUTE_RGB = (255, 255, 255)


def _poly(img: np.ndarray, pts: np.ndarray, scale: int, rgb: tuple[int, int, int], thick: int) -> None:
    if len(pts) >= 2:
        p = np.round(np.asarray(pts)[:, :2] * scale).astype(np.int32)
        cv2.polylines(img, [p], False, rgb, thick, cv2.LINE_AA)


def _label(panel: np.ndarray, text: str) -> np.ndarray:
    bar = np.full((24, panel.shape[1], 3), 255, np.uint8)
    cv2.putText(bar, text, (6, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([bar, panel], axis=0)


def drive_frame_image(info: dict, scale: int = 2) -> np.ndarray:
    """One video frame (H, W, 3) uint8 RGB from what ``drive_file``'s ``on_frame`` passes."""
    step, geom = info["step"], info["geom"]
    up = lambda a: cv2.resize(a, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)  # noqa: E731
    goal = step.local_goal
    scan = draw_ego_and_goal(up(L.colorize(info["scan"])), geom, goal, scale)
    planned = up(L.colorize(step.class_map))
    planned[up(step.graph.skeleton.astype(np.uint8)) > 0] = BLUE
    _poly(planned, step.plan.path, scale, PLAN_RGB, 2)
    planned = draw_ego_and_goal(planned, geom, goal, scale)
    gt = up(L.colorize(info["gt"]))
    _poly(gt, info["future_px"], scale, ROUTE_RGB, 2)
    _poly(gt, step.plan.path, scale, PLAN_RGB, 2)
    cx, cy = geom.ego_px
    cv2.circle(gt, (int(cx * scale), int(cy * scale)), 3 * scale, START_RGB, -1, cv2.LINE_AA)
    if goal is not None:
        cv2.circle(gt, (int(goal[0] * scale), int(goal[1] * scale)), 3 * scale, GOAL_RGB, -1, cv2.LINE_AA)
    gap = np.full((scan.shape[0] + 24, 6, 3), 255, np.uint8)
    body = np.concatenate([_label(scan, "scan (what the car sees)"), gap,
                           _label(planned, f"{info['row']}: map, skeleton, plan"), gap,
                           _label(gt, "GT: plan (cyan), path driven (white)")], axis=1)  # fmt: skip
    turn = info["turn_id"]
    where = f"turn {turn}: {info['to_entry_m']:.0f} m before its entry" if turn >= 0 else "no turn ahead"
    status = step.plan.status + (" (reused)" if step.reused else "")
    text = f"frame {info['frame']}   {where}   plan {status}   {step.ms['total']:.0f} ms"
    head = np.full((30, body.shape[1], 3), 255 if turn < 0 else 235, np.uint8)
    cv2.putText(head, text, (6, 21), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0) if turn < 0 else (160, 0, 0), 1,
                cv2.LINE_AA)  # fmt: skip
    return np.concatenate([head, body], axis=0)


class DriveVideo:
    """Collects frames and writes ``path`` (H.264 MP4, or a GIF when the path ends in ``.gif``).

    ``still`` keeps the frame nearest the middle of the first turn event's window: the picture
    a README shows.
    """

    def __init__(self, path: Path, fps: float = 10.0, scale: int = 2,
                 draw: Callable[[dict, int], np.ndarray] = drive_frame_image) -> None:  # fmt: skip
        self.path, self.fps, self.scale, self.draw = Path(path), fps, scale, draw
        self.gif = self.path.suffix.lower() == ".gif"
        self.partial = self.path.with_name(self.path.stem + ".partial" + self.path.suffix)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._encoder: Generator[None, bytes, None] | None = None
        self._size: tuple[int, int] | None = None
        self.gif_frames: list[np.ndarray] = []
        self.still: np.ndarray | None = None
        self._turn_frames: list[np.ndarray] = []
        self._first_turn: int | None = None

    def _start(self, width: int, height: int) -> Generator[None, bytes, None]:
        import imageio_ffmpeg

        encoder = imageio_ffmpeg.write_frames(
            str(self.partial), (width, height), fps=self.fps, codec="libx264", pix_fmt_in="rgb24",
            pix_fmt_out="yuv420p", macro_block_size=2, quality=None, output_params=["-crf", "23", "-movflags",
            "+faststart"], ffmpeg_log_level="error",
        )  # fmt: skip
        encoder.send(None)  # start ffmpeg
        return encoder

    def add(self, info: dict) -> None:
        """Draw one frame (``draw``: by default of ``drive_file``'s ``on_frame``) and append it."""
        self.add_image(self.draw(info, self.scale), int(info.get("turn_id", -1)))

    def add_image(self, img: np.ndarray, turn_id: int = -1) -> None:
        """Append a drawn frame (H, W, 3) uint8; ``turn_id`` >= 0 marks a turn's frames (the still)."""
        if turn_id >= 0 and self._first_turn in (None, turn_id):
            self._first_turn = turn_id
            self._turn_frames.append(img)
        if self.gif:
            self.gif_frames.append(cv2.resize(img, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA))
            return
        # yuv420p halves the chroma planes: pad to even sides (white) rather than let ffmpeg rescale.
        h, w = img.shape[:2]
        img = np.pad(img, ((0, h % 2), (0, w % 2), (0, 0)), constant_values=255)
        if self._encoder is None:
            self._size = (img.shape[1], img.shape[0])
            self._encoder = self._start(*self._size)
        self._encoder.send(np.ascontiguousarray(img).tobytes())

    def close(self) -> Path:
        """Finish the file and move it into place; returns its path."""
        if self._turn_frames:
            self.still = self._turn_frames[len(self._turn_frames) // 2]
        if self.gif:
            from PIL import Image

            if self.gif_frames:
                images = [Image.fromarray(f) for f in self.gif_frames]
                images[0].save(self.partial, save_all=True, append_images=images[1:],
                               duration=int(1000 / self.fps), loop=0)  # fmt: skip
        elif self._encoder is not None:
            self._encoder.close()
            self._encoder = None
        if self.partial.exists():
            os.replace(self.partial, self.path)
        return self.path
