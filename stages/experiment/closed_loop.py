"""``make reproduce-closed-loop``: every closed-loop row on the held-out sequence's town, the same
episodes for each, with the models of ``make reproduce-table1``; ``results/closed_loop.md`` and
``.json``, a video of one episode.

Each row is a memoised step (its arguments, the episode count among them, and the hashes of its
model and calibration), so an interrupted run continues where it stopped and ``EPISODES=N``
reruns only what changed. The steps have their own memo (``closed-loop-steps.json``): this may
run beside ``make reproduce-table1``'s steps without writing into their record.
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

from stages.core.errors import InputError
from stages.experiment import report
from stages.experiment.runner import Log
from stages.experiment.spec import HELDOUT_SEQ, RunOptions
from stages.experiment.steps import Steps
from stages.io.artifacts import write_text_atomic
from stages.io.folders import staged_folder
from stages.planning.modes import mode_spec


@dataclass(frozen=True)
class SimRow:
    """One closed-loop row: its file key, display name (as ``occplan sim`` names it), layer, model
    (table key), mode, reference (:data:`~stages.pipelines.sim.REFERENCES`) and cruise (m/s)."""

    key: str
    name: str
    layer: str
    model: str | None = None
    mode: str = "argmax"
    reference: str | None = None
    cruise_m_s: float | None = None
    core: bool = False


#: Every row of issue 44, OL first (the baseline of the paired differences). The five core rows
#: (``core``) are what the targets compare; the references must each lose to OL.
ROWS = (
    SimRow("ol", "OL", "lidar", core=True),
    SimRow("ol_risk", "OL (risk-aware)", "lidar", mode="risk", core=True),
    SimRow("gt", "GT", "gt", core=True),
    SimRow("ours", "Ours", "pred", model="ours", core=True),
    SimRow("ours_risk", "Ours (risk-aware)", "pred", model="ours", mode="risk", core=True),
    SimRow("straight", "Straight ahead", "lidar", reference="straight"),
    SimRow("optimistic", "Optimistic map", "lidar", reference="optimistic"),
    SimRow("map_blind", "Map-blind", "lidar", reference="map-blind"),
    SimRow("timid", "GT at 2.5 m/s", "gt", cruise_m_s=2.5),
)
#: The order the rows are driven in: the core rows the targets name first (OL, then the
#: risk-aware rows, the oracle), so that a run stopped part-way has them; the references last.
RUN_ORDER = ("ol", "ours_risk", "ol_risk", "gt", "ours", "straight", "optimistic", "map_blind", "timid")
#: The towns: the held-out sequence's, and one no model trains on or is tuned on.
TOWNS = (HELDOUT_SEQ, 11)
#: The row whose first episode is the video (on the first town).
VIDEO_ROW = "ours_risk"
DEFAULT_EPISODES = 40


def sim_row_file(out: Path, *, town: int, layer: str, mode: str, model_file: Path | None,
                 calibration_file: Path | None, episodes: int, first_seed: int, reference: str | None,
                 cruise_m_s: float | None, device: str, workers: int, video: Path | None) -> None:  # fmt: skip
    """``occplan sim`` of one row (a step's function: plain arguments, memoised on them)."""
    from stages.io.calibration import read_calibration
    from stages.pipelines.sim import sim_config, sim_file
    from stages.planning.online import DriveConfig

    cal = read_calibration(calibration_file)[0] if calibration_file is not None else None
    cfg = DriveConfig(layer=layer, mode=mode, calibration=cal)
    sim = sim_config(cfg, model_file, cruise_m_s=cruise_m_s, reference=reference)
    sim_file(out, town=town, cfg=cfg, episodes=episodes, first_seed=first_seed, reference=reference,
             model_file=model_file, calibration_file=calibration_file, sim=sim, device=device, video=video,
             force=True, workers=workers)  # fmt: skip


def run_closed_loop(opts: RunOptions, log: Log, episodes: int = DEFAULT_EPISODES, *, towns: tuple[int, ...] = TOWNS,
                    core_only: bool = False) -> str:  # fmt: skip
    """Drive every row of :data:`ROWS` (``core_only``: the five core rows) on each town of
    ``towns`` from seed :data:`~stages.pipelines.sim.FIRST_SCORED_SEED` and write
    ``results/closed_loop.md`` / ``.json``; returns the Markdown."""
    from stages.pipelines.sim import FIRST_SCORED_SEED, MARGINS, closed_loop_report

    commit = report.commit()
    if opts.from_weights is not None:  # the released generator and its calibration
        model, calibration = opts.from_weights / "ours.h5", opts.from_weights / "ours.calibration.h5"
    else:
        model, calibration = opts.models / "ours.h5", opts.data / "ours.calibration.h5"
    for need in (model, calibration):
        if not need.exists():
            raise InputError(
                need, "is missing: the closed loop drives the models of `make reproduce-table1` (or FROM=weights)"
            )
    steps = Steps(opts.data / "closed-loop-steps.json", opts.force, log)
    rows = [r for r in ROWS if r.core or not core_only]
    pages, data_by_town = [], {}
    video = None
    t_all = 0.0
    for town in towns:
        folder = opts.data / "closed_loop" / f"town{town:02d}"
        folder.mkdir(parents=True, exist_ok=True)
        for row in sorted(rows, key=lambda r: RUN_ORDER.index(r.key)):
            out = folder / f"{row.key}.h5"
            model_file = model if row.model else None
            cal = calibration if mode_spec(row.mode).takes_calibration and row.model else None
            row_video = folder / f"{row.key}.mp4" if row.key == VIDEO_ROW and town == towns[0] else None
            steps.run(f"sim {row.key} town {town}", out, sim_row_file, [p for p in (model_file, cal) if p is not None],
                      out=out, town=town, layer=row.layer, mode=row.mode, model_file=model_file,
                      calibration_file=cal, episodes=episodes, first_seed=FIRST_SCORED_SEED, reference=row.reference,
                      cruise_m_s=row.cruise_m_s, device=opts.device, workers=opts.workers,
                      video=row_video)  # fmt: skip
            video = row_video or video
        t = time.perf_counter()
        table, data = closed_loop_report([folder / f"{row.key}.h5" for row in rows])
        t_all += time.perf_counter() - t
        data_by_town[town] = data
        pages.append((town, table, data))
    times = {t.name: t.seconds for t in steps.timings if t.name.startswith("sim ")}
    md = _page(pages, commit, episodes, steps.table(), MARGINS, times, rows)
    with staged_folder(opts.results) as results:  # beside the tables' files, which it keeps
        write_text_atomic(results / "closed_loop.md", md)
        write_text_atomic(results / "closed_loop.json", json.dumps(
            {"commit": commit, "episodes": episodes, "first_seed": FIRST_SCORED_SEED,
             "towns": {str(k): v for k, v in data_by_town.items()}}, indent=1) + "\n")  # fmt: skip
        if video is not None and video.exists():
            shutil.copyfile(video, results / "closed_loop.mp4")
    steps.add_time("report", t_all)
    return md


def _check(ok: bool) -> str:
    return "yes" if ok else "**no**"


def _value(row: dict, key: str) -> float:
    return row["figures"][key]["value"] if row else float("nan")


def _targets(data: dict, margins: dict) -> list[str]:
    """The targets of issue 44 on one town, each with its measured figure."""
    rows, paired = data["rows"], data["paired"]
    out = ["| target | measured | met |", "|---|---|---|"]
    gt = rows.get("GT", {})
    if gt:
        rc, oc = _value(gt, "route_completion_pct"), gt["outcomes"]
        comfy, speed = _value(gt, "comfortable_pct"), _value(gt, "straight_speed_m_s")
        out.append(f"| GT oracle: route completion >= 95 %, no collision, no off-road | {rc:.1f} %, "
                   f"{oc['collision']} collisions, {oc['off_road']} off-road | "
                   f"{_check(rc >= 95.0 and oc['collision'] == 0 and oc['off_road'] == 0)} |")  # fmt: skip
        out.append(f"| GT oracle: comfortable in >= 95 % of episodes | {comfy:.1f} % | {_check(comfy >= 95.0)} |")
        out.append(f"| GT oracle: median speed on straight road >= 90 % of the 8 m/s cruise | {speed:.2f} m/s | "
                   f"{_check(speed >= 7.2)} |")  # fmt: skip
    for name in ("Ours (risk-aware)",):
        d = paired.get(name)
        if not d:
            continue
        nu = d["nuplan_score"]
        lo = nu["low"]
        out.append(f"| {name} - OL, nuPlan-style score higher (interval above 0) | {nu['value']:+.1f} "
                   f"[{lo:+.1f}, {nu['high']:+.1f}] | {_check(lo is not None and lo > 0)} |")  # fmt: skip
        for key, what in (("collisions_per_km", "collisions per km"), ("noncompliant_pct", "non-compliant share (pp)")):
            u = d[key]["one_sided_upper_95"]
            met = _check(u is not None and u <= margins[key])
            out.append(f"| {name} - OL, {what}: one-sided 95 % upper bound <= {margins[key]:g} | "
                       f"{d[key]['value']:+.2f} (upper {u:+.2f}) | {met} |")  # fmt: skip
        c = d["safe_commitment_m"]
        out.append(f"| {name} - OL, safe commitment per turn >= 8 m earlier (paired by turn) | {c['value']:+.1f} "
                   f"[{c['low']:+.1f}, {c['high']:+.1f}] m | {_check(c['value'] >= 8.0)} |")  # fmt: skip
    ol_risk, ours_risk = rows.get("OL (risk-aware)"), rows.get("Ours (risk-aware)")
    if ol_risk and ours_risk:
        out.append(f"| the model's share: Ours (risk-aware) against OL (risk-aware), nuPlan-style score | "
                   f"{_value(ours_risk, 'nuplan_score') - _value(ol_risk, 'nuplan_score'):+.1f} "
                   f"(rows {_value(ours_risk, 'nuplan_score'):.1f} and {_value(ol_risk, 'nuplan_score'):.1f}) | "
                   f"{_check(_value(ours_risk, 'nuplan_score') > _value(ol_risk, 'nuplan_score'))} |")  # fmt: skip
    for ref in [r.name for r in ROWS if not r.core]:
        d = paired.get(ref)
        if d:
            hi = d["nuplan_score"]["high"]
            out.append(f"| {ref} loses to OL on the nuPlan-style score (interval below 0) | "
                       f"{d['nuplan_score']['value']:+.1f} [{d['nuplan_score']['low']:+.1f}, {hi:+.1f}] | "
                       f"{_check(hi is not None and hi < 0)} |")  # fmt: skip
    risk_row = rows.get("Ours (risk-aware)", {})
    if risk_row:
        med = risk_row["latency_ms"]["total"]["median"]
        out.append("| the car's compute per step <= 100 ms median, in `bench/sim_bench.py` alone | not timed here "
                   f"(two processes share the cores): Ours risk-aware's step took {med:.0f} ms median | see the "
                   "bench (docs/benchmarks.md) |")  # fmt: skip
    return out


def _page(pages: list[tuple[int, str, dict]], commit: str, episodes: int, times_table: str, margins: dict,
          times: dict[str, float], rows: list[SimRow]) -> str:  # fmt: skip
    """results/closed_loop.md: what was run, per town the targets with their measured figures
    and the table, and where the time went."""
    from stages.pipelines.sim import FIRST_SCORED_SEED

    core = [f"sim {r.key} " for r in rows if r.core]
    core_s = {town: sum(v for k, v in times.items() if k.endswith(f"town {town}") and k.startswith(tuple(core)))
              for town, _, _ in pages}  # fmt: skip
    all_s = sum(times.values())
    head = [
        "# Closed loop in the synthetic town (`make reproduce-closed-loop`)", "",
        f"Code: {commit}. {episodes} episodes per row from seed {FIRST_SCORED_SEED} (the seeds below were the "
        "ones the rules were traced on), the same seeds for every row, on the towns of sequences "
        f"{', '.join(str(t) for t, _, _ in pages)} (never trained on). The car drives its own plans at 10 Hz "
        "(docs/sim.md states every rule and score with its source). Intervals: 95 % percentile bootstrap over "
        "episodes; paired differences resample the same episodes for both rows, safe commitment over the turns "
        "both rows reached; a row's commitment is over the turns every row reached.", "",
        "Time: " + "; ".join(f"the five core rows on town {t}: {s / 60:.1f} min" for t, s in core_s.items())
        + f"; every row on every town: {all_s / 60:.1f} min of driving "
        f"(the core rows on one town <= 60 min: {_check(all(s <= 3600 for s in core_s.values()))}).", "",
    ]  # fmt: skip
    for town, table, data in pages:
        head += [f"## Town {town}", "", "### Targets (issue 44)", "", *_targets(data, margins), "", "### Rows", "",
                 table, ""]  # fmt: skip
    head += ["## Where the run's time went", "", times_table, ""]
    return "\n".join(head)
