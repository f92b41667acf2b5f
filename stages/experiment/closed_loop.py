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
    """One closed-loop row: its file key, display name, layer, model (table key), fill and mode."""

    key: str
    name: str
    layer: str
    model: str | None = None
    fill: str | None = None
    mode: str = "argmax"


#: The rows of issue 26, OL first (the baseline of the paired differences).
ROWS = (
    SimRow("ol", "OL", "lidar"),
    SimRow("gt", "GT", "gt"),
    SimRow("ours", "Ours", "pred", model="ours"),
    SimRow("ours_risk", "Ours (risk-aware)", "pred", model="ours", mode="risk"),
    SimRow("nearest", "Nearest fill", "pred", fill="nearest"),
)
#: The order the rows are driven in: the rows the targets name first (OL, then the risk-aware
#: row they compare with it, then the oracle), so that a run stopped part-way has them.
RUN_ORDER = ("ol", "ours_risk", "gt", "ours", "nearest")
#: The row whose first episode is the video.
VIDEO_ROW = "ours_risk"
DEFAULT_EPISODES = 40


def sim_row_file(out: Path, *, town: int, layer: str, mode: str, model_file: Path | None, fill: str | None,
                 calibration_file: Path | None, episodes: int, device: str, workers: int,
                 video: Path | None) -> None:  # fmt: skip
    """``occplan sim`` of one row (a step's function: plain arguments, memoised on them)."""
    from stages.io.calibration import read_calibration
    from stages.pipelines.sim import sim_file
    from stages.planning.online import DriveConfig

    cal = read_calibration(calibration_file)[0] if calibration_file is not None else None
    cfg = DriveConfig(layer=layer, mode=mode, calibration=cal)
    sim_file(out, town=town, cfg=cfg, episodes=episodes, model_file=model_file, fill=fill,
             calibration_file=calibration_file, device=device, video=video, force=True, workers=workers)  # fmt: skip


def run_closed_loop(opts: RunOptions, log: Log, episodes: int = DEFAULT_EPISODES) -> str:
    """Drive every row of :data:`ROWS` and write ``results/closed_loop.md`` / ``.json``; returns the Markdown."""
    from stages.pipelines.sim import MARGINS, closed_loop_report

    commit = report.commit()
    town = HELDOUT_SEQ
    model = opts.models / "ours.h5"
    calibration = opts.data / "ours.calibration.h5"
    for need in (model, calibration):
        if not need.exists():
            raise InputError(
                need, "is missing: the closed loop drives the models of `make reproduce-table1`; run it first"
            )
    steps = Steps(opts.data / "closed-loop-steps.json", opts.force, log)
    folder = opts.data / "closed_loop"
    folder.mkdir(parents=True, exist_ok=True)
    video = None
    for row in sorted(ROWS, key=lambda r: RUN_ORDER.index(r.key)):
        out = folder / f"{row.key}.h5"
        model_file = model if row.model else None
        cal = calibration if mode_spec(row.mode).takes_calibration and row.model else None
        row_video = folder / f"{row.key}.mp4" if row.key == VIDEO_ROW else None
        steps.run(f"sim {row.key}", out, sim_row_file, [p for p in (model_file, cal) if p is not None], out=out,
                  town=town, layer=row.layer, mode=row.mode, model_file=model_file, fill=row.fill,
                  calibration_file=cal, episodes=episodes, device=opts.device, workers=opts.workers,
                  video=row_video)  # fmt: skip
        video = row_video or video
    files = [folder / f"{row.key}.h5" for row in ROWS]
    t = time.perf_counter()
    table, data = closed_loop_report(files)
    sim_s = sum(t.seconds for t in steps.timings if t.name.startswith("sim "))
    md = _page(table, data, commit, town, episodes, steps.table(), MARGINS, sim_s)
    with staged_folder(opts.results) as results:  # beside the tables' files, which it keeps
        write_text_atomic(results / "closed_loop.md", md)
        write_text_atomic(results / "closed_loop.json",
                          json.dumps({"commit": commit, "episodes": episodes, **data}, indent=1) + "\n")  # fmt: skip
        if video is not None and video.exists():
            shutil.copyfile(video, results / "closed_loop.mp4")
    steps.add_time("report", time.perf_counter() - t)
    return md


def _check(ok: bool) -> str:
    return "yes" if ok else "**no**"


def _page(table: str, data: dict, commit: str, town: int, episodes: int, times: str, margins: dict,
          sim_s: float) -> str:  # fmt: skip
    """results/closed_loop.md: what was run, the targets with their measured figures, the table."""
    rows, paired = data["rows"], data["paired"]
    gt = rows.get("GT", {})
    risk = paired.get("Ours (risk-aware)", {})
    risk_row = rows.get("Ours (risk-aware)", {})
    fig = lambda r, k: r["figures"][k]["value"] if r else float("nan")  # noqa: E731
    targets = ["| target | measured | met |", "|---|---|---|"]
    if gt:
        rc, coll = fig(gt, "route_completion_pct"), gt["outcomes"]["collision"]
        targets.append(f"| GT oracle: route completion >= 95 %, no collision | {rc:.1f} %, {coll} collisions | "
                       f"{_check(rc >= 95.0 and coll == 0)} |")  # fmt: skip
    if risk:
        for key, name in (("collisions_per_km", "collisions per km"), ("noncompliant_pct", "non-compliant share (pp)")):
            u = risk[key]["one_sided_upper_95"]
            met = _check(u is not None and u <= margins[key])
            targets.append(f"| Ours risk-aware - OL, {name}: one-sided 95 % upper bound <= {margins[key]:g} | "
                           f"{risk[key]['value']:+.2f} (upper {u:+.2f}) | {met} |")  # fmt: skip
        for key, name in (("route_completion_pct", "route completion (pp)"), ("driving_score", "driving score")):
            lo, hi = risk[key]["low"], risk[key]["high"]
            targets.append(f"| Ours risk-aware - OL, {name} higher (interval above 0) | {risk[key]['value']:+.1f} "
                           f"[{lo:+.1f}, {hi:+.1f}] | {_check(lo is not None and lo > 0)} |")  # fmt: skip
    if risk_row:
        med = risk_row["latency_ms"]["total"]["median"]
        targets.append(f"| one step (scan + render + inpaint + plan + move) <= 100 ms median, in `bench/sim_bench.py` "
                       "alone (docs/benchmarks.md) | not timed here: in this run, two processes sharing the cores, "
                       f"Ours risk-aware's step took {med:.0f} ms median | see the bench |")  # fmt: skip
    if episodes >= 40:
        targets.append(f"| the run (every row, {episodes} episodes each) <= 60 minutes on 2 cores | {sim_s / 60:.1f} "
                       f"minutes of driving (the steps' times below) | {_check(sim_s <= 3600.0)} |")  # fmt: skip
    head = [
        "# Closed loop in the synthetic town (`make reproduce-closed-loop`)", "",
        f"Code: {commit}. Town of sequence {town} (held out: never trained on), {episodes} episodes per row, the "
        "same seeds for every row. The car drives its own plans at 10 Hz (docs/sim.md). Intervals: 95 % "
        "percentile bootstrap over episodes; paired differences resample the same episodes for both rows.", "",
        "## Targets (issue 26)", "", *targets, "", "## Rows", "", table, "## Where the run's time went", "", times, "",
    ]  # fmt: skip
    return "\n".join(head)
