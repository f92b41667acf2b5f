"""Studies: the questions asked of the tables' data and models on val, as experiment specs.

A study is one module here that declares a :class:`Study` (its name, the question it answers,
its version) and a ``run(inputs) -> StudyReport``: Markdown and pictures, computed from what
``occplan reproduce`` prepares (the training sequences' frames, the table models, their val maps
and risk calibrations, :class:`StudyInputs`). ``occplan reproduce --study NAME`` runs the
preparation through the step memo, then the study as one more step (rerun only when an input's
content, the study's arguments or its version changed), and writes ``results/studies/NAME.md``
and its pictures. ``bench/`` keeps the timings.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stages.core.catalog import STUDY_NAMES
from stages.core.geometry import BevGeometry

#: The studies, by name -> module of this package (imported when the study runs).
STUDY_MODULES: dict[str, str] = {
    "risk": "risk",
    "topology": "topology",
    "seen-obstacles": "seen_obstacles",
    "own-obstacles": "own_obstacles",
    "val-table1": "val_table1",
    "road-iou-by-distance": "road_iou_by_distance",
    "work-size-ceiling": "work_size_ceiling",
    "bf16": "bf16",
    "branches": "branches",
}
if tuple(STUDY_MODULES) != STUDY_NAMES:  # the CLI's choices (stages.core.catalog) are these studies
    raise ImportError(f"stages.core.catalog.STUDY_NAMES {STUDY_NAMES} is not the studies {tuple(STUDY_MODULES)}")


@dataclass(frozen=True)
class StudyInputs:
    """What a study reads: paths into what ``occplan reproduce`` prepared.

    Attributes
    ----------
    frames : mapping of int to Path
        The frames file of each training sequence (studies read their val splits).
    models : mapping of str to Path
        Each table model's trained file, by registry name.
    val_maps : mapping of str to list of Path
        Each table model's maps of the training sequences' val splits (with ``road_prob``).
    calibrations : mapping of str to Path
        Each table model's risk calibration, fitted on those val maps.
    work_dir : Path
        Where a study keeps files of its own (plans of val rows, reused while up to date).
    device : str
        ``cpu``, ``cuda`` or ``auto``.
    """

    frames: Mapping[int, Path]
    models: Mapping[str, Path] = field(default_factory=dict)
    val_maps: Mapping[str, list[Path]] = field(default_factory=dict)
    calibrations: Mapping[str, Path] = field(default_factory=dict)
    work_dir: Path = Path("data/studies")
    device: str = "cpu"

    @property
    def first_frames(self) -> Path:
        """The first training sequence's frames file (the studies of one sequence read it)."""
        return self.frames[min(self.frames)]


@dataclass
class StudyReport:
    """What a study found: Markdown (its tables and what they say) and named RGB pictures."""

    markdown: str
    pictures: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass(frozen=True)
class Study:
    """A study's declaration; ``version`` changes whenever its numbers would (the memo reruns it)."""

    name: str
    question: str
    run: Callable[[StudyInputs], StudyReport]
    version: int = 1


def study(name: str) -> Study:
    """The declared study ``name`` (KeyError naming the known ones)."""
    if name not in STUDY_MODULES:
        raise KeyError(f"no study {name!r}; studies: {', '.join(STUDY_MODULES)}")
    module = importlib.import_module(f"{__name__}.{STUDY_MODULES[name]}")
    spec: Study = module.STUDY
    return spec


def picture_path(out: Path, key: str) -> Path:
    """Where :func:`write_study` puts picture ``key`` of the study written to ``out``."""
    return out.with_name(f"{out.stem}.{key}.png")


def write_study(study_name: str, out: Path, study_inputs: StudyInputs) -> StudyReport:
    """Run study ``study_name`` on ``study_inputs``; write ``out`` (Markdown) and its pictures beside
    it (:func:`picture_path`) as one set of files."""
    from stages.io.file_set import staged_files
    from stages.viz import write_png

    s = study(study_name)
    report = s.run(study_inputs)
    pictures = {picture_path(out, key): rgb for key, rgb in report.pictures.items()}
    with staged_files([out, *pictures], force=True) as staged:
        staged[out].write_text(f"# Study: {s.name}\n\n{s.question}\n\n{report.markdown}", encoding="utf-8")
        for path, rgb in pictures.items():
            write_png(staged[path], rgb)
    return report


def sample_rows(rows: np.ndarray, n: int) -> np.ndarray:
    """``n`` of ``rows`` spread evenly over them (all of them when there are fewer)."""
    if len(rows) == 0:
        return rows
    return rows[np.unique(np.linspace(0, len(rows) - 1, min(n, len(rows))).astype(int))]


@dataclass
class SplitSample:
    """``n`` evenly spread frames of a split: scans, GT maps (KITTI-360 ids), route goals (px)."""

    geom: BevGeometry
    scans: list[np.ndarray]
    gts: list[np.ndarray]
    goals: np.ndarray


def split_sample(path: Path, split: str, n: int) -> SplitSample:
    """Read ``n`` evenly spread frames of ``split`` of the frames file ``path``."""
    from stages.core.splits import split_rows
    from stages.io.artifacts import geometry_of
    from stages.io.frames import open_frames

    with open_frames(path) as f:
        geom = geometry_of(f)
        pick = sample_rows(split_rows(f["split"][...], split), n)
        return SplitSample(geom, [f["lidar"][int(i)] for i in pick], [f["gt"][int(i)] for i in pick],
                           f["goal_px"][...][pick])  # fmt: skip


def mean_interval(values: np.ndarray) -> str:
    """``mean [low, high]`` of the finite per-frame ``values``: the 95 % interval of the project's
    bootstrap (:mod:`stages.core.stats`) over frames. Frames of one sequence are correlated, so
    read it as a lower bound on the uncertainty."""
    from stages.core.stats import estimate, resampled_means

    v = np.asarray(values, np.float64)
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return "N/A"
    e = estimate(float(v.mean()), resampled_means(v))
    return f"{e.value:.1f} [{e.low:.1f}, {e.high:.1f}]"


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    """A Markdown table of ``rows`` under ``header``."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows]) + "\n"
