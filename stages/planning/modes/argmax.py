"""The argmax mode: plan on the layer's drivable mask (the paper's planner)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from stages.planning.frame import FrameSkeleton, plan_problem
from stages.planning.modes.base import Frame, ModeSpec, PlannerMode, Prepared

if TYPE_CHECKING:
    from stages.planning.planner import FramePlanner


class ArgmaxMode(PlannerMode):
    """Road where the layer's mask says road; the local goal on its skeleton; Hybrid A* on the
    footprint's safe set."""

    spec = ModeSpec("argmax")

    def prepare(self, planner: FramePlanner, fs: FrameSkeleton, frame: Frame, *, keep_off: np.ndarray | None,
                with_arms: bool) -> Prepared:  # fmt: skip
        prob = plan_problem(fs.drivable, fs.graph, frame.goal_px, planner.geom, planner.cfg, keep_off=keep_off,
                            min_ahead_m=frame.goal_min_ahead_m)  # fmt: skip
        return Prepared(fs, prob, planner.cfg)
