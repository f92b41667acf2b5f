"""What a planner mode is: how one frame's maps become a Hybrid A* problem.

A mode is a class with a :class:`ModeSpec` (its name and what it needs) and one method,
:meth:`PlannerMode.prepare`; it lives in its own file under ``stages/planning/modes/`` and is
registered in :mod:`stages.planning.modes` by one line. The one per-frame planner
(:class:`stages.planning.planner.FramePlanner`) runs any registered mode, for ``occplan plan``
(the tables), ``occplan drive`` and ``occplan sim`` alike; nothing else compares mode names.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from stages.core.geometry import BevGeometry
from stages.planning.frame import FrameSkeleton, PlanProblem, solve
from stages.planning.hybrid_astar import PlannerConfig, PlanResult

if TYPE_CHECKING:
    from stages.planning.planner import FramePlanner


@dataclass(frozen=True)
class ModeSpec:
    """What a mode declares about itself.

    Attributes
    ----------
    name : str
        ``--mode NAME`` of ``plan``, ``drive`` and ``sim``.
    label : str
        What a model's row is called in this mode ("risk-aware"; "" for the argmax mode): the
        tables append ", LABEL" (:attr:`row_suffix`), the closed loop " (LABEL)", so the mode's
        rows are scored beside the argmax ones.
    reads_road_prob : bool
        Plans on a model's road probability (a maps file must hold ``road_prob``).
    takes_calibration : bool
        A calibration (``occplan calibrate``) turns that probability into a chance.
    traces_own_skeleton : bool
        Traces its own skeleton and arms (the argmax skeleton, or a skeleton file, is not used).
    reusable : bool
        The online loop may keep the previous plan when it still holds on this frame.
    """

    name: str
    label: str = ""
    reads_road_prob: bool = False
    takes_calibration: bool = False
    traces_own_skeleton: bool = False
    reusable: bool = True

    @property
    def row_suffix(self) -> str:
        """What the tables append to a model's row in this mode."""
        return f", {self.label}" if self.label else ""


@dataclass
class Prepared:
    """One frame, ready to solve: the set planned on, the problem, and how Hybrid A* searches it."""

    skeleton: FrameSkeleton  # drivable set, skeleton graph and arms the plan was made on
    problem: PlanProblem  # start, local goal (None: the failure status), safe set
    planner: PlannerConfig  # Hybrid A*'s options in this mode
    cost: np.ndarray | None = None  # (H, W) extra cost per metre, or None
    safe_near: np.ndarray | None = None  # (H, W) bool, the safe set within the first near_m
    near_m: float = 0.0

    def solve(self, geom: BevGeometry) -> PlanResult:
        """Hybrid A* on the problem (its failure status when it has no local goal)."""
        return solve(self.problem, geom, self.planner, self.cost, safe_near=self.safe_near, near_m=self.near_m)


@dataclass(frozen=True)
class Frame:
    """One frame as a planner sees it: (H, W) arrays and the route goal."""

    class_map: np.ndarray  # uint8 KITTI-360 ids of the layer planned on
    layer: str  # lidar | gt | pred
    scan: np.ndarray  # uint8, this frame's scan
    road_prob: np.ndarray | None  # float, a model's road probability (layer pred), else None
    goal_px: np.ndarray  # (2,) the route goal in this frame's pixels
    #: Only waypoints at least this far ahead of the ego (m) may be the local goal (None: any;
    #: the closed loop's navigator while a junction is far, docs/sim.md).
    goal_min_ahead_m: float | None = None


class PlannerMode(ABC):
    """A planner mode: :attr:`spec` and :meth:`prepare`."""

    spec: ClassVar[ModeSpec]

    @abstractmethod
    def prepare(self, planner: FramePlanner, fs: FrameSkeleton, frame: Frame, *, keep_off: np.ndarray | None,
                with_arms: bool) -> Prepared:  # fmt: skip
        """The problem of ``frame`` whose argmax skeleton is ``fs`` (not traced when the mode
        traces its own). ``keep_off`` (:func:`~stages.planning.frame.obstacle_clear`) narrows
        the safe set; ``with_arms`` asks for the road arms (a scoring figure)."""
