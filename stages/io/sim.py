"""``occplan.sim`` artifacts (``occplan sim``): per closed-loop episode, how it ended, the car's
trail, every step's timings, plan status and safety, and the turns it reached. Datasets are
declared in :mod:`stages.io.schemas` (rows are episodes).

This module reads and writes columns; what they mean (the driving score, the summaries) is
computed above it (:mod:`stages.sim.metrics`), never while a file is written.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from stages.core.codes import OUTCOMES, STATUSES
from stages.core.errors import InputError
from stages.core.geometry import BevGeometry
from stages.io import artifacts as A

#: Per-episode datasets, in the order they are written.
EPISODE_COLUMNS = ("episode", "outcome", "route_completion", "route_length_m", "time_s", "distance_m",
                   "noncompliant_m", "collision_label", "driving_score")  # fmt: skip
#: Ragged datasets: one array per episode.
RAGGED_COLUMNS = ("trail", "step_ms", "step_status", "step_reused", "step_safe", "step_depth_m",
                  "step_first_violation_m", "turns")  # fmt: skip


def write_sim(
    out: Path, columns: Mapping[str, np.ndarray], ragged: Mapping[str, Sequence[np.ndarray]], *,
    params: Mapping[str, Any], inputs: Sequence[Mapping[str, str]], geometry: BevGeometry, summary_json: str,
    row: str, force: bool,
) -> None:  # fmt: skip
    """Write one row's episode ``columns`` (:data:`EPISODE_COLUMNS`, each (E,)) and ``ragged``
    per-episode arrays (:data:`RAGGED_COLUMNS`, E arrays each) with its summary."""
    with A.create_artifact(out, "occplan.sim", stage="sim", params=params, inputs=inputs, geometry=geometry,
                           force=force) as f:  # fmt: skip
        f.attrs["summary"] = summary_json
        f.attrs["row"] = row
        f.attrs["outcome_names"] = json.dumps(list(OUTCOMES))
        f.attrs["status_names"] = json.dumps(list(STATUSES))
        for name in EPISODE_COLUMNS:
            A.create_checked_dataset(f, name, np.asarray(columns[name]))
        for name in RAGGED_COLUMNS:
            A.write_ragged(f, name, list(ragged[name]))


def read_sim(path: Path) -> tuple[str, dict[str, np.ndarray], dict[str, list[np.ndarray]], dict]:
    """(row name, episode columns, ragged columns, the file's attributes) of an ``occplan.sim``
    file, checked: the names of :data:`EPISODE_COLUMNS`, and of the ragged ``turns``, ``step_ms``,
    ``step_status``, ``step_depth_m`` and ``step_first_violation_m``."""
    with A.open_checked(path, "occplan.sim") as f:
        try:
            outcomes = json.loads(f.attrs["outcome_names"])
        except (KeyError, ValueError, TypeError):
            raise InputError(path, "is damaged: its outcome_names attribute is not valid JSON") from None
        if outcomes != list(OUTCOMES):
            raise InputError(path, f"names the outcomes {outcomes}, this occplan knows {list(OUTCOMES)}")
        columns = {name: f[name][...] for name in EPISODE_COLUMNS}
        ragged = {name: A.read_ragged(f, name) for name in ("turns", "step_ms", "step_status", "step_depth_m",
                                                            "step_first_violation_m")}  # fmt: skip
        if np.any(columns["outcome"] >= len(OUTCOMES)):
            raise InputError(path, "is damaged: an outcome index is out of range")
        return str(f.attrs.get("row", "")), columns, ragged, dict(f.attrs)
