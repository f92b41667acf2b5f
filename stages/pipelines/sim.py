"""``occplan sim``: one row (a map layer and a planner mode) driven through a town's episodes,
written as ``occplan.sim`` with its summary (``OUT.md``, ``OUT.json``); and the closed-loop table
of several rows driven on the same episodes (:func:`closed_loop_report`)."""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from multiprocessing.pool import AsyncResult, Pool
from pathlib import Path
from typing import Any

import numpy as np

from stages.core.calibration import refuse_foreign_calibration
from stages.core.errors import InputError
from stages.core.geometry import BevGeometry
from stages.io import artifacts as A
from stages.io.file_set import staged_files, summary_set
from stages.io.sim import read_sim, write_sim
from stages.metrics.formatting import value_interval, value_pm
from stages.planning.modes import mode_spec
from stages.planning.online import DriveConfig, OnlinePlanner, Predictor
from stages.sim.episode import make_episode
from stages.sim.loop import STEP_STAGES, EpisodeResult, SimConfig, run_episode, world_planner
from stages.sim.metrics import (
    EpisodeColumns,
    SimFigures,
    columns_of_record,
    episode_columns,
    episodes_to_decide,
    paired_difference,
    sim_figures,
    sim_record,
    summarise,
)
from stages.sim.sensor import SimSensor
from stages.sim.world import SceneRaster
from stages.synth.generate import sequence_spec

#: How long an episode's route is (m); it must pass two junctions (stages.sim.episode).
ROUTE_LENGTH_M = 150.0
#: The step budget of a 10 Hz loop (ms).
BUDGET_MS = 100.0
#: Non-inferiority margins of the closed-loop targets (other - OL, one-sided 95 % upper bound):
#: collisions per km, and the non-compliant share of distance (percentage points).
MARGINS = {"collisions_per_km": 1.0, "noncompliant_pct": 1.0}


@dataclass
class SimRun:
    """What one ``occplan sim`` wrote."""

    out: Path
    row: str
    summary: SimFigures
    results: list[EpisodeResult]
    video: Path | None = None


def row_predictor(model_file: Path | None, fill: str | None, geom: BevGeometry,
                  device: str = "cpu") -> tuple[Predictor | None, str, BevGeometry]:  # fmt: skip
    """The predictor, row name and BEV geometry of a model (its frames' geometry), a fill, or
    neither (None; the geometry given)."""
    if model_file is not None:
        from stages.pipelines.drive import model_predictor

        predictor, row = model_predictor(model_file, device)
        return predictor, row, A.artifact_geometry(model_file)
    if fill is not None:
        from stages.core.catalog import FILL_DISPLAY
        from stages.fill import FILLS

        method = FILLS[fill]
        return (lambda scan: method(scan, geom.m_per_px)), FILL_DISPLAY[fill], geom
    return None, "", geom


def episode_seeds(episodes: int, first_seed: int = 0) -> list[int]:
    """The seeds of a run's episodes: the same for every row."""
    return list(range(first_seed, first_seed + episodes))


def sim_file(
    out: Path, *, town: int, cfg: DriveConfig, episodes: int, first_seed: int = 0, model_file: Path | None = None,
    fill: str | None = None, calibration_file: Path | None = None, geom: BevGeometry | None = None,
    sim: SimConfig | None = None,
    route_length_m: float = ROUTE_LENGTH_M, device: str = "cpu", video: Path | None = None, video_episode: int = 0,
    force: bool = False, progress: Callable[[int, int], None] | None = None, workers: int = 1,
    route_progress: Callable[[int, int], None] | None = None,
) -> SimRun:  # fmt: skip
    """Drive ``episodes`` episodes of sequence ``town``'s town with the planner ``cfg`` and write them.

    With ``workers`` > 1 the episodes go to that many processes, each taking the next when it is
    free: this one (which drives the video's episode first) and ``workers - 1`` others with their
    own town, rasters and model, each on one thread (torch, numba and BLAS): the processes are the
    parallelism, and a second thread per process on a machine with ``workers`` cores only makes
    them wait on each other. An episode's result does not depend on which process ran it (the
    loop's latency is fixed, not measured), only its step timings do. ``route_progress``
    receives (metres driven along the route, its length), whole metres, at every step of the
    episodes this process drives: a progress bar for a single long episode."""
    if episodes < 1:
        raise ValueError("episodes must be >= 1")
    predictor, row, geom = row_predictor(model_file, fill, geom or BevGeometry(), device)
    if cfg.layer == "pred":
        refuse_foreign_calibration(cfg.calibration, row, model_file or calibration_file or out)
    cfg = world_planner(cfg, geom)
    row = row or {"lidar": "OL", "gt": "GT"}[cfg.layer]
    label = mode_spec(cfg.mode).label
    if label and cfg.layer == "pred":
        row += f" ({label})"
    spec = sequence_spec(town)
    sensor = SimSensor.of(spec)
    # The episodes first (a fraction of a second): a route too short for its junctions fails here.
    drawn = [make_episode(sensor.town, seed, length_m=route_length_m) for seed in episode_seeds(episodes, first_seed)]
    raster = SceneRaster.of(sensor.town.scene)
    planner = OnlinePlanner(cfg, geom, predictor)
    targets = [*summary_set(out), *([video] if video is not None else [])]
    with staged_files(targets, force=force) as staged:
        writer = None
        if video is not None:
            from stages.sim.video import SimVideo

            writer = SimVideo(staged[video], raster, geom, row)
        done: dict[int, EpisodeResult] = {}
        shown = video_episode if writer is not None else -1
        order = sorted(range(len(drawn)), key=lambda k: k != shown)  # the video's episode first
        n_proc = max(workers, 1)
        # Episodes go to whichever process is free next (a shared counter), not in fixed shares: their
        # lengths differ (a stuck car ends in 10 s, a reached route drives a minute), and a fixed half
        # each left one core idle while the other finished.
        claim = _EpisodeCounter(len(drawn))
        pool, pending = _submit(n_proc - 1, claim, [drawn[k].seed for k in order], town, cfg, model_file, fill, geom,
                                sim, route_length_m, device)  # fmt: skip
        with _threads(1 if n_proc > 1 else None):
            while (i := claim.next()) is not None:
                episode = drawn[order[i]]
                drawn_here = writer.add if writer is not None and order[i] == shown else None
                if drawn_here is not None and writer is not None:
                    writer.start(episode)
                r = run_episode(episode, sensor, raster, planner, geom, sim, needs_gt=cfg.layer == "gt",
                                on_step=_step_watchers(drawn_here, route_progress))  # fmt: skip
                if drawn_here is not None and writer is not None:
                    writer.finish(episode, r)
                done[episode.seed] = _light(r)
                if progress is not None:
                    progress(len(done), len(drawn))
        for result in pending:
            for r in result.get():
                done[r.seed] = r
                if progress is not None:
                    progress(len(done), len(drawn))
        if pool is not None:
            pool.join()
        results = [done[ep.seed] for ep in drawn]
        summary = summarise(episode_columns(results), budget_ms=BUDGET_MS)
        inputs = [A.input_record(p) for p in (model_file, calibration_file) if p is not None]
        params = {"town": town, "layer": cfg.layer, "mode": cfg.mode, "episodes": episodes, "first_seed": first_seed,
                  "route_length_m": route_length_m, "fill": fill or "", "warm_start": cfg.warm_start,
                  "obstacle_margin_m": cfg.planner.obstacle_margin_m,
                  "sim": json.dumps(_sim_params(sim or SimConfig()))}  # fmt: skip
        h5, md_file, json_file = (staged[p] for p in summary_set(out))
        write_sim(h5, *sim_record(results), params=params, inputs=inputs, geometry=geom,
                  summary_json=json.dumps(summary.as_json()), row=row, force=True)  # fmt: skip
        md_file.write_text(row_markdown(row, summary, town), encoding="utf-8")
        json_file.write_text(json.dumps({"row": row, "town": town, **summary.as_json()}, indent=1) + "\n",
                             encoding="utf-8")  # fmt: skip
        if writer is not None:
            writer.close()
        written = video if video is not None and staged[video].exists() else None
    return SimRun(out, row, summary, results, written)


def _step_watchers(
    video: Callable[[dict], None] | None, route_progress: Callable[[int, int], None] | None
) -> Callable[[dict], None] | None:
    """One ``on_step`` for the video's frame and the route progress (None when neither watches)."""
    if video is None and route_progress is None:
        return None

    def on_step(info: dict) -> None:
        if video is not None:
            video(info)
        if route_progress is not None:
            route_progress(int(info["route_m"]), max(int(info["route_length_m"]), 1))

    return on_step


def _light(r: EpisodeResult) -> EpisodeResult:
    """The result without its per-step plans (what the artifact does not keep; cheap to send)."""
    r.plans = []
    return r


class _EpisodeCounter:
    """The next episode of a run, shared by its processes (each claims one when it is free).

    The first claim of the process that made the counter is index 0 (the video's episode, which
    only that process can draw)."""

    def __init__(self, n: int) -> None:
        import multiprocessing as mp

        self.n = n
        self.value = mp.get_context("spawn").Value("i", 0)

    def next(self) -> int | None:
        with self.value.get_lock():
            i = self.value.value
            if i >= self.n:
                return None
            self.value.value = i + 1
        return i


_claim: _EpisodeCounter | None = None


def _set_claim(claim: _EpisodeCounter) -> None:
    global _claim
    _claim = claim


def _run_claimed(
    seeds: list[int], town: int, cfg: DriveConfig, model_file: Path | None, fill: str | None, geom: BevGeometry,
    sim: SimConfig | None, route_length_m: float, device: str,
) -> list[EpisodeResult]:  # fmt: skip
    """A worker's episodes: its own town, rasters and model, then ``seeds[i]`` for each index it
    claims until none is left."""
    assert _claim is not None
    predictor, _, geom = row_predictor(model_file, fill, geom, device)
    sensor = SimSensor.of(sequence_spec(town))
    raster = SceneRaster.of(sensor.town.scene)
    planner = OnlinePlanner(cfg, geom, predictor)
    out = []
    while (i := _claim.next()) is not None:
        ep = make_episode(sensor.town, seeds[i], length_m=route_length_m)
        out.append(_light(run_episode(ep, sensor, raster, planner, geom, sim, needs_gt=cfg.layer == "gt")))
    return out


def _submit(workers: int, claim: _EpisodeCounter, seeds: list[int],
            *args: Any) -> tuple[Pool | None, list[AsyncResult[list[EpisodeResult]]]]:  # fmt: skip
    """The pool and the pending results of :func:`_run_claimed` in ``workers`` single-threaded
    processes that share ``claim`` (none when ``workers`` is 0 or there is one episode)."""
    workers = min(workers, claim.n - 1)
    if workers < 1:
        return None, []
    from stages.pipelines.render import single_threaded_pool

    pool = single_threaded_pool(workers, initializer=_set_claim, initargs=(claim,))
    pending = [pool.apply_async(_run_claimed, (seeds, *args)) for _ in range(workers)]
    pool.close()
    return pool, pending


@contextmanager
def _threads(n: int | None) -> Iterator[None]:
    """BLAS on one thread for the block, and torch and numba on ``n`` (None: as they are); as
    they were after it.

    The step's BLAS calls are tiny (a scan's points, N x 3, by a 3 x 3 rotation), and numpy's
    OpenBLAS split them over two threads that then waited for the other core: with a second
    worker busy there, 10-23 ms a call instead of 1.4 ms, three calls a step; in one process on
    both cores, the idle BLAS threads spun against torch's and numba's, and the risk-aware step
    took 97 ms median against 61 ms with one BLAS thread (docs/benchmarks.md). The spawned
    workers get one BLAS thread from their environment
    (:func:`~stages.pipelines.render.single_threaded_pool`); this process loaded its BLAS before."""
    import numba
    import torch
    from threadpoolctl import threadpool_limits

    saved = torch.get_num_threads(), numba.get_num_threads()
    if n is not None:
        torch.set_num_threads(n)
        numba.set_num_threads(n)
    try:
        with threadpool_limits(limits=1, user_api="blas"):
            yield
    finally:
        torch.set_num_threads(saved[0])
        numba.set_num_threads(saved[1])


def _sim_params(sim: SimConfig) -> dict:
    d = {k: v for k, v in vars(sim).items() if k != "vehicle"}
    return d | {f"vehicle_{k}": v for k, v in vars(sim.vehicle).items()}


def _figure_text(key: str, e: object) -> str:
    from stages.drive.metrics import Estimate

    assert isinstance(e, Estimate)
    return value_pm(e.value, e.low, e.high, 2 if key == "collisions_per_km" else 1)


def row_markdown(row: str, s: SimFigures, town: int) -> str:
    """One row's figures as Markdown."""
    lines = [f"# Closed loop: {row} in the town of sequence {town}", "",
             f"{s.episodes} episodes; 95 % intervals over episodes.", "", "| figure | value |",
             "|---|---|"]  # fmt: skip
    lines += [f"| {name} | {_figure_text(key, s.figures[key])} |" for key, name, _ in sim_figures()]
    lines += [f"| outcomes | {', '.join(f'{k} {v}' for k, v in s.outcomes.items())} |",
              f"| turns reached / left along the exit (%) | {s.turns} / {s.took_exit_pct:.0f} |"]  # fmt: skip
    lines += [f"| latency {k} median / p95 (ms) | {v.median:.1f} / {v.p95:.1f} |" for k, v in s.latency_ms.items()]
    lines.append(f"| steps over {BUDGET_MS:.0f} ms (%) | {s.over_budget_pct:.1f} |")
    return "\n".join(lines) + "\n"


def _episodes_text(n: float) -> str:
    if np.isnan(n):
        return "-"
    return "never" if np.isinf(n) else f"{int(n):,}"


def _episodes_json(n: float) -> int | str | None:
    return None if np.isnan(n) else "never" if np.isinf(n) else int(n)


def read_sim_columns(path: Path) -> tuple[str, EpisodeColumns, dict]:
    """(row name, episode columns, the file's attributes) of an ``occplan.sim`` file, checked."""
    row, columns, ragged, attrs = read_sim(path)
    return row, columns_of_record(columns, ragged), attrs


def closed_loop_report(files: Sequence[Path], baseline: str = "OL") -> tuple[str, dict]:
    """The closed-loop table of several ``occplan.sim`` files (one row each, the same episodes):
    every row's figures, and each row minus ``baseline`` per episode (Markdown, JSON)."""
    rows = {}
    town = None
    for p in files:
        row, cols, attrs = read_sim_columns(p)
        if row in rows:
            raise InputError(p, f"is a second run of the row {row!r}")
        params = json.loads(attrs.get("params", "{}")) if isinstance(attrs.get("params"), str) else {}
        town = params.get("town", town)
        rows[row] = cols
    if baseline not in rows:
        raise InputError(Path(files[0]), f"the runs have no row {baseline!r} to compare with (rows: {list(rows)})")
    summaries = {r: summarise(c, budget_ms=BUDGET_MS) for r, c in rows.items()}
    paired = {r: paired_difference(rows[baseline], c) for r, c in rows.items() if r != baseline}
    figures = sim_figures()
    head = "| row | episodes | " + " | ".join(name for _, name, _ in figures) + " | step median / p95 (ms) |"
    lines = [head, "|" + "---|" * (len(figures) + 3)]
    for r, s in summaries.items():
        total = s.latency_ms.get("total")
        lat = f"{total.median:.0f} / {total.p95:.0f}" if total else "N/A"
        cells = " | ".join(_figure_text(k, s.figures[k]) for k, _, _ in figures)
        lines.append(f"| {r} | {s.episodes} | {cells} | {lat} |")
    lines += ["", f"Paired differences, row minus {baseline} on the same episodes (95 % interval; bold where it "
              "excludes 0):", "", "| row | " + " | ".join(name for _, name, _ in figures) + " |",
              "|" + "---|" * (len(figures) + 1)]  # fmt: skip
    for r, d in paired.items():
        cells = " | ".join(
            value_interval(d[k].diff.value, d[k].diff.low, d[k].diff.high, 2 if k == "collisions_per_km" else 1,
                           bold=True) for k, _, _ in figures
        )  # fmt: skip
        lines.append(f"| {r} | {cells} |")
    lines += ["", f"Episodes each paired comparison with {baseline} would need to be decided, were the observed "
              "difference the true one (interval half-width falling as 1/sqrt(n); non-inferiority against the "
              "margin for collisions and the non-compliant share; - where no episode differed, never where "
              "the difference is 0 or past the margin):", "",
              "| row | " + " | ".join(name for _, name, _ in figures) + " |",
              "|" + "---|" * (len(figures) + 1)]  # fmt: skip
    needed = {r: {k: episodes_to_decide(d[k], MARGINS.get(k)) for k, _, _ in figures} for r, d in paired.items()}
    for r, need in needed.items():
        lines.append(f"| {r} | " + " | ".join(_episodes_text(need[k]) for k, _, _ in figures) + " |")
    outcome_names = list(next(iter(summaries.values())).outcomes)
    lines += ["", "Outcomes (episodes):", "", "| row | " + " | ".join(outcome_names) + " |",
              "|" + "---|" * (len(outcome_names) + 1)]  # fmt: skip
    lines += [f"| {r} | " + " | ".join(str(s.outcomes[o]) for o in outcome_names) + " |" for r, s in summaries.items()]
    lines += ["", "Latency per stage, median / p95 (ms):", "", "| row | " + " | ".join(STEP_STAGES) + " |",
              "|" + "---|" * (len(STEP_STAGES) + 1)]  # fmt: skip
    for r, s in summaries.items():
        lines.append(f"| {r} | " + " | ".join(f"{v.median:.1f} / {v.p95:.1f}" for v in s.latency_ms.values()) + " |")
    data = {"town": town, "baseline": baseline, "margins": MARGINS,
            "rows": {r: s.as_json() for r, s in summaries.items()},
            "paired": {r: {k: v.as_json() for k, v in d.items()} for r, d in paired.items()},
            "episodes_to_decide": {r: {k: _episodes_json(v) for k, v in need.items()}
                                   for r, need in needed.items()}}  # fmt: skip
    return "\n".join(lines) + "\n", data


def non_inferior(paired: dict, key: str) -> bool:
    """Whether a row is non-inferior to the baseline on ``key``: its one-sided 95 % upper bound
    of ``row - baseline`` within the margin of :data:`MARGINS`."""
    return bool(np.isfinite(paired[key].upper_95) and paired[key].upper_95 <= MARGINS[key])
