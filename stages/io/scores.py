"""``occplan.scores`` artifacts (``occplan score``): the per-frame value of every metric for every
row, the frame columns the intervals resample by, and the tables as JSON attributes. Datasets are
declared in :mod:`stages.io.schemas`."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from stages.io import artifacts as A


def write_scores(
    path: Path, *, params: Mapping[str, Any], inputs: list[dict[str, str]], force: bool, json_attrs: Mapping[str, str],
    columns: Mapping[str, np.ndarray], rows: Mapping[str, Mapping[str, np.ndarray]],
) -> None:  # fmt: skip
    """``columns``: per-frame columns (frame, group, turn id, subset, cluster); ``rows``: per row,
    its per-frame arrays (``ok``, ``present`` and every metric's values), in ``rows/<row>/``."""
    with A.create_artifact(path, "occplan.scores", stage="score", params=params, inputs=inputs, force=force) as f:
        for key, text in json_attrs.items():
            f.attrs[key] = text
        for key, col in columns.items():
            A.create_checked_dataset(f, key, col)
        for name, values in rows.items():
            g = f.create_group(f"rows/{name}")
            for k, v in values.items():
                A.create_checked_dataset(g, k, v)
