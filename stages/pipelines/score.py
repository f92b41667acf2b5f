"""``occplan score``: plan files -> per-frame scores (``occplan.scores``), Tables 1 and 2 with
intervals, paired differences and per-turn figures.

Four steps, each a function: :func:`load_plan_file` reads one plan file; :func:`group_plan_files`
groups them by the frames file they were planned from (its content hash, recorded in every
plan file: each group needs the plan file of that frames file, layers ``lidar`` = OL and
``gt`` = GT, and may hold one plan file per model); :func:`score_groups` aligns every row's
plans with GT's frame by frame and measures safety against the GT maps of the frames file;
:func:`aggregate` turns the per-frame values into cells with bootstrap intervals. Rows of the
same model from several groups (sequences) are pooled.
"""

from __future__ import annotations

import json
import math
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stages.core.codes import STATUSES
from stages.core.errors import InputError
from stages.core.splits import split_rows
from stages.core.stats import Estimate
from stages.io import artifacts as A
from stages.io.folders import staged_folder
from stages.io.frames import FRAME_META, open_frames
from stages.io.plans import LayerPlans, read_plans
from stages.io.scores import write_scores
from stages.metrics import registry
from stages.metrics.paths import heading_change_deg
from stages.metrics.registry import STRAIGHT_MAX_TURN_DEG, RowFrames, in_table
from stages.metrics.safety import FrameSafety, SafetyJudge
from stages.metrics.score import (
    Clusters,
    frame_clusters,
    paired_differences,
    per_frame_values,
    replicate_weights,
    table_cells,
)
from stages.metrics.tables import differences_markdown, finite_or_none, write_table
from stages.planning.arms import Arms
from stages.planning.hybrid_astar import PlannerConfig
from stages.planning.modes import Frame
from stages.planning.planner import FramePlanner
from stages.planning.reference import REFERENCE_ROWS
from stages.render.events import DIFFICULTY_NAMES, EASY, HARD, NEITHER


@dataclass
class PlanFile:
    """What scoring needs from one ``occplan.plans`` file."""

    path: Path
    frames_sha: str
    source_file: Path
    layers: list[str]
    model: str
    fps: float
    frame: np.ndarray
    meta: dict[str, np.ndarray]
    m_per_px: float
    data: dict[str, LayerPlans] = field(default_factory=dict)


def load_plan_file(path: str | Path) -> PlanFile:
    """Read a plan file through the checked contract (one line naming it when it is unusable)."""
    p = read_plans(path)
    prov = p.provenance
    return PlanFile(p.path, prov.frames_sha256, Path(prov.source_file), prov.layers, prov.model, prov.fps, p.frame,
                    p.meta, p.geometry.m_per_px, dict(p.layers))  # fmt: skip


@dataclass
class Group:
    """The plan files of one frames file: its own (``ref``, with GT) and the models'."""

    ref: PlanFile
    members: list[PlanFile]


def group_plan_files(files: list[PlanFile]) -> list[Group]:
    """Group plan files by the frames file they were planned from."""
    by_sha: dict[str, list[PlanFile]] = {}
    for p in files:
        by_sha.setdefault(p.frames_sha, []).append(p)
    groups = []
    for members in by_sha.values():
        refs = [p for p in members if "gt" in p.layers]
        if not refs:
            names = ", ".join(p.path.name for p in members)
            why = f"has no GT to compare with: give the plan file of its frames file too (group: {names})"
            raise InputError(members[0].path, why)
        if len(refs) > 1:
            raise InputError(refs[1].path, f"plans the same frames as {refs[0].path.name}; give one of them")
        groups.append(Group(refs[0], members))
    return groups


def row_name(plans: PlanFile, layer: str) -> str:
    """Table row of a layer: OL, GT, or the model's display name."""
    return {"lidar": "OL", "gt": "GT"}.get(layer) or plans.model or plans.path.stem


@dataclass
class ScoredFrames:
    """Every row over the scored frames of every group, aligned frame by frame.

    ``present[row]`` marks the frames a row's plan file holds (a partial file is scored on
    those); ``subset`` is the score-time subset (easy frames whose GT path turns, or whose GT
    plan failed, are moved to NEITHER).
    """

    rows: dict[str, RowFrames]
    present: dict[str, np.ndarray]
    frame: np.ndarray
    group: np.ndarray
    turn_id: np.ndarray
    route_s_m: np.ndarray
    subset: np.ndarray
    split: str
    notes: list[str]


def _frames_of(ref: PlanFile) -> Path:
    frames = ref.source_file
    if not frames.exists():
        raise InputError(ref.path, f"was planned on {frames}, which score needs for the safety column: not found")
    if A.sha256_file(frames) != ref.frames_sha:
        raise InputError(frames, f"has changed since {ref.path.name} was planned from it; plan it again")
    return frames


def _against_gt(frames: Path, frame_ids: np.ndarray, aligned: dict[str, _Aligned]) -> None:
    """Each row's :class:`FrameSafety` against the GT maps (and scans) of the frames file,
    frame by frame (found by frame id: a plan file may hold a split only), and its arms flagged
    where GT does not know their exit; both set on the rows."""
    for row in aligned.values():
        row.safety = FrameSafety.empty(len(frame_ids))
    with open_frames(frames) as f:
        geom = A.geometry_of(f)
        index = {int(v): i for i, v in enumerate(f["frame"][...])}
        missing = [int(v) for v in frame_ids if int(v) not in index]
        if missing:
            raise InputError(frames, f"lacks frame {missing[0]}, which its plan files score")
        rows = np.array([index[int(v)] for v in frame_ids], dtype=np.int64)
        for a in range(0, len(rows), 256):
            block = rows[a : a + 256]
            order = np.argsort(block)
            gts = np.empty((len(block), *f["gt"].shape[1:]), np.uint8)
            scans = np.empty_like(gts)
            gts[order] = f["gt"][block[order]]  # h5py reads increasing indices
            scans[order] = f["lidar"][block[order]]
            for k, (gt, scan) in enumerate(zip(gts, scans, strict=True)):
                judge = SafetyJudge(gt, geom, scan)
                for row in aligned.values():
                    judge.judge(row.paths[a + k], row.safety, a + k)
                    row.arms[a + k] = row.arms[a + k].flag_unknown(gt)


@dataclass
class _Aligned:
    """One row of one group, aligned with the group's scored frames."""

    paths: list[np.ndarray]
    ok: np.ndarray
    branches: np.ndarray
    arms: list[Arms]
    present: np.ndarray
    fps: float
    safety: FrameSafety = field(default_factory=lambda: FrameSafety.empty(0))


def _score_group(g: Group, gi: int, split: str, notes: list[str]) -> tuple[dict, dict[str, _Aligned]]:
    """The frame columns of one group's scored frames and every row aligned with them."""
    ref = g.ref
    rows = split_rows(ref.meta["split"], split)
    if len(rows) == 0:
        raise InputError(ref.path, f"has no {split} frames")
    ids = ref.frame[rows]
    gt = ref.data["gt"]
    gt_paths = [np.asarray(gt.path[r], np.float64) for r in rows]
    gt_ok = gt.success[rows]
    subset = ref.meta["difficulty"][rows].copy()
    gt_turn = np.array([abs(heading_change_deg(p)) if ok else np.inf for p, ok in zip(gt_paths, gt_ok, strict=True)])
    subset[(subset == EASY) & (gt_turn >= STRAIGHT_MAX_TURN_DEG)] = NEITHER
    aligned: dict[str, _Aligned] = {}
    for p in g.members:
        index = {int(v): i for i, v in enumerate(p.frame)}
        at = np.array([index.get(int(v), -1) for v in ids])
        if not (at >= 0).any():
            raise InputError(p.path, f"shares no {split} frames with {ref.path.name}")
        if p is not ref and (at < 0).any():
            notes.append(f"{p.path.name}: {int((at >= 0).sum())} of the {len(ids)} {split} frames of {ref.path.name}")
        for layer in p.layers:
            name = row_name(p, layer)
            if name in aligned:
                raise InputError(p.path, f"gives the row {name!r} a second time for the frames of {ref.path.name}")
            d = p.data[layer]
            aligned[name] = _Aligned(
                [np.asarray(d.path[i], np.float64) if i >= 0 else np.zeros((0, 3)) for i in at],
                np.array([bool(d.success[i]) if i >= 0 else False for i in at]),
                np.array([int(d.branch_count[i]) if i >= 0 else 0 for i in at]),
                [Arms.from_rows(d.arms[i]) if i >= 0 else Arms.none() for i in at],
                at >= 0, p.fps if p.model else math.nan,
            )  # fmt: skip
    _against_gt(_frames_of(ref), ids, aligned)
    frame_cols = {
        "frame": ids, "group": np.full(len(ids), gi), "turn_id": ref.meta["turn_id"][rows],
        "route_s_m": ref.meta["route_s_m"][rows], "subset": subset, "goal_turn_deg": ref.meta["goal_turn_deg"][rows],
        "gt_paths": gt_paths, "gt_ok": gt_ok, "gt_branches": gt.branch_count[rows],
        "gt_arms": [Arms.from_rows(gt.arms[r]) for r in rows], "m_per_px": np.full(len(ids), ref.m_per_px),
    }  # fmt: skip
    return frame_cols, aligned


def _absent(n: int) -> _Aligned:
    return _Aligned([np.zeros((0, 3))] * n, np.zeros(n, bool), np.zeros(n, int), [Arms.none()] * n,
                    np.zeros(n, bool), math.nan, FrameSafety.empty(n))  # fmt: skip


def score_groups(groups: list[Group], split: str) -> ScoredFrames:
    """Align every row with GT over the ``split`` frames of every group (rows: OL, models in the
    order given, GT last). A row missing from a group is absent on that group's frames."""
    notes: list[str] = []
    per_group = [_score_group(g, gi, split, notes) for gi, g in enumerate(groups)]
    cols = {k: [c[k] for c, _ in per_group] for k in per_group[0][0]}
    gt_paths: list[np.ndarray] = sum(cols.pop("gt_paths"), [])
    gt_arms: list[Arms] = sum(cols.pop("gt_arms"), [])
    frame_cols = {k: np.concatenate(v) for k, v in cols.items()}
    names: list[str] = []
    for _, aligned in per_group:
        names += [k for k in aligned if k not in names]
    order = (["OL"] if "OL" in names else []) + [k for k in names if k not in ("OL", "GT")] + ["GT"]
    rows, present = {}, {}
    for name in order:
        parts = [aligned.get(name) or _absent(len(c["frame"])) for c, aligned in per_group]
        missing = sum(name not in a for _, a in per_group)
        if missing:
            notes.append(f"{name}: absent from {missing} of the {len(groups)} frames files' frames")
        fps = [a.fps for a in parts if math.isfinite(a.fps)]
        rows[name] = RowFrames(
            sum((a.paths for a in parts), []), gt_paths, np.concatenate([a.ok for a in parts]), frame_cols["gt_ok"],
            np.concatenate([a.branches for a in parts]), frame_cols["gt_branches"], sum((a.arms for a in parts), []),
            gt_arms, FrameSafety.concatenate([a.safety for a in parts]), frame_cols["subset"],
            frame_cols["goal_turn_deg"], float(np.mean(fps)) if fps else math.nan, float(frame_cols["m_per_px"][0]),
        )  # fmt: skip
        present[name] = np.concatenate([a.present for a in parts])
    return ScoredFrames(rows, present, frame_cols["frame"], frame_cols["group"], frame_cols["turn_id"],
                        frame_cols["route_s_m"], frame_cols["subset"], split, notes)  # fmt: skip


@dataclass
class Scores:
    """Tables 1 and 2 with intervals, and the paired differences to the reference row."""

    table1: dict[str, dict[str, Estimate]]
    table2: dict[str, dict[str, dict[str, Estimate]]]  # part ("hard", "easy") -> row -> key -> Estimate
    differences: dict[str, dict[str, Estimate]]
    reference: str | None
    counts: dict[str, int]
    values: dict[str, dict[str, np.ndarray]]
    clusters: Clusters


def aggregate(scored: ScoredFrames, reference: str | None = None) -> Scores:
    """Cells of both tables, paired differences to ``reference`` (default: "Ours" when scored,
    else the first model row), and the frame and event counts."""
    values = per_frame_values(scored.rows)
    for name, have in scored.present.items():
        for key in values[name]:
            values[name][key] = np.where(have, values[name][key], np.nan)
    clusters = frame_clusters(scored.group, scored.turn_id, scored.subset, scored.route_s_m)
    weights = replicate_weights(clusters)
    t1 = table_cells(values, in_table("table1"), scored.subset, "all", clusters, weights)
    t2 = {part: table_cells(values, in_table("table2"), scored.subset, part, clusters, weights)
          for part in ("hard", "easy")}  # fmt: skip
    models = [r for r in scored.rows if r not in ("OL", "GT")]
    if reference is None:
        reference = "Ours" if "Ours" in models else (models[0] if models else None)
    elif reference not in scored.rows:
        raise InputError(None, f"--reference {reference!r} is not a scored row ({', '.join(scored.rows)})")
    comparable = {k: {m.key: c[m.key] for m in in_table("table1") if m.aggregate != "constant"} for k, c in t1.items()}
    diffs = paired_differences(comparable, reference) if reference else {}
    ahead = registry.BY_KEY["ahead_frames"]
    counts = {f"{DIFFICULTY_NAMES[s]}_frames": int(np.sum(scored.subset == s)) for s in (HARD, EASY, NEITHER)}
    counts["frames"] = len(scored.frame)
    counts["turn_events"] = int(t2["hard"]["GT"][ahead.key].n or 0)
    counts["easy_events"] = int(t2["easy"]["GT"][ahead.key].n or 0)
    counts["clusters"] = clusters.n
    return Scores(t1, t2, diffs, reference, counts, values, clusters)


@dataclass
class ScoreSummary:
    scores: Scores
    markdown1: str
    notes: list[str]
    out_dir: Path
    figures: list[Path]


def output_names(out_dir: Path, name: str | None) -> dict[str, Path]:
    """Where ``score`` writes: ``table1``, ``table2``, ``differences``, ``score.h5`` and
    ``figures/`` in ``out_dir``, each prefixed ``NAME.`` when a name is given (plus ``NAME.md``)."""
    pre = f"{name}." if name else ""
    out = {k: out_dir / f"{pre}{k}" for k in ("table1", "table2", "differences", "figures")}
    out["score"] = out_dir / f"{pre}score.h5"
    if name:
        out["report"] = out_dir / f"{name}.md"
    return out


def score_plans(
    plan_files: list[Path], out_dir: Path, *, split: str = "test", force: bool = False, figures_on: bool = True,
    name: str | None = None, reference: str | None = None, staged: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> ScoreSummary:  # fmt: skip
    """Score every layer of the plan files against the GT layer of the same frames; write the
    tables, differences, ``score.h5`` and figures (:func:`output_names`) into ``out_dir``.
    ``progress(done, total)`` counts the work: each file read, the scoring, the bootstrap, the
    writing.

    With ``staged`` the folder is one artifact (:func:`stages.io.folders.staged_folder`): built
    beside ``out_dir`` and moved into place when every file is written; without it (a caller
    that stages a larger folder itself) the files are written into ``out_dir`` directly.
    """
    total = len(plan_files) + 3
    tick = progress or (lambda _done, _total: None)
    loaded = []
    for i, path in enumerate(plan_files):
        loaded.append(load_plan_file(path))
        tick(i + 1, total)
    scored = score_groups(group_plan_files(loaded), split)
    tick(total - 2, total)
    scores = aggregate(scored, reference)
    tick(total - 1, total)
    out_dir = Path(out_dir)
    if not staged:
        written = _write_outputs(out_dir, scored, scores, loaded, split, force, figures_on, name)
        tick(total, total)
        return written
    with staged_folder(out_dir) as staging:
        s = _write_outputs(staging, scored, scores, loaded, split, force, figures_on, name)
    tick(total, total)
    return ScoreSummary(s.scores, s.markdown1, s.notes, out_dir, [out_dir / f.relative_to(staging) for f in s.figures])


def _write_outputs(
    out_dir: Path, scored: ScoredFrames, scores: Scores, loaded: list[PlanFile], split: str, force: bool,
    figures_on: bool, name: str | None,
) -> ScoreSummary:  # fmt: skip
    where = output_names(out_dir, name)
    _write_scores(where["score"], scored, scores, loaded, force)
    c = scores.counts
    frames_line = (
        f"{c['frames']} {split} frames ({c['hard_frames']} hard, {c['easy_frames']} easy, {c['neither_frames']} "
        f"neither), {c['turn_events']} turn events, {c['easy_events']} easy events"
    )
    cap1 = f"Table 1: task planning evaluation, {frames_line}; ± = half the 95 % cluster-bootstrap interval."
    cap2 = "Table 2: hard (turn windows) / easy (straight road) subsets; ± = half the 95 % interval."
    extra = {"counts": c, "split": split, "reference": scores.reference}
    md1 = write_table(out_dir, where["table1"].name, {"all": scores.table1}, in_table("table1"), cap1, extra)
    md2 = write_table(out_dir, where["table2"].name, scores.table2, in_table("table2"), cap2, extra)
    md_diff = _write_differences(where["differences"], scores)
    if "report" in where:
        where["report"].write_text(f"# {name}\n\n{cap1}\n\n{md1}\n{cap2}\n\n{md2}\n{md_diff}")
    figures = _turn_figures(scored, scores.values, where["figures"]) if figures_on else []
    return ScoreSummary(scores, md1, scored.notes, out_dir, figures)


def _write_differences(stem: Path, scores: Scores) -> str:
    if not scores.reference:
        return ""
    keys = [m.key for m in in_table("table1") if m.aggregate != "constant"]
    md = (f"Paired differences to {scores.reference} (Table 1 metrics): row - {scores.reference}, 95 % interval "
          f"from the same bootstrap draws; * = the interval excludes 0.\n\n"
          + differences_markdown(scores.differences, scores.reference, keys))  # fmt: skip
    stem.with_name(stem.name + ".md").write_text(md)
    doc = {"reference": scores.reference,
           "rows": {r: {k: {"value": d.value, "low": d.low, "high": d.high, "outside_interval": d.outside_interval}
                        for k, d in row.items()} for r, row in scores.differences.items()}}  # fmt: skip
    stem.with_name(stem.name + ".json").write_text(json.dumps(finite_or_none(doc), indent=1))
    return md


def _turn_figures(scored: ScoredFrames, values: dict[str, dict[str, np.ndarray]], fig_dir: Path) -> list[Path]:
    """One PNG per turn event: each per-frame metric of Table 2 over the event's frames, one
    line per row (GT left out: it is the reference)."""
    from stages.viz import grid, line_plot, write_png

    plotted = [m for m in in_table("table2") if m.aggregate == "mean" and m.best is not None][:4]
    shutil.rmtree(fig_dir, ignore_errors=True)  # a previous run's turns, which this run may not have
    fig_dir.mkdir(parents=True, exist_ok=True)
    out = []
    hard = scored.subset == HARD
    for g, t in sorted({(int(a), int(b)) for a, b in zip(scored.group[hard], scored.turn_id[hard], strict=True)}):
        sel = hard & (scored.group == g) & (scored.turn_id == t)
        panels = []
        for m in plotted:
            series = {r: (scored.frame[sel].astype(float), v[m.key][sel]) for r, v in values.items() if r != "GT"}
            panels.append(line_plot(series, f"{m.name}, turn {t}", "frame", m.unit))
        path = fig_dir / f"turn_g{g}_{t:03d}.png"
        write_png(str(path), grid(panels, 2))
        out.append(path)
    return out


def _write_scores(path: Path, scored: ScoredFrames, scores: Scores, loaded: list[PlanFile], force: bool) -> None:
    doc1 = {r: {k: c.as_json() for k, c in row.items()} for r, row in scores.table1.items()}
    doc2 = {part: {r: {k: c.as_json() for k, c in row.items()} for r, row in t.items()}
            for part, t in scores.table2.items()}  # fmt: skip
    json_attrs = {"rows": json.dumps(list(scored.rows)), "table1": json.dumps(finite_or_none(doc1)),
                  "table2": json.dumps(finite_or_none(doc2)), "counts": json.dumps(scores.counts)}  # fmt: skip
    columns = {"frame": scored.frame, "group": scored.group, "turn_id": scored.turn_id, "subset": scored.subset,
               "cluster": scores.clusters.code}  # fmt: skip
    rows = {name: {"ok": scored.rows[name].ok.astype(np.uint8), "present": scored.present[name].astype(np.uint8),
                   **vals} for name, vals in scores.values.items()}  # fmt: skip
    write_scores(path, params={"split": scored.split, "reference": scores.reference},
                 inputs=[A.input_record(p.path) for p in loaded], force=force, json_attrs=json_attrs, columns=columns,
                 rows=rows)  # fmt: skip


def reference_plan_files(frames_file: Path, split: str | None, cfg: PlannerConfig | None = None) -> list[PlanFile]:
    """One in-memory plan file per :data:`REFERENCE_ROWS` row over the ``split`` frames of a
    frames file, as ``occplan plan`` would write it (layer ``pred``, the row's name as model):
    score them with the frames file's own plan file (this module)."""
    frames_file = Path(frames_file)
    with open_frames(frames_file) as f:
        geom = A.geometry_of(f)
        rows = split_rows(f["split"][...], split)
        scans = f["lidar"][...][rows]
        meta = {k: f[k][...][rows] for k in FRAME_META}
        frame = f["frame"][...][rows]
    cfg = cfg or PlannerConfig()
    sha = A.sha256_file(frames_file)
    out = []
    for name, mode in REFERENCE_ROWS.items():
        planner = FramePlanner(geom, cfg, mode)
        paths, status, arms = [], [], []
        for scan, goal in zip(scans, meta["goal_px"], strict=True):
            _, res, _, arm_rows = planner.plan_map(Frame(scan, "pred", scan, None, goal))
            paths.append(np.asarray(res.path, np.float32).reshape(-1, 3))
            status.append(STATUSES.index(res.status))
            arms.append(arm_rows)
        st_arr = np.array(status, np.uint8)
        n = len(paths)
        plans = LayerPlans(paths, st_arr, st_arr == 0, np.full((n, 2), math.nan, np.float32), np.zeros(n, np.int64),
                           arms)  # fmt: skip
        out.append(PlanFile(Path(f"{name}.plan.h5"), sha, frames_file, ["pred"], name, math.nan, frame, meta,
                            geom.m_per_px, {"pred": plans}))  # fmt: skip
    return out
