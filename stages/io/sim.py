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

from stages.core import labels as L
from stages.core.codes import OUTCOMES, STATUSES
from stages.core.errors import InputError
from stages.core.geometry import BevGeometry
from stages.io import artifacts as A

#: Per-episode datasets, in the order they are written.
EPISODE_COLUMNS = ("episode", "outcome", "route_completion", "route_length_m", "time_s", "distance_m",
                   "noncompliant_m", "collision_label", "driving_score", "nuplan_score", "comfortable",
                   "max_offroad_m", "offroad_events", "progress_m", "expert_progress_m",
                   "straight_speed_m_s")  # fmt: skip
#: Ragged datasets: one array per episode.
RAGGED_COLUMNS = ("trail", "step_ms", "step_status", "step_reused", "step_safe", "step_depth_m",
                  "step_first_violation_m", "turns", "step_ttc_s")  # fmt: skip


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
                                                            "step_first_violation_m", "step_ttc_s")}  # fmt: skip
        row = f.attrs.get("row", "")
        if not isinstance(row, str):
            raise InputError(path, "is damaged: its row attribute is not a row name")
        check_sim_values(path, columns, ragged)
        return row, columns, ragged, dict(f.attrs)


#: Collision labels an episode can record: none (0) or a KITTI-360 id of the label table.
_KNOWN_IDS = np.zeros(256, bool)
_KNOWN_IDS[[lab.id for lab in L.LABELS]] = True


def check_sim_values(path: Path, columns: Mapping[str, np.ndarray], ragged: Mapping[str, Sequence[np.ndarray]]) -> None:
    """InputError naming the file and the dataset when a closed-loop file's values are not an
    episode's: outcomes known, episode seeds unique, route completion and driving score in
    [0, 1], times, lengths and distances finite and not negative (the non-compliant distance no
    more than the distance), collision labels 0 or ids of the label table, turns +1 / -1 with a
    commitment finite and not negative, step statuses known."""

    def bad(name: str, what: str) -> InputError:
        return InputError(path, f"is not a closed-loop run: its {name} dataset has values {what}")

    if np.any(columns["outcome"] >= len(OUTCOMES)):
        raise bad("outcome", "outside outcome_names")
    if len(np.unique(columns["episode"])) != len(columns["episode"]):
        raise bad("episode", "repeated (an episode seed twice)")
    for name in ("route_completion", "driving_score", "nuplan_score"):
        v = np.asarray(columns[name], np.float64)
        if not (np.all(np.isfinite(v)) and np.all((v >= 0) & (v <= 1))):
            raise bad(name, "outside [0, 1]")
    for name in (
        "route_length_m",
        "time_s",
        "distance_m",
        "noncompliant_m",
        "max_offroad_m",
        "offroad_events",
        "progress_m",
        "expert_progress_m",
    ):
        v = np.asarray(columns[name], np.float64)
        if not (np.all(np.isfinite(v)) and np.all(v >= 0)):
            raise bad(name, "not finite or below 0")
    if np.any(np.asarray(columns["noncompliant_m"], np.float64) > np.asarray(columns["distance_m"], np.float64) + 1e-3):
        raise bad("noncompliant_m", "longer than the distance driven")
    if not np.all(np.isin(columns["comfortable"], (0, 1))):
        raise bad("comfortable", "other than 0 / 1")
    if not np.all(_KNOWN_IDS[np.asarray(columns["collision_label"], np.uint8)]):
        raise bad("collision_label", "naming no class of the label table")
    for k, t in enumerate(ragged["turns"]):
        t = np.asarray(t, np.float64).reshape(-1, 4)
        if not (np.all(np.isin(t[:, 0], (-1.0, 1.0))) and np.all(np.isfinite(t[:, 1])) and np.all(t[:, 1] >= 0)
                and np.all(np.isin(t[:, 2], (0.0, 1.0))) and np.all(t[:, 3] >= 0)
                and np.all(t[:, 3] == np.round(t[:, 3]))):  # fmt: skip
            raise bad("turns", f"(episode row {k}) other than (turn +1 / -1, commitment >= 0 m, took 0 / 1, "
                      "instruction index >= 0)")  # fmt: skip
    for k, s in enumerate(ragged["step_status"]):
        if len(s) and int(np.max(s)) >= len(STATUSES):
            raise bad("step_status", f"(episode row {k}) outside status_names")
