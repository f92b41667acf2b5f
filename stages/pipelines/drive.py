"""``occplan drive``: replay a frames file in order through the online loop; ``occplan.drive``.

Frames are taken in driving order (frame id); a gap of more than :data:`MAX_GAP_FRAMES` ids
(between the chunks of a split, or frames without a pose) starts a new stretch: the previous
plan is forgotten and no stability pair spans it. Per frame the artifact keeps the plan,
its status, whether it was reused, the stage timings, its safety against the frame's GT and
whether it takes the turn (in turn windows). ``summarise_drive_files`` pools drives (several
sequences, one configuration) into the log-replay table.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from stages.core.calibration import refuse_foreign_calibration
from stages.core.codes import STATUSES
from stages.core.errors import InputError
from stages.core.geometry import BevGeometry, path_to_other_frame
from stages.core.splits import split_rows
from stages.drive.metrics import (
    DIFFERENCE_KEYS,
    STAGES,
    DriveFigures,
    DriveFrames,
    Estimate,
    Spread,
    stability_m,
    summarise,
)
from stages.io import artifacts as A
from stages.io.drive import read_drive, write_drive
from stages.io.file_set import staged_files, summary_set
from stages.io.frames import open_frames
from stages.metrics.formatting import value_interval, value_pm
from stages.metrics.paths import heading_change_deg
from stages.metrics.registry import end_to_path_px, takes_the_turn
from stages.metrics.safety import FrameSafety, SafetyJudge
from stages.metrics.tables import finite_or_none
from stages.planning.frame import start_pose
from stages.planning.online import DriveConfig, OnlinePlanner, Predictor, StepPlanner, StepResult
from stages.render.memory import FRAME_RATE_HZ, MAX_GAP_FRAMES, ScanMemory

#: The drive artifact's columns of :class:`FrameSafety`, in its field order.
SAFETY_COLUMNS = ("unsafe_share", "depth_m", "first_violation_m", "unknown_share", "violation_seen")

#: Frame ids further apart than this start a new stretch of driving.


def model_predictor(model_file: Path, device: str = "cpu") -> tuple[Predictor, str]:
    """A per-frame predictor of a trained model (batch 1, as a car runs it) and its row name."""
    from stages.models.inference import predict_maps
    from stages.models.registry import display_name
    from stages.pipelines.models import load_trained, resolve_device

    dev = resolve_device(device)
    model, tcfg, _, name = load_trained(model_file, dev)

    def predict(scan: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pred, road = predict_maps(model, scan[None], tcfg.work_px, dev)
        return pred[0], road[0].astype(np.float32)

    return predict, display_name(name)


@dataclass
class DriveSummary:
    """What a drive wrote: the artifact, its frame count, its figures and their Markdown table."""

    out: Path
    frames: int
    summary: DriveFigures
    markdown: str
    row: str = ""
    video: Path | None = None
    still: Path | None = None


def fill_predictor(method: str, frames_file: Path) -> tuple[Predictor, str]:
    """A per-frame predictor of a non-learned fill (:mod:`stages.fill`) and its row name."""
    from stages.core.catalog import FILL_DISPLAY
    from stages.fill import FILLS

    m_per_px = A.artifact_geometry(frames_file).m_per_px
    fill = FILLS[method]
    return (lambda scan: fill(scan, m_per_px)), FILL_DISPLAY[method]


def drive_with_video(
    frames_file: Path, out: Path, cfg: DriveConfig, *, model_file: Path | None = None, fill: str | None = None,
    split: str | None = "test", device: str = "auto", first: int | None = None, last: int | None = None,
    video: Path | None = None, still: Path | None = None, force: bool = True,
    progress: Callable[[int, int], None] | None = None, scan_memory_s: float = 0.0,
) -> DriveSummary:  # fmt: skip
    """``occplan drive``: the predictor of ``model_file`` or ``fill`` (neither: the frames' own
    ``cfg.layer``), the drive, and optionally its video and a still of its first turn."""
    from stages.drive.video import DriveVideo
    from stages.viz import write_png

    predictor: Predictor | None = None
    row = {"lidar": "OL", "gt": "GT"}.get(cfg.layer, "")
    if model_file is not None:
        predictor, row = model_predictor(model_file, device)
        refuse_foreign_calibration(cfg.calibration, row, model_file)
    elif fill is not None:
        predictor, row = fill_predictor(fill, frames_file)
        refuse_foreign_calibration(cfg.calibration, row, frames_file)
    targets = [*summary_set(out), *(p for p in (video, still) if p is not None)]
    with staged_files(targets, force=force) as staged:
        writer = DriveVideo(staged[video]) if video is not None else None
        s = drive_file(frames_file, out, cfg, predictor=predictor, row=row, split=split, first=first, last=last,
                       force=force, progress=progress, on_frame=writer.add if writer else None,
                       staged=staged, scan_memory_s=scan_memory_s)  # fmt: skip
        s.row = row
        if writer is not None and video is not None:
            writer.close()
            s.video = video if staged[video].exists() else None  # no frame drawn, no video
            if still is not None and writer.still is not None:
                write_png(str(staged[still]), writer.still)
                s.still = still
    return s


def drive_file(
    frames_file: Path, out: Path, cfg: DriveConfig, *, predictor: Predictor | None = None, row: str = "",
    split: str | None = None, first: int | None = None, last: int | None = None, force: bool = False,
    progress: Callable[[int, int], None] | None = None, on_frame: Callable[[dict], None] | None = None,
    planner: StepPlanner | None = None, staged: Mapping[Path, Path] | None = None, scan_memory_s: float = 0.0,
) -> DriveSummary:  # fmt: skip
    """Drive the frames of ``frames_file`` (a split, and/or frame ids ``first..last``) in order;
    write ``out`` and its summaries (:func:`summary_set`) as one set.

    The car plans with ``OnlinePlanner(cfg, geom, predictor)`` unless ``planner`` is given (any
    :class:`~stages.planning.online.StepPlanner`; ``cfg`` then only names the drive's layer and mode).

    ``on_frame`` receives, per frame, what a video needs (the step result, the scan, GT, the
    car's future route in this frame's pixels, turn information). ``staged`` is the staging of a
    larger set (:func:`~stages.io.file_set.staged_files`) the caller holds, with ``out`` in it.
    ``scan_memory_s`` > 0 fills each scan with those of the last ``scan_memory_s`` seconds
    (:class:`~stages.render.memory.ScanMemory`, moved by the frames' poses; KITTI-360's 10 Hz).
    """
    if staged is None:
        with staged_files(summary_set(out), force=force) as own:
            return drive_file(frames_file, out, cfg, predictor=predictor, row=row, split=split, first=first,
                              last=last, progress=progress, on_frame=on_frame, planner=planner, staged=own,
                              scan_memory_s=scan_memory_s)  # fmt: skip
    with open_frames(frames_file) as f:
        geom = A.geometry_of(f)
        ids = f["frame"][...]
        rows = split_rows(f["split"][...], split)
        if first is not None:
            rows = rows[ids[rows] >= first]
        if last is not None:
            rows = rows[ids[rows] <= last]
        rows = rows[np.argsort(ids[rows], kind="stable")]
        if len(rows) == 0:
            raise InputError(frames_file, "has no frames in the range asked")
        meta = {k: f[k][...] for k in ("pose", "goal_px", "turn_id", "difficulty", "goal_turn_deg", "route_s_m")}
        turns = {int(i): float(e) for i, e in zip(f["turns/id"][...], f["turns/entry_s_m"][...], strict=True)}
        planner = planner if planner is not None else OnlinePlanner(cfg, geom, predictor)
        rec = _Recorder(len(rows))
        memory = ScanMemory(geom, scan_memory_s) if scan_memory_s > 0 else None
        prev = None
        for k, r in enumerate(rows):
            r = int(r)
            if prev is not None and ids[r] - ids[prev] > MAX_GAP_FRAMES:
                planner.reset()
                if memory is not None:
                    memory.reset()
                prev = None
            scan, gt = f["lidar"][r], f["gt"][r]
            seen = None
            if memory is not None:
                seen = memory.update(scan, meta["pose"][r], float(ids[r]) / FRAME_RATE_HZ)
            step = planner.step(scan, gt, meta["goal_px"][r], meta["pose"][r], seen=seen)
            future_px = _future_route(meta, ids, r, geom)
            rec.add(k, step, scan, gt, geom, meta, r, prev, future_px)
            if on_frame is not None:
                on_frame({"step": step, "scan": scan, "gt": gt, "frame": int(ids[r]), "geom": geom,
                          "future_px": future_px, "turn_id": int(meta["turn_id"][r]),
                          "to_entry_m": _to_entry(meta, turns, r), "row": row})  # fmt: skip
            rec.prev_path = step.plan.path if step.plan.success else None
            prev = r
            if progress is not None:
                progress(k + 1, len(rows))
        frames_sha = A.sha256_file(frames_file)
    frames = rec.frames(ids[rows], meta, rows, turns)
    summary = summarise(frames)
    label = row or {"lidar": "OL", "gt": "GT"}.get(cfg.layer, "IM")
    params = {"layer": cfg.layer, "mode": cfg.mode, "warm_start": cfg.warm_start, "split": split, "first": first,
              "last": last, "planner": asdict(cfg.planner), "row": label,
              "scan_memory_s": scan_memory_s}  # fmt: skip
    h5, md_file, json_file = (staged[p] for p in summary_set(out))
    _write(h5, rec, ids[rows], meta, rows, turns, summary, params, frames_file, frames_sha, geom)
    md = drive_table({f"{label} ({cfg.mode})": summary})
    md_file.write_text(f"Log replay of {frames_file.name} ({len(rows)} frames)\n\n{md}", encoding="utf-8")
    doc = {"params": params, "summary": summary.as_json()}
    json_file.write_text(json.dumps(finite_or_none(doc), indent=1), encoding="utf-8")
    return DriveSummary(out, len(rows), summary, md)


class _Recorder:
    """Per-frame columns of a drive."""

    def __init__(self, n: int) -> None:
        self.paths: list[np.ndarray] = []
        self.status = np.zeros(n, np.uint8)
        self.reused = np.zeros(n, bool)
        self.local_goal = np.full((n, 2), np.nan, np.float32)
        self.ms = {s: np.zeros(n, np.float32) for s in STAGES}
        self.safety = FrameSafety.empty(n)
        self.end_to_route_m = np.full(n, np.nan)
        self.takes = np.full(n, -1, np.int8)
        self.stability = np.full(n, np.nan, np.float32)
        self.heading_change = np.full(n, np.nan, np.float32)
        self.prev_path: np.ndarray | None = None

    def add(self, k: int, step: StepResult, scan: np.ndarray, gt: np.ndarray, geom: BevGeometry, meta: dict, r: int,
            prev: int | None, future_px: np.ndarray) -> None:  # fmt: skip
        plan = step.plan
        self.paths.append(plan.path.astype(np.float32))
        self.status[k] = STATUSES.index(plan.status)
        self.reused[k] = step.reused
        if step.local_goal is not None:
            self.local_goal[k] = step.local_goal
        for s in STAGES:
            self.ms[s][k] = step.ms[s]
        if plan.success:
            SafetyJudge(gt, geom, scan).judge(plan.path, self.safety, k)
            self.heading_change[k] = heading_change_deg(plan.path)
            # GT's path in a log replay is the car's own future route.
            self.end_to_route_m[k] = end_to_path_px(plan.path, future_px) * geom.m_per_px
        if meta["turn_id"][r] >= 0:
            ok = plan.success and takes_the_turn(self.heading_change[k], float(meta["goal_turn_deg"][r]))
            self.takes[k] = int(ok)
        if prev is not None and self.prev_path is not None and plan.success:
            cur_from_prev = np.linalg.inv(meta["pose"][r]) @ meta["pose"][prev]
            moved = path_to_other_frame(self.prev_path, geom, cur_from_prev)
            start = start_pose(geom)
            self.stability[k] = stability_m([moved], [plan.path], (start[0], start[1]), geom.m_per_px)[0]

    def frames(self, ids: np.ndarray, meta: dict, rows: np.ndarray, turns: dict[int, float]) -> DriveFrames:
        n = len(rows)
        return DriveFrames(
            np.zeros(n, int), meta["turn_id"][rows], meta["route_s_m"][rows], meta["difficulty"][rows],
            self.status == 0, self.reused, self.takes, self.safety, self.end_to_route_m, self.stability,
            dict(self.ms), {(0, t): e for t, e in turns.items()},
        )  # fmt: skip


def _future_route(meta: dict, ids: np.ndarray, r: int, geom: BevGeometry) -> np.ndarray:
    """The car's own future positions (px) in frame ``r``'s image, from now until it first leaves
    the image.

    This is GT's path of a log replay: the frame's route goal is the route's point at the end of
    the turn (plus a margin), clipped where the route first leaves the view
    (:func:`stages.render.events.frame_events`), so the future route must reach at least as far
    as the goal. A cap by route distance (it was 60 m) cut it short of the goal in turns, and
    GT's own plans then "ended" up to 34 m from it.
    """
    s = meta["route_s_m"]
    later = np.nonzero((s > s[r]) & (ids >= ids[r]))[0]
    if len(later) == 0:
        return np.zeros((0, 2))
    later = later[np.argsort(s[later], kind="stable")]
    ego_from_world = np.linalg.inv(meta["pose"][r])
    xyz = (ego_from_world @ meta["pose"][later][:, :, 3].T).T[:, :2]
    px = geom.ego_to_px(xyz)
    inside = np.all((px >= 0) & (px <= geom.size_px - 1), axis=1)
    n_in = len(px) if inside.all() else int(np.argmin(inside))
    return px[:n_in]


def _to_entry(meta: dict, turns: dict[int, float], r: int) -> float:
    t = int(meta["turn_id"][r])
    return turns[t] - float(meta["route_s_m"][r]) if t in turns else math.nan


def _write(
    out: Path, rec: _Recorder, ids: np.ndarray, meta: dict, rows: np.ndarray, turns: dict[int, float],
    summary: DriveFigures, params: dict, frames_file: Path, frames_sha: str, geom: BevGeometry,
) -> None:  # fmt: skip
    cols = {"frame": ids.astype(np.int32), **{k: meta[k][rows] for k in ("turn_id", "difficulty", "goal_turn_deg",
                                                                         "route_s_m")},
            "status": rec.status, "reused": rec.reused.astype(np.uint8), "local_goal": rec.local_goal,
            "unsafe_share": rec.safety.unsafe_share.astype(np.float32),
            "depth_m": rec.safety.depth_m.astype(np.float32),
            "first_violation_m": rec.safety.first_violation_m.astype(np.float32),
            "unknown_share": rec.safety.unknown_share.astype(np.float32),
            "violation_seen": rec.safety.violation_seen.astype(np.float32),
            "end_to_route_m": rec.end_to_route_m.astype(np.float32), "takes_turn": rec.takes,
            "stability_m": rec.stability,
            "heading_change_deg": rec.heading_change, **{f"ms_{k}": v for k, v in rec.ms.items()}}  # fmt: skip
    write_drive(out, params=params, frames_file=frames_file, frames_sha=frames_sha, geometry=geom, force=True,
                summary_json=json.dumps(finite_or_none(summary.as_json())), status_names=list(STATUSES),
                turn_entry_s_m=turns, paths=rec.paths, columns=cols)  # fmt: skip


def read_drive_frames(paths: list[Path]) -> DriveFrames:
    """The per-frame records of several ``occplan.drive`` files, pooled (each its own group)."""
    parts = []
    entries: dict[tuple[int, int], float] = {}
    for g, p in enumerate(paths):
        names = ("turn_id", "route_s_m", "difficulty", "status", "reused", "takes_turn", *SAFETY_COLUMNS,
                 "end_to_route_m", "stability_m", *(f"ms_{s}" for s in STAGES))  # fmt: skip
        cols, turns = read_drive(p, names)
        n = len(cols["status"])
        cols["group"] = np.full(n, g)
        parts.append(cols)
        entries |= {(g, t): e for t, e in turns.items()}
    cat = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    return DriveFrames(
        cat["group"], cat["turn_id"], cat["route_s_m"], cat["difficulty"], cat["status"] == 0,
        cat["reused"].astype(bool), cat["takes_turn"],
        FrameSafety(*(cat[k].astype(np.float64) for k in SAFETY_COLUMNS)), cat["end_to_route_m"].astype(np.float64),
        cat["stability_m"], {s: cat[f"ms_{s}"] for s in STAGES}, entries,
    )  # fmt: skip


def summarise_drive_files(paths: list[Path]) -> DriveFigures:
    """The log-replay figures of one configuration driven over several frames files."""
    return summarise(read_drive_frames(paths))


def drive_table(rows: dict[str, DriveFigures]) -> str:
    """The log-replay table (Markdown): a row per configuration."""
    header = ["Drive", "Safe commitment (m)", "Committed events (%)", "Stability median / p95 (m)",
              "Compliant, of all frames (%)", "Non-compliant (%)", "Non-compliant within 10 m (%)",
              "Touching plans (%)", "Failed (%)", "Reused (%)", "Latency median / p95 / max (ms)", "Over 100 ms (%)",
              "Frames", "Turn events"]  # fmt: skip
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    nan = float("nan")
    for name, s in rows.items():
        lat = s.latency_ms.get("total", Spread(nan, nan, nan))
        c = s.commitment_m
        cells = [
            name, value_pm(c.value, c.low, c.high, 1) if c else "N/A",
            f"{s.committed_pct if s.committed_pct is not None else nan:.0f}",
            f"{s.stability_median_m:.2f} / {s.stability_p95_m:.2f}", _pm(s.shares["compliant_pct"], 1),
            _pm(s.shares["noncompliant_pct"], 1), _pm(s.shares["noncompliant_10m_pct"], 1),
            _pm(s.shares["unsafe_plans_pct"], 1), f"{s.failed_pct:.1f}", f"{s.reused_pct:.0f}",
            f"{lat.median:.1f} / {lat.p95:.1f} / {lat.max:.0f}", f"{s.over_budget_pct:.1f}", str(s.frames),
            str(s.turn_events),
        ]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _pm(e: Estimate, digits: int) -> str:
    return value_pm(e.value, e.low, e.high, digits)


def drive_differences_table(diffs: dict[str, dict[str, Estimate]]) -> str:
    """Paired differences of drives (Markdown): a row per ``"B - A"`` comparison, the 95 % interval
    in brackets, in bold where it excludes 0."""
    header = [
        "Difference",
        "Safe commitment (m)",
        "Compliant, of all frames (%)",
        "Non-compliant within 10 m (%)",
        "Touching plans (%)",
        "Failed (%)",
    ]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for name, d in diffs.items():
        cells = [name]
        for key in DIFFERENCE_KEYS:
            e = d.get(key)
            digits = 1
            cells.append(value_interval(e.value, e.low, e.high, digits, bold=True) if e else "N/A")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
