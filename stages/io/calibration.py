"""``occplan.calibration`` artifacts (``occplan calibrate``): a model's risk calibration, fitted on val;
``occplan.reliability`` artifacts (``occplan reliability``): how calibrated a model is on other frames.

Attributes: ``calibration`` (the :class:`~stages.core.calibration.RiskCalibration` as JSON, what the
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

from stages.core.calibration import (
    CalibrationCheck,
    CalibrationReport,
    Reliability,
    RiskCalibration,
    calibration_problems,
)
from stages.core.errors import InputError
from stages.io import artifacts as A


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
    """(calibration, model row) of an ``occplan.calibration`` file; one clear line when it is not one.

    The numbers are read from the checked datasets (``band_temperature``, ``box_x``, ``box_y``),
    refused when they are not a calibration (:func:`~stages.core.calibration.calibration_problems`)
    or when the ``calibration`` attribute says other numbers; the model is the file's ``model``."""
    path = Path(path)
    with A.open_checked(path, "occplan.calibration") as f:
        try:
            said = RiskCalibration.from_json(str(f.attrs["calibration"]))
        except (KeyError, ValueError, TypeError):
            raise InputError(path, "is damaged: its calibration attribute is not a risk calibration") from None
        model = f.attrs.get("model", "")
        if not isinstance(model, str):
            raise InputError(path, "is damaged: its model attribute is not a row name")
        numbers = {k: tuple(float(v) for v in np.asarray(f[k][()], np.float64).ravel())
                   for k in ("band_temperature", "box_x", "box_y")}  # fmt: skip
    cal = RiskCalibration(numbers["band_temperature"], numbers["box_x"], numbers["box_y"], said.fitted_on, model)
    problems = calibration_problems(cal)
    if problems:
        raise InputError(path, f"is not a usable calibration: it {problems[0]}")
    if (said.band_temperatures, said.box_x, said.box_y) != (cal.band_temperatures, cal.box_x, cal.box_y):
        raise InputError(path, "is damaged: its calibration attribute and its datasets say other numbers")
    return cal, model


#: The reliability diagrams of an ``occplan.reliability`` file, by dataset prefix.
DIAGRAMS = ("pixel_raw", "pixel_calibrated", "box_raw", "box_calibrated")


def write_reliability(out: Path, check: CalibrationCheck, *, model: str, calibrated_on: str, params: dict[str, Any],
                      inputs: list[dict[str, str]], force: bool) -> None:  # fmt: skip
    """Write ``check`` (docs/artifacts.md, ``occplan.reliability``)."""
    summary = {"model": model, "calibrated_on": calibrated_on, "boxes": check.boxes,
               "box_off_road_pct": check.box_off_road_pct, "band_pixels": list(check.band_pixels),
               "band_ece_raw": list(check.band_ece_raw), "band_ece_calibrated": list(check.band_ece_calibrated),
               **{f"{d}_ece": getattr(check, d).ece for d in DIAGRAMS}}  # fmt: skip
    with A.create_artifact(out, "occplan.reliability", stage="reliability", params=params, inputs=inputs,
                           force=force) as f:  # fmt: skip
        f.attrs["model"] = model
        f.attrs["summary"] = json.dumps(summary)
        A.create_checked_dataset(f, "band_pixels", np.asarray(check.band_pixels, np.int64))
        A.create_checked_dataset(f, "band_ece_raw", np.asarray(check.band_ece_raw, np.float64))
        A.create_checked_dataset(f, "band_ece_calibrated", np.asarray(check.band_ece_calibrated, np.float64))
        for d in DIAGRAMS:
            rel: Reliability = getattr(check, d)
            A.create_checked_dataset(f, f"{d}_mean_prob", np.asarray(rel.mean_prob, np.float64))
            A.create_checked_dataset(f, f"{d}_frequency", np.asarray(rel.frequency, np.float64))
            A.create_checked_dataset(f, f"{d}_count", np.asarray(rel.count, np.int64))


def read_reliability(path: str | Path) -> tuple[CalibrationCheck, dict[str, Any]]:
    """(the check, its summary) of an ``occplan.reliability`` file; one clear line when it is not one."""
    path = Path(path)
    with A.open_checked(path, "occplan.reliability") as f:
        try:
            summary = json.loads(str(f.attrs["summary"]))
        except (KeyError, ValueError):
            raise InputError(path, "is damaged: its summary attribute is not JSON") from None
        if not isinstance(summary, dict):
            raise InputError(path, "is damaged: its summary attribute is not a JSON object")
        rels = {}
        for d in DIAGRAMS:
            count = np.asarray(f[f"{d}_count"][()], np.int64)
            edges = np.linspace(0.0, 1.0, len(count) + 1)
            mean, freq = (np.asarray(f[f"{d}_{k}"][()], np.float64) for k in ("mean_prob", "frequency"))
            rels[d] = Reliability(edges, mean, freq, count)
        check = CalibrationCheck(tuple(int(v) for v in f["band_pixels"][()]),
                                 tuple(float(v) for v in f["band_ece_raw"][()]),
                                 tuple(float(v) for v in f["band_ece_calibrated"][()]), rels["pixel_raw"],
                                 rels["pixel_calibrated"], rels["box_raw"], rels["box_calibrated"],
                                 float(summary.get("box_off_road_pct", float("nan"))))  # fmt: skip
    return check, summary
