"""File-level planning stages: a frames or maps file -> ``occplan.skeleton`` and ``occplan.plans``.

A *layer* is which map a result belongs to: ``lidar`` (OL) and ``gt`` (GT) in an
``occplan.frames`` file, ``pred`` (IM) in an ``occplan.maps`` file. Goals, splits and turn
ids always come from the frames file (a maps file links to its own).
"""

from __future__ import annotations

import atexit
import json
import multiprocessing.pool
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from stages.core.calibration import RiskCalibration, refuse_foreign_calibration
from stages.core.codes import STATUSES
from stages.core.errors import InputError
from stages.core.geometry import BevGeometry
from stages.core.splits import split_rows
from stages.io import artifacts as A
from stages.io.frames import FRAME_META, open_frames
from stages.io.maps import linked_frames_file, maps_row, open_maps
from stages.io.plans import (
    FrameStack,
    Provenance,
    SkeletonLayer,
    create_layered,
    open_skeleton,
    provenance_of,
    recorded_inputs,
    write_plan_layer,
)
from stages.planning.arms import Arms
from stages.planning.frame import FrameSkeleton, skeletonize_frame, start_pose
from stages.planning.hybrid_astar import PlannerConfig, profile_config
from stages.planning.modes import Frame, mode_spec
from stages.planning.planner import FramePlanner
from stages.planning.risk import RiskConfig
from stages.planning.skeleton import SkeletonGraph


@dataclass
class LayerSource:
    """The layers of a frames or maps file and the frame metadata that goes with them."""

    path: Path
    schema: str
    layers: dict[str, FrameStack]
    frame: np.ndarray
    meta: dict[str, np.ndarray]  # FRAME_META of every row
    geom: BevGeometry
    frames_sha256: str  # content hash of the frames file the rows come from
    model: str  # "" for a frames file
    fps: float  # the model's measured inference FPS (NaN for a frames file)
    scans: FrameStack  # the frames file's lidar stack: what each row's scan saw
    gts: FrameStack  # the frames file's GT stack
    scan_rows: np.ndarray  # (N,) int64: the row of ``scans`` and ``gts`` of each row of the layers
    road_prob: FrameStack | None = None  # a maps file's road probability, when it has one

    def scan(self, row: int) -> np.ndarray:
        """(H, W) uint8: the scan of row ``row`` of the layers."""
        return self.scans[int(self.scan_rows[row])]

    def gt(self, row: int) -> np.ndarray:
        """(H, W) uint8: the GT map of row ``row`` of the layers."""
        return self.gts[int(self.scan_rows[row])]

    @property
    def goal_px(self) -> np.ndarray:
        return self.meta["goal_px"]

    @property
    def split(self) -> np.ndarray:
        return self.meta["split"]


def default_out(map_file: str | Path, suffix: str) -> Path:
    p = Path(map_file)
    stem = p.name[: -len(".h5")] if p.name.endswith(".h5") else p.name
    return p.with_name(f"{stem}.{suffix}.h5")


@contextmanager
def open_layers(map_file: str | Path) -> Iterator[LayerSource]:
    """Open an ``occplan.frames`` or ``occplan.maps`` file (schema detected) with its frame metadata."""
    path = Path(map_file)
    with ExitStack() as stack:
        schema = A.artifact_schema(path)  # verified: a damaged file fails here, in one line
        if schema == "occplan.maps":
            maps = stack.enter_context(open_maps(path))
            frames = stack.enter_context(open_frames(linked_frames_file(maps)))
            ids = frames["frame"][...]
            want = maps["frame"][...]
            index = {int(v): i for i, v in enumerate(ids)}
            missing = [int(v) for v in want if int(v) not in index]
            if missing:
                raise InputError(path, f"holds frames its frames file lacks (e.g. {missing[0]})")
            rows = np.array([index[int(v)] for v in want], dtype=np.int64)
            layers = {"pred": maps["pred"]}
            geom = A.geometry_of(maps)
            if geom != A.geometry_of(frames):
                raise InputError(path, "has another BEV geometry than its frames file")
            meta = {k: frames[k][...][rows] for k in FRAME_META}
            frame = want
            recorded = recorded_inputs(maps)
            frames_sha = recorded[0]["sha256"] if recorded else A.sha256_file(linked_frames_file(maps))
            model, fps = maps_row(maps)
            scans, scan_rows = frames["lidar"], rows
            road_prob = maps["road_prob"] if "road_prob" in maps else None
        else:
            frames = stack.enter_context(open_frames(path))  # a wrong schema fails here, naming the file
            layers = {"lidar": frames["lidar"], "gt": frames["gt"]}
            geom = A.geometry_of(frames)
            meta = {k: frames[k][...] for k in FRAME_META}
            frame = frames["frame"][...]
            schema = "occplan.frames"
            frames_sha, model, fps = A.sha256_file(path), "", float("nan")
            scans, scan_rows, road_prob = frames["lidar"], np.arange(len(frame), dtype=np.int64), None
        yield LayerSource(path, schema, layers, frame, meta, geom, frames_sha, model, fps, scans, frames["gt"],
                          scan_rows, road_prob)  # fmt: skip


def select_rows(src: LayerSource, split: str | None) -> np.ndarray:
    return split_rows(src.split, split)


def check_layers(src: LayerSource, layers: list[str] | None) -> list[str]:
    chosen = list(src.layers) if not layers else layers
    for layer in chosen:
        if layer not in src.layers:
            raise InputError(src.path, f"has no layer {layer!r} (it has {', '.join(src.layers)})")
    return chosen


def _provenance(src: LayerSource, layers: list[str], row: str | None = None) -> Provenance:
    return Provenance(layers, str(src.path), src.schema, src.frames_sha256, row or src.model, src.fps)


def skeletonize_file(
    map_file: str | Path,
    out: str | Path,
    *,
    layers: list[str] | None = None,
    split: str | None = None,
    rule: str = "fixed",
    force: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, float]:
    """Write the drivable masks, skeletons and waypoint graphs of every chosen layer and frame
    (the argmax maps under mask rule ``rule``, :data:`~stages.planning.skeleton.MASK_RULES`).

    Returns the mean number of road arms per frame, per layer.
    """
    with open_layers(map_file) as src:
        chosen = check_layers(src, layers)
        rows = select_rows(src, split)
        n, size = len(rows), src.geom.size_px
        params = {"layers": chosen, "split": split, "rule": rule}
        summary: dict[str, float] = {}
        with create_layered(out, "occplan.skeleton", stage="skeletonize", params=params,
                            inputs=[A.input_record(src.path)], geometry=src.geom, force=force, frame=src.frame[rows],
                            meta={k: v[rows] for k, v in src.meta.items()},
                            provenance=_provenance(src, chosen)) as f:  # fmt: skip
            done, total = 0, n * len(chosen)
            for layer in chosen:
                group = SkeletonLayer(f, layer, n, size)
                for k, r in enumerate(rows):
                    fs = skeletonize_frame(src.layers[layer][int(r)], layer, src.geom, scan=src.scan(int(r)), rule=rule)
                    g = fs.graph
                    group.add(
                        k, fs.drivable, g.skeleton, g.waypoints, g.kinds, g.edges, g.branch_count, fs.arms.as_rows()
                    )
                    done += 1
                    if progress is not None:
                        progress(done, total)
                group.close()
                summary[layer] = float(np.mean([len(a) for a in group.arms])) if n else 0.0
    return summary


def skeleton_mask_rule(path: str | Path) -> str:
    """The mask rule an ``occplan.skeleton`` file was made with (``legacy`` before it was recorded)."""
    with open_skeleton(path) as f:
        return str(json.loads(str(f.attrs.get("params", "{}"))).get("rule", "legacy"))


def _same_frames(path: Path, f: Any, ids: np.ndarray, src: LayerSource) -> None:
    """A skeleton's frames are frames of ``src`` with the same metadata (its hash alone does not
    see a skeleton whose frame ids were shifted and the file sealed again)."""
    row_of = {int(v): i for i, v in enumerate(src.frame)}
    stray = [int(v) for v in ids if int(v) not in row_of]
    if stray:
        raise InputError(path, f"holds frame {stray[0]}, which {src.path.name} does not have; run `occplan "
                         "skeletonize` on it again")  # fmt: skip
    rows = np.array([row_of[int(v)] for v in ids], np.int64)
    for key in ("goal_px", "turn_id", "route_s_m"):
        if not np.array_equal(f[key][...], src.meta[key][rows], equal_nan=True):
            raise InputError(path, f"disagrees with {src.path.name} on the {key} of its frames (not the frames it "
                             "was made from); run `occplan skeletonize` on it again")  # fmt: skip


class _SkeletonCache:
    """Frames of an ``occplan.skeleton`` file that matches the map file, by frame id."""

    def __init__(self, path: Path, src: LayerSource, rule: str) -> None:
        self.f = open_skeleton(path)
        inputs = recorded_inputs(self.f)
        want = A.sha256_file(src.path)
        if not inputs or inputs[0].get("sha256") != want:
            self.f.close()
            raise InputError(path, f"was made from another version of {src.path.name}; run `occplan skeletonize` again")
        made = json.loads(str(self.f.attrs.get("params", "{}"))).get("rule", "legacy")
        if made != rule:
            self.f.close()
            raise InputError(path, f"was made with mask rule {made!r}, not {rule!r}; run `occplan skeletonize "
                             f"--mask {rule}` again")  # fmt: skip
        ids = self.f["frame"][...]
        self.rows = {int(v): i for i, v in enumerate(ids)}
        try:
            _same_frames(path, self.f, ids, src)
        except InputError:
            self.f.close()
            raise
        self.layers = set(provenance_of(self.f, path).layers)
        if int(self.f.attrs.get("size_px", -1)) != src.geom.size_px:
            self.f.close()
            raise InputError(path, f"has {self.f.attrs.get('size_px')} px maps, {src.path.name} has {src.geom.size_px}")
        self._ragged: dict[tuple[str, str], list[np.ndarray]] = {}

    def get(self, layer: str, frame: int) -> FrameSkeleton | None:
        if layer not in self.layers or frame not in self.rows:
            return None
        i = self.rows[frame]
        g = self.f[layer]
        for name in ("waypoints", "kinds", "edges", "arms"):
            if (layer, name) not in self._ragged:
                self._ragged[(layer, name)] = A.read_ragged(g, name)
        graph = SkeletonGraph(
            g["skeleton"][i].astype(bool), self._ragged[(layer, "waypoints")][i], self._ragged[(layer, "kinds")][i],
            self._ragged[(layer, "edges")][i], int(g["branch_count"][i]),
        )  # fmt: skip
        return FrameSkeleton(g["drivable"][i].astype(bool), graph, Arms.from_rows(self._ragged[(layer, "arms")][i]))

    def close(self) -> None:
        self.f.close()


@dataclass
class PlanSummary:
    frames: int
    layers: dict[str, dict[str, int]]  # layer -> status -> count
    median_ms: dict[str, float]
    used_skeleton_file: bool


def plan_file(
    map_file: str | Path,
    out: str | Path,
    *,
    layers: list[str] | None = None,
    skeleton_file: str | Path | None = None,
    profile: str = "default",
    planner: PlannerConfig | None = None,
    split: str | None = None,
    mode: str = "argmax",
    rule: str = "fixed",
    risk: RiskConfig | None = None,
    calibration: RiskCalibration | None = None,
    row: str | None = None,
    force: bool = False,
    workers: int = 1,
    progress: Callable[[int, int], None] | None = None,
) -> PlanSummary:
    """Plan every chosen frame and layer; a failed plan is a recorded status, never an error.

    The planner is configured once here: ``planner`` when given (its ``profile`` name is
    recorded as given), else the named ``profile`` at the file's resolution. ``mode``, ``rule``,
    ``risk`` and ``calibration`` are :class:`FramePlanner`'s; ``row`` renames a maps file's row
    in the tables (default: its own, with ", risk-aware" in the risk mode). ``workers`` > 1 plans frames in
    that many processes (results do not depend on it; frames come back in order); a skeleton
    file is read in this process.
    """
    with open_layers(map_file) as src:
        chosen = check_layers(src, layers)
        spec = mode_spec(mode)
        if spec.reads_road_prob and "pred" in chosen and src.road_prob is None:
            raise InputError(src.path, f"has no road_prob, which --mode {mode} plans on; run `occplan inpaint` again")
        rows = select_rows(src, split)
        if row is None and spec.row_suffix and src.model:
            row = src.model + spec.row_suffix  # not the argmax row's name: both are scored side by side
        cfg = planner if planner is not None else profile_config(profile, src.geom.m_per_px)
        fp = FramePlanner(src.geom, cfg, mode, rule, risk or RiskConfig(), calibration)
        if spec.takes_calibration and "pred" in chosen:
            refuse_foreign_calibration(calibration, src.model, src.path)
        if skeleton_file is not None and spec.traces_own_skeleton:
            raise InputError(Path(skeleton_file), f"is an argmax skeleton; the {mode} mode traces its own")
        cache = _SkeletonCache(Path(skeleton_file), src, rule) if skeleton_file is not None else None
        n = len(rows)
        risky = spec.takes_calibration
        params = {"layers": chosen, "split": split, "profile": profile, "planner": asdict(cfg), "mode": mode,
                  "rule": rule, "risk": asdict(fp.risk) if risky else None,
                  "calibration": calibration.to_json() if calibration is not None and risky else None}  # fmt: skip
        inputs = [A.input_record(src.path)] + ([A.input_record(skeleton_file)] if skeleton_file else [])
        counts: dict[str, dict[str, int]] = {}
        med: dict[str, float] = {}
        try:
            attrs = {"profile": profile, "planner": json.dumps(asdict(cfg), default=list),
                     "status_names": json.dumps(list(STATUSES)), "mode": mode, "mask_rule": rule,
                     "start": np.asarray(start_pose(src.geom), dtype=np.float64)}  # fmt: skip
            with create_layered(out, "occplan.plans", stage="plan", params=params, inputs=inputs, geometry=src.geom,
                                force=force, frame=src.frame[rows], meta={k: v[rows] for k, v in src.meta.items()},
                                provenance=_provenance(src, chosen, row), extra_attrs=attrs) as f:  # fmt: skip
                done, total = 0, n * len(chosen)
                for layer in chosen:
                    paths, local = [], np.full((n, 2), np.nan, np.float32)
                    status = np.zeros(n, np.uint8)
                    cost = np.full(n, np.inf, np.float32)
                    exps = np.zeros(n, np.int32)
                    ms = np.zeros(n, np.float32)
                    branch = np.zeros(n, np.int32)
                    arms: list[np.ndarray] = []
                    results = _plan_layer(src, layer, rows, fp, cache, workers)
                    for k, (goal, res, n_branches, arm_rows) in enumerate(results):
                        paths.append(res.path.astype(np.float32))
                        if goal is not None:
                            local[k] = goal
                        status[k] = STATUSES.index(res.status)
                        cost[k], exps[k], ms[k] = res.cost, res.expansions, res.ms
                        branch[k] = n_branches
                        arms.append(arm_rows)
                        done += 1
                        if progress is not None:
                            progress(done, total)
                    write_plan_layer(
                        f, layer, paths=paths, status=status, cost_m=cost, expansions=exps, ms=ms, local_goal=local,
                        branch_count=branch, arms=arms,
                    )  # fmt: skip
                    counts[layer] = {STATUSES[s]: int((status == s).sum()) for s in np.unique(status)}
                    med[layer] = float(np.median(ms)) if n else 0.0
        finally:
            if cache is not None:
                cache.close()
    return PlanSummary(n, counts, med, cache is not None)


PlanTask = tuple[np.ndarray, str, np.ndarray, np.ndarray, "np.ndarray | None", FramePlanner]


def _plan_one(task: PlanTask) -> tuple:
    """Skeletonise and plan one frame (a worker's unit of work)."""
    class_map, layer, goal_px, scan, road_prob, fp = task
    return fp.plan_map(Frame(class_map, layer, scan, road_prob, goal_px))


_POOL: tuple[int, multiprocessing.pool.Pool] | None = None


def _worker_pool(workers: int) -> multiprocessing.pool.Pool:
    """A pool of single-threaded worker processes, kept for the life of this process (reproduce
    plans dozens of files; starting numba in fresh workers costs seconds each time)."""
    global _POOL
    if _POOL is None or _POOL[0] != workers:
        if _POOL is not None:
            _POOL[1].terminate()
        from stages.pipelines.render import single_threaded_pool

        _POOL = (workers, single_threaded_pool(workers))
        atexit.register(_POOL[1].terminate)
    return _POOL[1]


def _read_rows(stack: FrameStack, block: np.ndarray) -> np.ndarray:
    """Rows ``block`` of a stack, in that order (h5py reads need increasing indices)."""
    return stack[np.sort(block)][np.argsort(np.argsort(block))]


def _plan_layer(src: LayerSource, layer: str, rows: np.ndarray, fp: FramePlanner, cache: _SkeletonCache | None,
                workers: int) -> Iterator[tuple]:  # fmt: skip
    """``(local goal, PlanResult, branch count, arm rows)`` of every row of one layer, in order."""
    probs = src.road_prob if layer == "pred" and fp.spec.reads_road_prob else None
    if cache is not None or workers <= 1:
        for r in rows:
            r = int(r)
            scan = src.scan(r)
            prob = probs[r] if probs is not None else None
            fs = cache.get(layer, int(src.frame[r])) if cache is not None else None
            if fs is None:
                yield _plan_one((src.layers[layer][r], layer, src.goal_px[r], scan, prob, fp))
            else:
                yield fp.plan(fs, Frame(src.layers[layer][r], layer, scan, prob, src.goal_px[r]))
        return
    for a in range(0, len(rows), 64):  # read a block of maps, plan it in the workers
        block = rows[a : a + 64]
        maps = _read_rows(src.layers[layer], block)
        scans = _read_rows(src.scans, src.scan_rows[block])
        prob_rows = _read_rows(probs, block) if probs is not None else [None] * len(block)
        tasks = [(m, layer, src.goal_px[r], sc, pr, fp)
                 for m, r, sc, pr in zip(maps, block, scans, prob_rows, strict=True)]  # fmt: skip
        yield from _worker_pool(workers).imap(_plan_one, tasks, chunksize=4)
