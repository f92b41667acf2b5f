"""``occplan.calibration`` artifacts (``occplan calibrate``): a model's risk calibration, fitted on val.

Attributes: ``calibration`` (the :class:`~stages.planning.risk.RiskCalibration` as JSON, what the
planner reads), ``model`` (the maps' row), ``report`` (JSON: boxes, box ECE before and after,
share of boxes off road). Datasets (declared in :mod:`stages.io.schemas`): per band of distance
to the scan its temperature, pixel count and ECE before and after; the box map's knots.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from stages.errors import InputError
from stages.io import artifacts as A
from stages.planning.calibrate import CalibrationReport
from stages.planning.risk import RiskCalibration


def write_calibration(out: Path, cal: RiskCalibration, report: CalibrationReport, *, model: str,
                      params: dict[str, Any], inputs: list[dict[str, str]], force: bool) -> None:  # fmt: skip
    with A.create_artifact(out, "occplan.calibration", stage="calibrate", params=params, inputs=inputs,
                           force=force) as f:  # fmt: skip
        f.attrs["calibration"] = cal.to_json()
        f.attrs["model"] = model
        f.attrs["report"] = json.dumps(asdict(report))
        cols = {"band_temperature": np.asarray(cal.band_temperatures, np.float64),
                "band_pixels": np.asarray(report.band_pixels, np.int64),
                "band_ece_before": np.asarray(report.band_ece_before, np.float64),
                "band_ece_after": np.asarray(report.band_ece_after, np.float64),
                "box_x": np.asarray(cal.box_x, np.float64), "box_y": np.asarray(cal.box_y, np.float64)}  # fmt: skip
        for k, v in cols.items():
            A.create_checked_dataset(f, k, v)


def read_calibration(path: str | Path) -> tuple[RiskCalibration, str]:
    """(calibration, model row) of an ``occplan.calibration`` file; one clear line when it is not one."""
    path = Path(path)
    with A.open_checked(path, "occplan.calibration") as f:
        try:
            cal = RiskCalibration.from_json(str(f.attrs["calibration"]))
        except (KeyError, ValueError, TypeError):
            raise InputError(path, "is damaged: its calibration attribute is not a risk calibration") from None
        return cal, str(f.attrs.get("model", ""))
