"""``occplan calibrate`` and ``occplan reliability``: a model's risk calibration fitted on val maps
(:mod:`stages.planning.calibrate`), and how far it holds on frames it never saw; written as
``occplan.calibration`` and ``occplan.reliability`` artifacts (:mod:`stages.io.calibration`).

Calibration lives in four places, one per floor: the maths and the record
(:mod:`stages.core.calibration`), the files (:mod:`stages.io.calibration`), the fit and its one
box sampler (:mod:`stages.planning.calibrate`), and this module, which reads maps and runs them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from stages.core.calibration import CalibrationCheck, CalibrationReport, RiskCalibration
from stages.core.errors import InputError
from stages.core.geometry import BevGeometry
from stages.io import artifacts as A
from stages.io.file_set import staged_files
from stages.pipelines.plan import open_layers, select_rows
from stages.planning.calibrate import CalibrationFrame
from stages.planning.frame import skeletonize_frame
from stages.planning.hybrid_astar import profile_config


@dataclass
class CalibrationSummary:
    """What ``occplan calibrate`` fitted and measured."""

    calibration: RiskCalibration
    report: CalibrationReport
    frames: int
    model: str


def _calibration_frames(
    map_files: list[Path], split: str, rule: str, max_frames: int, progress: Callable[[int, int], None] | None,
    role: str,
) -> tuple[list[CalibrationFrame], BevGeometry, str]:  # fmt: skip
    """The ``split`` frames (at most ``max_frames``, evenly spread over all files) of one model's
    maps files, with their scans, GT and argmax masks: (frames, geometry, the model's row)."""
    from stages.planning.calibrate import CalibrationFrame

    picks: list[tuple[Path, np.ndarray]] = []
    models, geoms = set(), set()
    for path in map_files:
        if A.artifact_schema(path) != "occplan.maps":
            raise InputError(path, f"is not an occplan.maps file ({role} needs a model's road probability)")
        with open_layers(path) as src:
            if src.road_prob is None:
                raise InputError(path, "has no road_prob; run `occplan inpaint` again")
            picks.append((path, select_rows(src, split)))
            models.add(src.model)
            geoms.add(src.geom)
    if len(models) > 1 or len(geoms) > 1:
        raise InputError(map_files[0], f"and the other maps files are of different models or geometries ({models})")
    total = sum(len(r) for _, r in picks)
    if total == 0:
        raise InputError(map_files[0], f"has no {split} frames for {role}")
    keep = max(1, min(max_frames, total))
    chosen_global = set(np.unique(np.linspace(0, total - 1, keep).astype(int)).tolist())
    frames: list[CalibrationFrame] = []
    geom = next(iter(geoms))
    offset = 0
    for path, rows in picks:
        with open_layers(path) as src:
            for k, r in enumerate(rows):
                if offset + k not in chosen_global:
                    continue
                r = int(r)
                scan = src.scan(r)
                fs = skeletonize_frame(src.layers["pred"][r], "pred", geom, scan=scan, rule=rule)
                assert src.road_prob is not None  # checked above
                frames.append(CalibrationFrame(src.road_prob[r].astype(np.float32), scan, src.gt(r), fs.drivable))
                if progress is not None:
                    progress(len(frames), keep)
        offset += len(rows)
    return frames, geom, next(iter(models))


def calibrate_file(
    map_files: list[Path], out: Path, *, split: str = "val", rule: str = "fixed", max_frames: int = 300,
    force: bool = False, progress: Callable[[int, int], None] | None = None,
) -> CalibrationSummary:  # fmt: skip
    """Fit a model's risk calibration (:mod:`stages.planning.calibrate`) on the ``split`` frames of
    its maps files (at most ``max_frames`` evenly spread over all of them) and write it to ``out``.

    The maps files must be of one model and hold ``road_prob``; scans and GT come from each
    maps file's frames file.
    """
    from stages.io.calibration import write_calibration
    from stages.planning.calibrate import fit_calibration

    if out.exists() and not force:
        raise InputError(out, "already exists; pass --force to replace it")
    frames, geom, model = _calibration_frames(map_files, split, rule, max_frames, progress, "calibration")
    cfg = profile_config("default", geom.m_per_px)
    cal, report = fit_calibration(frames, geom, cfg, fitted_on=f"{split} of {', '.join(p.name for p in map_files)}")
    cal = replace(cal, model=model)  # it applies to this model's maps only
    write_calibration(out, cal, report, model=model, params={"split": split, "rule": rule, "max_frames": max_frames},
                      inputs=[A.input_record(p) for p in map_files], force=force)  # fmt: skip
    return CalibrationSummary(cal, report, len(frames), model)


@dataclass
class ReliabilitySummary:
    """What ``occplan reliability`` measured."""

    check: CalibrationCheck
    frames: int
    model: str
    calibrated_on: str  # the calibration's fitted_on ("" without one)


def reliability_file(
    map_files: list[Path], out: Path, *, calibration_file: Path | None = None, split: str = "test",
    rule: str = "fixed", max_frames: int = 300, figure: Path | None = None, force: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> ReliabilitySummary:  # fmt: skip
    """Measure how calibrated a model's road probability is on the ``split`` frames of its maps
    files (:func:`~stages.planning.calibrate.check_calibration`), raw and, with
    ``calibration_file``, calibrated; write an ``occplan.reliability`` file to ``out`` and, with
    ``figure``, the reliability diagrams as a PNG."""
    from stages.io.calibration import read_calibration, write_reliability
    from stages.planning.calibrate import check_calibration

    if out.exists() and not force:
        raise InputError(out, "already exists; pass --force to replace it")
    cal = read_calibration(calibration_file)[0] if calibration_file is not None else RiskCalibration()
    frames, geom, model = _calibration_frames(map_files, split, rule, max_frames, progress, "a reliability check")
    check = check_calibration(frames, geom, profile_config("default", geom.m_per_px), cal)
    inputs = [A.input_record(p) for p in [*map_files, *([calibration_file] if calibration_file else [])]]
    params = {"split": split, "rule": rule, "max_frames": max_frames, "frames": len(frames)}
    with staged_files([out, *([figure] if figure is not None else [])], force=force) as staged:
        write_reliability(staged[out], check, model=model, calibrated_on=cal.fitted_on, inputs=inputs, force=True,
                          params=params)  # fmt: skip
        if figure is not None:
            from stages.pipelines.figures import reliability_figure
            from stages.viz import write_png

            write_png(str(staged[figure]), reliability_figure({model: check}))
    return ReliabilitySummary(check, len(frames), model, cal.fitted_on)
