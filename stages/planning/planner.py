"""The one per-frame planner: ``occplan plan`` (the tables), ``occplan drive`` and ``occplan sim``
plan every frame through :class:`FramePlanner`.

mask and skeleton (:func:`~stages.planning.frame.skeletonize_frame`) -> the scan's obstacles
kept clear (:func:`~stages.planning.frame.obstacle_clear`, when the planner has a margin) ->
the mode's problem (:mod:`stages.planning.modes`) -> Hybrid A*. The online loop
(:class:`~stages.planning.online.OnlinePlanner`) adds plan reuse and timing around the same
steps.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from stages.core.calibration import RiskCalibration
from stages.core.geometry import BevGeometry
from stages.planning.frame import FrameSkeleton, obstacle_clear, skeletonize_frame
from stages.planning.hybrid_astar import PlannerConfig, PlanResult
from stages.planning.modes import MODES, Frame, ModeSpec, Prepared, mode_spec
from stages.planning.risk import RiskConfig
from stages.planning.skeleton import MASK_RULES


@dataclass(frozen=True)
class FramePlanner:
    """How every frame is planned (a worker's copy travels with each task).

    ``mode`` names a registered planner mode (:data:`stages.planning.modes.MODES`); ``rule`` is
    the mask rule; ``risk`` and ``calibration`` are the risk mode's bounds and the calibration that
    turns a model's road probability into a chance (None: the probability as the model gives it).
    """

    geom: BevGeometry
    cfg: PlannerConfig
    mode: str = "argmax"
    rule: str = "fixed"
    risk: RiskConfig = field(default_factory=RiskConfig)
    calibration: RiskCalibration | None = None

    def __post_init__(self) -> None:
        mode_spec(self.mode)  # a ValueError naming the choices
        if self.rule not in MASK_RULES:
            raise ValueError(f"unknown mask rule {self.rule!r}; choose from {', '.join(MASK_RULES)}")

    @property
    def spec(self) -> ModeSpec:
        return MODES[self.mode].spec

    def skeleton(self, class_map: np.ndarray, layer: str, scan: np.ndarray, *, with_arms: bool) -> FrameSkeleton:
        """The layer's argmax mask and, unless the mode traces its own, its skeleton (and arms)."""
        own = self.spec.traces_own_skeleton
        return skeletonize_frame(class_map, layer, self.geom, scan=scan, rule=self.rule,
                                 with_arms=with_arms and not own, with_graph=not own)  # fmt: skip

    def prepare(self, fs: FrameSkeleton, frame: Frame, *, with_arms: bool) -> Prepared:
        """The mode's problem for ``frame`` whose argmax skeleton is ``fs``."""
        # The scan's obstacles on a prediction too (a model may miss a car the scan saw). Of the
        # prediction's own, only those its mask keeps as obstacles: the mask declares the ego's
        # blind disc and small holes road, and a fill's "car" pixel invented under the ego would
        # otherwise block every start.
        if frame.layer == "pred":
            keep_off = obstacle_clear((frame.scan, frame.class_map), self.geom, self.cfg, drivable=fs.drivable)
        else:
            keep_off = obstacle_clear((frame.class_map, frame.scan), self.geom, self.cfg)
        return MODES[self.mode]().prepare(self, fs, frame, keep_off=keep_off, with_arms=with_arms)

    def plan(self, fs: FrameSkeleton, frame: Frame) -> tuple[np.ndarray | None, PlanResult, int, np.ndarray]:
        """``(local goal, PlanResult, branch count, arm rows)`` of one frame of the tables, whose
        argmax skeleton (with arms) is ``fs``."""
        prepared = self.prepare(fs, frame, with_arms=True)
        res = prepared.solve(self.geom)
        return prepared.problem.goal, res, prepared.skeleton.graph.branch_count, prepared.skeleton.arms.as_rows()

    def plan_map(self, frame: Frame) -> tuple[np.ndarray | None, PlanResult, int, np.ndarray]:
        """:meth:`plan` of a frame not yet skeletonised."""
        return self.plan(self.skeleton(frame.class_map, frame.layer, frame.scan, with_arms=True), frame)
