"""Render a whole sequence into an ``occplan.frames`` artifact, streaming frame batches.

Memory stays flat with sequence length: frames are rendered in small batches (by worker
processes when ``workers > 1``), written into pre-sized per-frame chunks and dropped.
Results do not depend on ``workers``: each frame is rendered on its own, deterministically.
"""

from __future__ import annotations

import multiprocessing as mp
import multiprocessing.pool
import os
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from stages.core.geometry import BevGeometry
from stages.core.splits import SPLIT_NAMES
from stages.io import artifacts as A
from stages.io.frames import create_frame_stacks, write_frames_header
from stages.io.parts import FrameParts, frame_ranges, run_key
from stages.render.events import HARD, EventConfig, frame_events
from stages.render.semantickitti import SemanticKittiConfig, SemanticKittiRenderer, SemanticKittiSequence
from stages.render.sequence import FramePlan, FrameRenderer, Kitti360Sequence, RenderConfig
from stages.render.split import SplitConfig, assign_splits
from stages.render.stats import group_shares

BATCH = 8
#: Frames per resumable part (a multiple of BATCH): at most this much work is lost to a crash.
RANGE_FRAMES = 128


def _part_datasets(size: int) -> dict[str, tuple[type, tuple[int, ...]]]:
    return {"lidar": (np.uint8, (size, size)), "gt": (np.uint8, (size, size)), "scan_points": (np.int32, ()),
            "labelled_fraction": (np.float32, ())}  # fmt: skip


@dataclass
class RenderSummary:
    frames: int
    skipped_no_pose: int
    skipped_no_scan: int
    turns: int
    hard_frames: int
    split_counts: dict[str, int]
    out: str
    resumed_frames: int = 0


_worker: FrameRenderer | SemanticKittiRenderer | None = None


def _init_worker(root: str, seq: int, geom: BevGeometry, cfg: RenderConfig | SemanticKittiConfig) -> None:
    global _worker
    if isinstance(cfg, SemanticKittiConfig):
        _worker = SemanticKittiRenderer(root, seq, geom, cfg)
    else:
        _worker = FrameRenderer(root, seq, geom, cfg)


def _render_batch(task: tuple[np.ndarray, np.ndarray, np.ndarray]) -> list[tuple[np.ndarray, np.ndarray, int, float]]:
    assert _worker is not None
    frames, wfv, wfe = task
    out = []
    for f, a, b in zip(frames, wfv, wfe, strict=True):
        r = _worker.render(int(f), a, b)
        out.append((r.lidar, r.gt, r.scan_points, r.labelled_fraction))
    return out


def single_threaded_pool(workers: int, initializer: Callable | None = None, initargs: tuple = ()) -> mp.pool.Pool:
    """Worker processes whose BLAS, OpenMP and numba use one thread each: the processes are the
    parallelism (``spawn``: no inherited locks or thread pools)."""
    names = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")
    saved = {k: os.environ.get(k) for k in names}
    os.environ.update({k: "1" for k in names})
    try:
        return mp.get_context("spawn").Pool(workers, initializer=initializer, initargs=initargs)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def render_sequence(
    root: str | Path,
    seq: int,
    out: str | Path,
    *,
    geom: BevGeometry,
    cfg: RenderConfig | SemanticKittiConfig = RenderConfig(),  # noqa: B008
    events_cfg: EventConfig = EventConfig(),  # noqa: B008
    split_cfg: SplitConfig | None = None,
    workers: int = 1,
    first: int | None = None,
    last: int | None = None,
    force: bool = False,
    source: str = "kitti360",
    progress: Callable[[int, int], None] | None = None,
    scan_memory_s: float = 0.0,
) -> RenderSummary:
    """Render sequence ``seq`` of the dataset copy at ``root`` into ``out``: KITTI-360's layout
    with a :class:`RenderConfig`, SemanticKITTI's with a :class:`SemanticKittiConfig`. With
    ``scan_memory_s`` > 0 each frame's scan (``lidar``) is filled with what the scans of that many
    seconds before saw (:class:`~stages.render.memory.ScanMemory`, moved by the poses, frames at
    10 Hz; a gap of more than 3 frames starts it again): the scans a log replay with memory sees.

    Raises
    ------
    InputError
        missing or malformed input files, or an existing ``out`` without ``force``.
    """
    sequence: Kitti360Sequence | SemanticKittiSequence = (
        SemanticKittiSequence(root, seq) if isinstance(cfg, SemanticKittiConfig) else Kitti360Sequence(root, seq)
    )
    plan = sequence.plan(first, last)
    if len(plan.frames) == 0:
        raise A.InputError(Path(root), f"sequence {seq} has no frame with both a pose and a scan in the range asked")
    split_cfg = split_cfg or SplitConfig(seed=seq)
    ev = frame_events(plan.world_from_ego, geom, events_cfg)
    split = assign_splits(plan.world_from_ego[:, :2, 3], split_cfg, turn_id=ev.turn_id)
    n = len(plan.frames)
    size = geom.size_px
    params = {
        "seq": seq,
        "root": str(root),
        "source": source,
        "workers": workers,
        "first": first,
        "last": last,
        "size_px": size,
        "m_per_px": geom.m_per_px,
        "render": asdict(cfg),
        "events": asdict(events_cfg),
        "split": asdict(split_cfg),
        "scan_memory_s": scan_memory_s,
    }
    with A.create_artifact(out, "occplan.frames", stage="render", params=params, geometry=geom, force=force) as f:
        turn_columns = {
            "id": np.array([e.id for e in ev.events], dtype=np.int32),
            "first_frame": np.array([plan.frames[e.first_frame_index] for e in ev.events], dtype=np.int32),
            "last_frame": np.array([plan.frames[e.last_frame_index] for e in ev.events], dtype=np.int32),
            "heading_change_deg": np.array([e.heading_change_deg for e in ev.events], dtype=np.float32),
            "entry_s_m": np.array([e.entry_s_m for e in ev.events], dtype=np.float32),
            "exit_s_m": np.array([e.exit_s_m for e in ev.events], dtype=np.float32),
        }
        columns: dict[str, np.ndarray] = {
            "pose": plan.world_from_ego.astype(np.float64), "frame": plan.frames.astype(np.int32),
            "split": split.astype(np.uint8), "turn_id": ev.turn_id.astype(np.int32),
            "difficulty": ev.difficulty.astype(np.uint8), "goal_px": ev.goal_px.astype(np.float32),
            "goal_clipped": ev.goal_clipped.astype(np.uint8), "goal_turn_deg": ev.goal_turn_deg.astype(np.float32),
            "route_s_m": ev.route_s_m.astype(np.float64),
        }  # fmt: skip
        write_frames_header(f, seq=seq, source=source, frames_without_pose=len(plan.no_pose),
                            frames_without_scan=len(plan.no_scan), turns=turn_columns, columns=columns)  # fmt: skip

        # Frames are rendered range by range into <out>.parts/, so a killed run resumes there.
        key = run_key({**{k: v for k, v in params.items() if k != "workers"}, "files": sequence.fingerprint()})
        parts = FrameParts(out, key, _part_datasets(size))
        ranges = frame_ranges(n, RANGE_FRAMES)
        finished = parts.done(ranges)
        resumed = sum(b - a for a, b in finished)
        _render_ranges(plan, [r for r in ranges if r not in finished], parts, (str(root), seq, geom, cfg), workers,
                       progress, resumed, n)  # fmt: skip
        create_frame_stacks(f, n, size)
        parts.copy_into(f, ranges)
        if scan_memory_s > 0:
            _fill_from_memory(f["lidar"], plan.frames, plan.world_from_ego, geom, scan_memory_s)
    parts.remove()
    counts = {SPLIT_NAMES[k]: int(np.sum(split == k)) for k in SPLIT_NAMES}
    hard = int((ev.difficulty == HARD).sum())
    return RenderSummary(n, len(plan.no_pose), len(plan.no_scan), len(ev.events), hard, counts, str(out), resumed)


def _fill_from_memory(lidar: Any, frames: np.ndarray, world_from_ego: np.ndarray, geom: BevGeometry,
                      window_s: float) -> None:  # fmt: skip
    """Each scan of the (N, H, W) dataset ``lidar`` filled in frame order from the ones before
    it (:class:`~stages.render.memory.ScanMemory`), in place."""
    from stages.render.memory import FRAME_RATE_HZ, MAX_GAP_FRAMES, ScanMemory

    memory = ScanMemory(geom, window_s)
    for i in range(len(frames)):
        if i and frames[i] - frames[i - 1] > MAX_GAP_FRAMES:
            memory.reset()
        lidar[i] = memory.update(lidar[i], world_from_ego[i], float(frames[i]) / FRAME_RATE_HZ)


def _render_ranges(
    plan: FramePlan,
    todo: list[tuple[int, int]],
    parts: FrameParts,
    init: tuple,
    workers: int,
    progress: Callable[[int, int], None] | None,
    done: int,
    n: int,
) -> None:
    """Render the frame ranges ``todo`` of ``plan`` and store each as a finished part."""
    batches = [(a, b, i) for a, b in todo for i in range(a, b, BATCH)]
    tasks = (
        (plan.frames[i : min(i + BATCH, b)], plan.world_from_velo[i : min(i + BATCH, b)],
         plan.world_from_ego[i : min(i + BATCH, b)])
        for a, b, i in batches
    )  # fmt: skip
    if workers <= 1:
        _init_worker(*init)
        results: Iterator[list[tuple[np.ndarray, np.ndarray, int, float]]] = map(_render_batch, tasks)
        pool = None
    else:
        pool = single_threaded_pool(workers, _init_worker, init)
        results = pool.imap(_render_batch, tasks)
    try:
        current: list[tuple[np.ndarray, np.ndarray, int, float]] = []
        for (a, b, _), batch in zip(batches, results, strict=True):
            current += batch
            done += len(batch)
            if len(current) == b - a:
                lid, g, npts, frac = zip(*current, strict=True)
                parts.write(a, b, {"lidar": np.stack(lid), "gt": np.stack(g), "scan_points": np.array(npts),
                                   "labelled_fraction": np.array(frac)})  # fmt: skip
                current = []
            if progress is not None:
                progress(done, n)
    finally:
        if pool is not None:
            pool.terminate()
            pool.join()


def frames_statistics(
    frames_file: Path, *, split: str | None = None, every: int = 1, progress: Callable[[int, int], None] | None = None
) -> tuple[dict[str, dict[str, float]], int]:
    """Class fractions of the GT and scan layers of a frames file.

    Parameters
    ----------
    frames_file : Path
        An ``occplan.frames`` file.
    split : str, optional
        Only frames of this split ("all" or None: every frame).
    every : int
        Use every ``every``-th frame (neighbouring frames are near copies).

    Returns
    -------
    fractions : dict
        ``{"gt": {group: fraction}, "lidar": {...}}``.
    frames : int
        Frames counted.
    """
    from stages.core.errors import InputError
    from stages.core.splits import split_rows
    from stages.io.frames import open_frames

    with open_frames(frames_file) as f:
        rows = split_rows(f["split"][...], split)[:: max(every, 1)]
        if len(rows) == 0:
            raise InputError(frames_file, f"has no {split} frames")
        sums = {"gt": np.zeros(256), "lidar": np.zeros(256)}
        for a in range(0, len(rows), 256):
            chunk = rows[a : a + 256]
            for layer in sums:  # every frame has as many pixels: pooled shares = mean of frame shares
                sums[layer] += np.bincount(f[layer][chunk].reshape(-1), minlength=256)
            if progress is not None:
                progress(min(a + 256, len(rows)), len(rows))
    return {layer: group_shares(counts) for layer, counts in sums.items()}, len(rows)


def semantickitti_point_counts(
    root: str | Path, seq: int, *, every: int = 1, progress: Callable[[int, int], None] | None = None
) -> tuple[np.ndarray, int]:
    """Points per raw label id ((65536,) int64) over every ``every``-th scan of a SemanticKITTI
    sequence (each label file checked against its scan), and the scans counted."""
    from stages.io import semantickitti as S

    sequence = SemanticKittiSequence(root, seq)
    frames = sequence.frames[::every]
    counts = np.zeros(1 << 16, np.int64)
    for k, frame in enumerate(frames):
        n = S.read_velodyne_bin(sequence.paths.scan(int(frame))).shape[0]
        semantic, _ = S.read_labels(sequence.paths.label(int(frame)), n_points=n)
        counts += np.bincount(semantic, minlength=1 << 16)
        if progress is not None:
            progress(k + 1, len(frames))
    return counts, len(frames)
