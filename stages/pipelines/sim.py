"""``occplan sim``: one row (a map layer and a planner mode) driven through a town's episodes,
written as ``occplan.sim`` with its summary (``OUT.md``, ``OUT.json``); and the closed-loop table
of several rows driven on the same episodes (:func:`closed_loop_report`)."""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace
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
from stages.planning.online import DriveConfig, OnlinePlanner, Predictor, StepPlanner
from stages.sim.episode import make_episode
from stages.sim.loop import STEP_STAGES, EpisodeResult, SimConfig, latency_steps_of, run_episode, world_planner
from stages.sim.metrics import (
    INFRACTIONS,
    EpisodeColumns,
    SimFigures,
    columns_of_record,
    episode_columns,
    episodes_to_decide,
    merge_columns,
    paired_difference,
    restrict_turns,
    sim_figures,
    sim_record,
    summarise,
    turn_keys,
)
from stages.sim.sensor import SimSensor
from stages.sim.vehicle import VehicleConfig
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


#: Scored runs start here: the seeds below were the ones the rules were traced and tuned on
#: (episodes 8, 17, 23, 24, 27 of seeds 0-39, docs/sim.md), so they are never reported.
FIRST_SCORED_SEED = 1000
#: The references driven in the loop (docs/sim.md, "Rows"): the straight-ahead car, and the
#: reference planner modes of the tables (:mod:`stages.planning.reference`), planned on the scan.
REFERENCES = ("straight", "optimistic", "map-blind")


def episode_seeds(episodes: int, first_seed: int = FIRST_SCORED_SEED, shard: tuple[int, int] = (1, 1)) -> list[int]:
    """The seeds of a run's episodes (the same for every row); with ``shard`` (K, N), the K-th
    (1-based) of N disjoint sets of them, every N-th from the K-th: their union is the run."""
    k, n = shard
    if not 1 <= k <= n:
        raise ValueError(f"a shard is K/N with 1 <= K <= N, not {k}/{n}")
    return list(range(first_seed, first_seed + episodes))[k - 1 :: n]


def parse_shard(text: str) -> tuple[int, int]:
    """``"K/N"`` -> (K, N), 1 <= K <= N; ValueError naming what is wrong."""
    try:
        k, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise ValueError(f"a shard is K/N (e.g. 2/4), not {text!r}") from None
    if not 1 <= k <= n:
        raise ValueError(f"a shard is K/N with 1 <= K <= N, not {text!r}")
    return k, n


#: The p95 of the car's compute per step (inpaint + skeleton + plan, ms) per (layer, mode), from
#: ``bench/sim_bench.py`` run alone on this 2-core machine with the released Ours (its
#: "think p95" column; docs/benchmarks.md): a row's default latency, in whole periods
#: (:func:`~stages.sim.loop.latency_steps_of`). A fill costs what the scan's planning does.
#: Measured at 484eb17 on seeds 1000-1001 of town 9: every row within one 100 ms period.
ROW_COMPUTE_P95_MS: dict[tuple[str, str], float] = {
    ("lidar", "argmax"): 15.7, ("lidar", "risk"): 18.1, ("gt", "argmax"): 23.2,
    ("pred", "argmax"): 56.1, ("pred", "risk"): 61.9,
}  # fmt: skip


def default_latency_ms(cfg: DriveConfig, model_file: Path | None, reference: str | None = None) -> float:
    """A row's default latency (ms): its p95 compute (:data:`ROW_COMPUTE_P95_MS`); the
    reference planner modes plan the scan's way, the straight-ahead reference computes nothing."""
    if reference == "straight":
        return 0.0
    layer = "pred" if model_file is not None else ("lidar" if cfg.layer == "pred" else cfg.layer)
    mode = "risk" if mode_spec(cfg.mode).takes_calibration else "argmax"  # the reference modes plan as argmax
    return ROW_COMPUTE_P95_MS.get((layer, mode), ROW_COMPUTE_P95_MS[("lidar", "argmax")])


def sim_config(cfg: DriveConfig, model_file: Path | None, *, latency_ms: float | None = None,
               cruise_m_s: float | None = None, reference: str | None = None,
               scan_memory_s: float = 0.0) -> SimConfig:  # fmt: skip
    """The loop's rules for a row: its latency (``latency_ms``, else :func:`default_latency_ms`)
    in whole periods, the car's cruise (``cruise_m_s``, else the car's) and the scan memory."""
    base = SimConfig()
    ms = default_latency_ms(cfg, model_file, reference) if latency_ms is None else latency_ms
    vehicle = base.vehicle if cruise_m_s is None else replace(base.vehicle, cruise_m_s=cruise_m_s)
    return replace(base, latency_steps=latency_steps_of(ms, base.hz), vehicle=vehicle, scan_memory_s=scan_memory_s)


def row_name(cfg: DriveConfig, model_row: str, reference: str | None, cruise_m_s: float) -> str:
    """The row's name in the tables: the model's (or fill's) name, OL or GT, with the planner
    mode's label; a reference's own name; a cruise other than the car's, as "at V m/s"."""
    from stages.planning.reference import REFERENCE_ROWS

    if reference == "straight":
        return "Straight ahead"
    by_mode = {mode: row for row, mode in REFERENCE_ROWS.items()}
    if cfg.mode in by_mode:
        row = by_mode[cfg.mode]
    else:
        row = model_row or {"lidar": "OL", "gt": "GT"}[cfg.layer]
        label = mode_spec(cfg.mode).label
        if label:
            row += f" ({label})"
    if cruise_m_s != VehicleConfig().cruise_m_s:
        row += f" at {cruise_m_s:g} m/s"
    return row


def sim_file(
    out: Path, *, town: int, cfg: DriveConfig, episodes: int, first_seed: int = FIRST_SCORED_SEED,
    shard: tuple[int, int] = (1, 1), reference: str | None = None, model_file: Path | None = None,
    fill: str | None = None, calibration_file: Path | None = None, geom: BevGeometry | None = None,
    sim: SimConfig | None = None,
    route_length_m: float = ROUTE_LENGTH_M, device: str = "cpu", video: Path | None = None, video_episode: int = 0,
    force: bool = False, progress: Callable[[int, int], None] | None = None, workers: int = 1,
    route_progress: Callable[[int, int], None] | None = None,
) -> SimRun:  # fmt: skip
    """Drive ``episodes`` episodes of sequence ``town``'s town with the planner ``cfg`` (or the
    ``reference`` of :data:`REFERENCES`) and write them; with ``shard`` (K, N) only the K-th of N
    disjoint sets of those episodes (:func:`episode_seeds`; ``sim-report`` merges the shards).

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
    if reference is not None and reference not in REFERENCES:
        raise ValueError(f"reference must be one of {REFERENCES}")
    if reference in ("optimistic", "map-blind"):
        cfg = replace(cfg, layer="lidar", mode=reference)
    cfg = world_planner(cfg, geom)
    sim = sim or SimConfig()
    row = row_name(cfg, row, reference, sim.vehicle.cruise_m_s)
    spec = sequence_spec(town)
    sensor = SimSensor.of(spec)
    # The episodes first (a fraction of a second): a route too short for its junctions fails here.
    seeds = episode_seeds(episodes, first_seed, shard)
    if not seeds:
        raise ValueError(f"shard {shard[0]}/{shard[1]} of {episodes} episodes has none")
    drawn = [make_episode(sensor.town, seed, length_m=route_length_m) for seed in seeds]
    raster = SceneRaster.of(sensor.town.scene)
    planner = step_planner(cfg, geom, predictor, reference)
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
                                sim, route_length_m, device, reference)  # fmt: skip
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
                  "shard": f"{shard[0]}/{shard[1]}", "reference": reference or "",
                  "route_length_m": route_length_m, "fill": fill or "", "warm_start": cfg.warm_start,
                  "obstacle_margin_m": cfg.planner.obstacle_margin_m,
                  "sim": json.dumps(_sim_params(sim))}  # fmt: skip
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


def step_planner(cfg: DriveConfig, geom: BevGeometry, predictor: Predictor | None,
                 reference: str | None = None) -> StepPlanner:  # fmt: skip
    """What a row drives: the reference of :data:`REFERENCES`, else the online planner of ``cfg``."""
    if reference == "straight":
        from stages.sim.scripted import StraightAhead

        return StraightAhead(geom)
    return OnlinePlanner(cfg, geom, predictor)


def _run_claimed(
    seeds: list[int], town: int, cfg: DriveConfig, model_file: Path | None, fill: str | None, geom: BevGeometry,
    sim: SimConfig | None, route_length_m: float, device: str, reference: str | None,
) -> list[EpisodeResult]:  # fmt: skip
    """A worker's episodes: its own town, rasters and model, then ``seeds[i]`` for each index it
    claims until none is left."""
    assert _claim is not None
    predictor, _, geom = row_predictor(model_file, fill, geom, device)
    sensor = SimSensor.of(sequence_spec(town))
    raster = SceneRaster.of(sensor.town.scene)
    planner = step_planner(cfg, geom, predictor, reference)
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
    parts: dict[str, list[tuple[Path, EpisodeColumns, dict]]] = {}
    town = None
    for p in files:
        row, cols, attrs = read_sim_columns(p)
        params = json.loads(attrs.get("params", "{}")) if isinstance(attrs.get("params"), str) else {}
        town = params.get("town", town)
        parts.setdefault(row, []).append((p, cols, params))
    rows = {row: _merged_row(row, shards) for row, shards in parts.items()}
    if baseline not in rows:
        raise InputError(Path(files[0]), f"the runs have no row {baseline!r} to compare with (rows: {list(rows)})")
    # Each row's commitment over the turns every row reached (paired differences: over the turns
    # both rows reached), not over whichever turns each survived to.
    common = set.intersection(*(turn_keys(c) for c in rows.values()))
    summaries = {r: summarise(restrict_turns(c, common), budget_ms=BUDGET_MS) for r, c in rows.items()}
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
    lines += ["", "Infractions per km by kind (events over the kilometres each row drove; off-road: runs of the box "
              "more than 0.3 m past the road), and the share of reached turns left along the exit:", "",
              "| row | km | " + " | ".join(INFRACTIONS) + " | left along the exit (%) |",
              "|" + "---|" * (len(INFRACTIONS) + 3)]  # fmt: skip
    infractions = {}
    for r, c in rows.items():
        km = float(c.distance_m.sum()) / 1000.0
        per_km = {k: float(c.infractions(k).sum()) / km if km > 0 else float("nan") for k in INFRACTIONS}
        infractions[r] = {"km": km, **per_km}
        cells = " | ".join(f"{per_km[k]:.2f}" for k in INFRACTIONS)
        lines.append(f"| {r} | {km:.2f} | {cells} | {summaries[r].took_exit_pct:.0f} |")
    outcome_names = list(next(iter(summaries.values())).outcomes)
    lines += ["", "Outcomes (episodes):", "", "| row | " + " | ".join(outcome_names) + " |",
              "|" + "---|" * (len(outcome_names) + 1)]  # fmt: skip
    lines += [f"| {r} | " + " | ".join(str(s.outcomes[o]) for o in outcome_names) + " |" for r, s in summaries.items()]
    lines += ["", "Latency per stage, median / p95 (ms):", "", "| row | " + " | ".join(STEP_STAGES) + " |",
              "|" + "---|" * (len(STEP_STAGES) + 1)]  # fmt: skip
    for r, s in summaries.items():
        lines.append(f"| {r} | " + " | ".join(f"{v.median:.1f} / {v.p95:.1f}" for v in s.latency_ms.values()) + " |")
    data = {"town": town, "baseline": baseline, "margins": MARGINS, "infractions_per_km": infractions,
            "rows": {r: s.as_json() for r, s in summaries.items()},
            "paired": {r: {k: v.as_json() for k, v in d.items()} for r, d in paired.items()},
            "episodes_to_decide": {r: {k: _episodes_json(v) for k, v in need.items()}
                                   for r, need in needed.items()}}  # fmt: skip
    return "\n".join(lines) + "\n", data


def _merged_row(row: str, shards: list[tuple[Path, EpisodeColumns, dict]]) -> EpisodeColumns:
    """One row from its files: one run, or the shards of one (``sim --shard K/N``), which must
    agree on everything but the shard and share no episode."""
    if len(shards) == 1:
        return shards[0][1]
    first_path, _, first = shards[0]
    same = {k: v for k, v in first.items() if k != "shard"}
    for path, _, params in shards[1:]:
        if {k: v for k, v in params.items() if k != "shard"} != same or params.get("shard") == first.get("shard"):
            raise InputError(path, f"is a second run of the row {row!r} (not another shard of {first_path.name}: "
                             "the same shard, or other settings)")  # fmt: skip
    try:
        return merge_columns([c for _, c, _ in shards])
    except ValueError as err:
        raise InputError(shards[-1][0], f"{err} of the row {row!r}") from None


def non_inferior(paired: dict, key: str) -> bool:
    """Whether a row is non-inferior to the baseline on ``key``: its one-sided 95 % upper bound
    of ``row - baseline`` within the margin of :data:`MARGINS`."""
    return bool(np.isfinite(paired[key].upper_95) and paired[key].upper_95 <= MARGINS[key])
