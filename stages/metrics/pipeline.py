"""``occplan score``: plan files -> per-frame scores (``occplan.scores``) and Tables 1 and 2.

Plan files are grouped by the frames file they were planned from (its content hash, recorded
in every plan file): each group needs the plan file of that frames file (layers ``lidar`` =
OL and ``gt`` = GT) and may hold one plan file per model (layer ``pred``). Rows of the same
model from several groups (sequences) are pooled.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stages.errors import InputError
from stages.io import artifacts as A
from stages.metrics.paths import frechet_many, heading_change_deg, resample_xy
from stages.metrics.score import aggregate, frames_ahead, score_frame
from stages.metrics.tables import finite_or_none, write_table
from stages.render.split import SPLIT_NAMES

SPLIT_IDS = {name: k for k, name in SPLIT_NAMES.items()}
TABLE1_COLS = [
    "frechet_px",
    "aad_deg",
    "branch_pct",
    "branch_capped_pct",
    "ahead_frames",
    "length_pct",
    "failure_pct",
    "fps",
]
TABLE2_COLS = ["frechet_px", "aad_deg", "branch_pct", "ahead_frames", "length_pct"]


@dataclass
class _Plans:
    path: Path
    frames_sha: str
    layers: list[str]
    model: str
    fps: float
    frame: np.ndarray
    split: np.ndarray
    turn_id: np.ndarray
    difficulty: np.ndarray
    start: np.ndarray
    data: dict[str, dict[str, object]] = field(default_factory=dict)


def _load(path: Path) -> _Plans:
    with A.open_artifact(path, "occplan.plans", datasets={"frame": (np.int32, 1), "split": (np.uint8, 1)}) as f:
        try:
            layers = json.loads(f.attrs["layers"])
        except ValueError:
            raise InputError(path, "is damaged: its layers attribute is not valid JSON") from None
        if not isinstance(layers, list) or not all(isinstance(x, str) for x in layers):
            raise InputError(path, "is damaged: its layers attribute is not a list of layer names")
        p = _Plans(
            path, str(f.attrs.get("frames_sha256", "")), layers, str(f.attrs.get("model", "")),
            float(f.attrs.get("fps", math.nan)), f["frame"][...], f["split"][...], f["turn_id"][...],
            f["difficulty"][...], np.asarray(f.attrs["start"], dtype=np.float64),
        )  # fmt: skip
        if not p.frames_sha:
            raise InputError(path, "does not record which frames file it was planned from; plan it again")
        for layer in layers:
            g = f[layer]
            p.data[layer] = {
                "path": A.read_ragged(g, "path"),
                "success": g["success"][...].astype(bool),
                "branch_count": g["branch_count"][...],
            }
    return p


@dataclass
class ScoreSummary:
    table1: dict[str, dict[str, float]]
    table2: dict[str, dict[str, float]]
    markdown1: str
    notes: list[str]
    out_dir: Path
    figures: list[Path]


def _row_name(plans: _Plans, layer: str) -> str:
    if layer == "lidar":
        return "OL"
    if layer == "gt":
        return "GT"
    return plans.model or plans.path.stem


def score_plans(
    plan_files: list[Path], out_dir: Path, *, split: str = "test", force: bool = False, figures_on: bool = True
) -> ScoreSummary:
    """Score every layer of the plan files against the GT layer of the same frames."""
    if split != "all" and split not in SPLIT_IDS:
        raise ValueError(f"unknown split {split!r}")
    loaded = [_load(Path(p)) for p in plan_files]
    groups: dict[str, list[_Plans]] = {}
    for p in loaded:
        groups.setdefault(p.frames_sha, []).append(p)
    notes: list[str] = []
    rows_order: list[str] = ["OL"]
    per_row: dict[str, dict[str, list[np.ndarray]]] = {}
    fps: dict[str, float] = {}
    for sha, members in groups.items():
        refs = [p for p in members if "gt" in p.layers]
        if not refs:
            names = ", ".join(p.path.name for p in members)
            raise InputError(
                members[0].path,
                f"has no GT to compare with: give the plan file of its frames file too (group: {names})",
            )
        if len(refs) > 1:
            raise InputError(refs[1].path, f"plans the same frames as {refs[0].path.name}; give one of them")
        ref = refs[0]
        gt_1px: dict[int, np.ndarray] = {}
        keep = np.ones(len(ref.frame), bool) if split == "all" else ref.split == SPLIT_IDS[split]
        index = {int(v): i for i, v in enumerate(ref.frame)}
        for p in members:
            shared = np.array([int(v) in index and keep[index[int(v)]] for v in p.frame])
            if not shared.any():
                raise InputError(p.path, f"shares no {split} frames with {ref.path.name}")
            if p is not ref and shared.sum() < keep.sum():
                notes.append(
                    f"{p.path.name}: {int(shared.sum())} of the {int(keep.sum())} {split} frames of {ref.path.name}"
                )
            for layer in p.layers:
                name = _row_name(p, layer)
                if name not in rows_order and name != "GT":
                    rows_order.append(name)
                if p.model:
                    fps[name] = p.fps
                acc = per_row.setdefault(name, {})
                rows = np.nonzero(shared)[0]
                ref_rows = np.array([index[int(p.frame[r])] for r in rows], dtype=np.int64)
                d = p.data[layer]
                gd = ref.data["gt"]
                cols: dict[str, list[float]] = {
                    k: []
                    for k in ("frechet_px", "aad_deg", "length_pct", "branch_pct", "heading_change_deg", "gt_change")
                }
                pairs: list[tuple[int, np.ndarray, np.ndarray]] = []
                for r, q in zip(rows, ref_rows, strict=True):
                    gt_ok = bool(gd["success"][q])
                    n_gt = int(gd["branch_count"][q])
                    if gt_ok:
                        if q not in gt_1px:
                            gt_1px[q] = resample_xy(gd["path"][q], 1.0)
                        s = score_frame(
                            d["path"][r], gd["path"][q], ref.start, int(d["branch_count"][r]), n_gt, with_frechet=False
                        )
                        pairs.append((len(cols["frechet_px"]), s.path_1px, gt_1px[q]))
                        vals = (s.frechet_px, s.aad_deg, s.length_pct, s.branch_pct, s.heading_change_deg)
                        gt_change = heading_change_deg(gd["path"][q])
                    else:
                        vals = (np.nan, np.nan, np.nan, 100.0 * d["branch_count"][r] / n_gt if n_gt else np.nan, np.nan)
                        gt_change = np.nan
                    for k, v in zip(
                        ("frechet_px", "aad_deg", "length_pct", "branch_pct", "heading_change_deg"), vals, strict=True
                    ):
                        cols[k].append(float(v))
                    cols["gt_change"].append(float(gt_change))
                if pairs:  # the Frechet distances of this layer, in parallel
                    dist = frechet_many([p1 for _, p1, _ in pairs], [g1 for _, _, g1 in pairs])
                    for (at, _, _), v in zip(pairs, dist, strict=True):
                        cols["frechet_px"][at] = float(v)
                add = {
                    **{k: np.array(v) for k, v in cols.items()},
                    "gt_ok": gd["success"][ref_rows],
                    "success": d["success"][rows],
                    "turn_id": np.where(
                        ref.turn_id[ref_rows] >= 0, ref.turn_id[ref_rows] + 100_000 * list(groups).index(sha), -1
                    ),
                    "difficulty": ref.difficulty[ref_rows],
                    "frame": ref.frame[ref_rows],
                    "group": np.full(len(rows), list(groups).index(sha)),
                }
                for k, v in add.items():
                    acc.setdefault(k, []).append(np.asarray(v))
    if "OL" not in per_row:
        rows_order.remove("OL")
    rows_order.append("GT")
    merged = {name: {k: np.concatenate(v) for k, v in per_row[name].items()} for name in rows_order}
    table1: dict[str, dict[str, float]] = {}
    table2: dict[str, dict[str, float]] = {}
    for name in rows_order:
        m = merged[name]
        all_rows = np.arange(len(m["frame"]))
        hard, easy = all_rows[m["difficulty"] == 1], all_rows[m["difficulty"] == 0]
        ahead, bound, n_events = frames_ahead(m["turn_id"], m["heading_change_deg"], m["gt_change"], m["gt_ok"])
        t1 = aggregate(m, all_rows)
        t1["ahead_frames"] = bound if name == "GT" else ahead
        t1["fps"] = fps.get(name, math.nan)
        t1["turn_events"] = n_events
        table1[name] = t1
        th, te = aggregate(m, hard), aggregate(m, easy)
        t2 = {f"{k}_hard": th[k] for k in th} | {f"{k}_easy": te[k] for k in te}
        t2["ahead_frames_hard"] = t1["ahead_frames"]
        t2["ahead_frames_easy"] = math.nan  # defined on turn windows only
        table2[name] = t2
    out_dir = Path(out_dir)
    _write_scores(out_dir / "score.h5", merged, table1, table2, loaded, split, force)
    n_frames = len(merged["GT"]["frame"])
    cap1 = f"Table 1: task planning evaluation ({n_frames} {split} frames, GT = reference)."
    cap2 = "Table 2: hard (turn windows) / easy (straight road) subsets."
    md1 = write_table(out_dir, "table1", table1, TABLE1_COLS, False, cap1)
    write_table(out_dir, "table2", table2, TABLE2_COLS, True, cap2)
    figures = _turn_figures(merged, out_dir / "figures") if figures_on else []
    return ScoreSummary(table1, table2, md1, notes, out_dir, figures)


_PLOTTED = (("frechet_px", "Frechet distance", "px"), ("aad_deg", "Average angle difference", "deg"),
            ("branch_pct", "Branch accuracy", "%"), ("length_pct", "Path length", "%"))  # fmt: skip


def _turn_figures(merged: dict[str, dict[str, np.ndarray]], fig_dir: Path) -> list[Path]:
    """One PNG per turn event: each metric over the frames of its window, one line per layer."""
    from stages.viz import grid, line_plot, write_png

    fig_dir.mkdir(parents=True, exist_ok=True)
    ref = merged["GT"]
    out = []
    for event in np.unique(ref["turn_id"][ref["turn_id"] >= 0]):
        panels = []
        for key, title, unit in _PLOTTED:
            series = {}
            for name, m in merged.items():
                if name == "GT":
                    continue
                sel = m["turn_id"] == event
                series[name] = (m["frame"][sel].astype(float), m[key][sel])
            group, turn = divmod(int(event), 100_000)
            panels.append(line_plot(series, f"{title}, turn {turn}", "frame", unit))
        path = fig_dir / f"turn_g{group}_{turn:03d}.png"
        write_png(str(path), grid(panels, 2))
        out.append(path)
    return out


def _write_scores(
    path: Path, merged: dict, table1: dict, table2: dict, loaded: list[_Plans], split: str, force: bool
) -> None:
    inputs = [A.input_record(p.path) for p in loaded]
    with A.create_artifact(
        path, "occplan.scores", stage="score", params={"split": split}, inputs=inputs, force=force
    ) as f:
        f.attrs["rows"] = json.dumps(list(merged))
        f.attrs["table1"] = json.dumps(finite_or_none(table1))
        f.attrs["table2"] = json.dumps(finite_or_none(table2))
        for name, m in merged.items():
            g = f.create_group(f"rows/{name}")
            for k, v in m.items():
                g.create_dataset(k, data=v)
