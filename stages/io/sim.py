"""``occplan.sim`` artifacts (``occplan sim``): per closed-loop episode, how it ended, the car's
trail, every step's timings, plan status and safety, and the turns it reached. Datasets are
declared in :mod:`stages.io.schemas` (rows are episodes)."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from stages.errors import InputError
from stages.geometry import BevGeometry
from stages.io import artifacts as A
from stages.planning.hybrid_astar import STATUSES
from stages.sim.loop import OUTCOMES, EpisodeResult
from stages.sim.metrics import EpisodeColumns, driving_score

#: How a turn is stored: -1 right, +1 left.
TURN_CODE = {"left": 1.0, "right": -1.0}


def write_sim(
    out: Path, results: Sequence[EpisodeResult], *, params: Mapping[str, Any], inputs: Sequence[Mapping[str, str]],
    geometry: BevGeometry, summary_json: str, row: str, force: bool,
) -> None:  # fmt: skip
    """Write one row's episodes and its summary."""
    with A.create_artifact(out, "occplan.sim", stage="sim", params=params, inputs=inputs, geometry=geometry,
                           force=force) as f:  # fmt: skip
        f.attrs["summary"] = summary_json
        f.attrs["row"] = row
        f.attrs["outcome_names"] = json.dumps(list(OUTCOMES))
        f.attrs["status_names"] = json.dumps(list(STATUSES))
        cols = {
            "episode": np.array([r.seed for r in results], np.int64),
            "outcome": np.array([OUTCOMES.index(r.outcome) for r in results], np.uint8),
            "route_completion": np.array([r.route_completion for r in results], np.float32),
            "route_length_m": np.array([r.route_length_m for r in results], np.float32),
            "time_s": np.array([r.time_s for r in results], np.float32),
            "distance_m": np.array([r.distance_m for r in results], np.float32),
            "noncompliant_m": np.array([r.noncompliant_m for r in results], np.float32),
            "collision_label": np.array([r.collision_label for r in results], np.uint8),
            "driving_score": np.array(
                [driving_score(r.route_completion, r.distance_m, r.noncompliant_m, r.collision_label) for r in results],
                np.float32,
            ),  # fmt: skip
        }
        for name, v in cols.items():
            A.create_checked_dataset(f, name, v)
        A.write_ragged(f, "trail", [r.trail.astype(np.float64) for r in results])
        A.write_ragged(f, "step_ms", [r.step_ms.astype(np.float32) for r in results])
        A.write_ragged(f, "step_status", [np.array([STATUSES.index(s) for s in r.step_status], np.uint8)
                                          for r in results])  # fmt: skip
        A.write_ragged(f, "step_reused", [r.step_reused.astype(np.uint8) for r in results])
        A.write_ragged(f, "step_safe", [r.step_safe.astype(np.uint8) for r in results])
        A.write_ragged(f, "turns", [np.array([(TURN_CODE[t], c, float(took)) for t, c, took in r.turns],
                                             np.float32).reshape(-1, 3) for r in results])  # fmt: skip


def read_sim(path: Path) -> tuple[str, EpisodeColumns, dict]:
    """(row name, episode columns, the file's attributes) of an ``occplan.sim`` file, checked."""
    with A.open_checked(path, "occplan.sim") as f:
        try:
            outcomes = json.loads(f.attrs["outcome_names"])
        except (KeyError, ValueError, TypeError):
            raise InputError(path, "is damaged: its outcome_names attribute is not valid JSON") from None
        if outcomes != list(OUTCOMES):
            raise InputError(path, f"names the outcomes {outcomes}, this occplan knows {list(OUTCOMES)}")
        turns = A.read_ragged(f, "turns")
        turn_episode = (
            np.concatenate([np.full(len(t), k, np.int64) for k, t in enumerate(turns)])
            if turns
            else np.zeros(0, np.int64)
        )
        allt = np.concatenate(turns) if turns else np.zeros((0, 3), np.float32)
        steps = A.read_ragged(f, "step_ms")
        real = lambda name: f[name][...].astype(np.float64)  # noqa: E731
        cols = EpisodeColumns(
            seed=f["episode"][...].astype(np.int64), outcome=f["outcome"][...], completion=real("route_completion"),
            distance_m=real("distance_m"), noncompliant_m=real("noncompliant_m"), time_s=real("time_s"),
            collision_label=f["collision_label"][...], driving_score=real("driving_score"),
            turn_episode=turn_episode, turn_commit_m=allt[:, 1].astype(np.float64), turn_took=allt[:, 2] > 0.5,
            step_ms=np.concatenate(steps).astype(np.float64) if steps else np.zeros((0, 7)),
        )  # fmt: skip
        if np.any(cols.outcome >= len(OUTCOMES)):
            raise InputError(path, "is damaged: an outcome index is out of range")
        return str(f.attrs.get("row", "")), cols, dict(f.attrs)
