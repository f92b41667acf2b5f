"""``occplan.drive`` artifacts (``occplan drive``): per frame of a log replay, the plan, its
status, whether it was reused, the stage timings, its safety and whether it took the turn.
Datasets are declared in :mod:`stages.io.schemas`."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from stages.core.errors import InputError
from stages.core.geometry import BevGeometry
from stages.io import artifacts as A


def write_drive(
    out: Path, *, params: Mapping[str, Any], frames_file: Path, frames_sha: str, geometry: BevGeometry, force: bool,
    summary_json: str, status_names: list[str], turn_entry_s_m: Mapping[int, float], paths: list[np.ndarray],
    columns: Mapping[str, np.ndarray],
) -> None:  # fmt: skip
    """Write a drive: its provenance and summary, the plans (ragged) and the per-frame columns."""
    with A.create_artifact(out, "occplan.drive", stage="drive", params=params, inputs=[A.input_record(frames_file)],
                           geometry=geometry, force=force) as f:  # fmt: skip
        f.attrs["summary"] = summary_json
        f.attrs["frames_sha256"] = frames_sha
        f.attrs["source_file"] = str(frames_file)
        f.attrs["status_names"] = json.dumps(status_names)
        f.attrs["turn_entry_s_m"] = json.dumps({str(k): v for k, v in turn_entry_s_m.items()})
        A.write_ragged(f, "path", paths)
        for name, v in columns.items():
            A.create_checked_dataset(f, name, v)


def read_drive(path: Path, names: tuple[str, ...]) -> tuple[dict[str, np.ndarray], dict[int, float]]:
    """The per-frame columns ``names`` of a drive file and its turns' entry positions (m), checked."""
    with A.open_checked(path, "occplan.drive") as f:
        try:
            turns = {int(k): float(v) for k, v in json.loads(f.attrs["turn_entry_s_m"]).items()}
        except (ValueError, TypeError, AttributeError):
            raise InputError(path, "is damaged: its turn_entry_s_m attribute is not valid JSON") from None
        return {k: f[k][...] for k in names}, turns
