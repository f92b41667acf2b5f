"""The always-left reference mode: Hybrid A* on an all-road map to a point ahead and to the
left, whatever the route does (:mod:`stages.planning.reference`)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from stages.planning.frame import FrameSkeleton
from stages.planning.modes.base import Frame, ModeSpec, PlannerMode, Prepared
from stages.planning.modes.map_blind import blind_problem
from stages.planning.reference import left_goal

if TYPE_CHECKING:
    from stages.planning.planner import FramePlanner


class AlwaysLeftMode(PlannerMode):
    """Turns left at every frame (it used to get full credit on every left turn)."""

    spec = ModeSpec("always-left", label="always-left", traces_own_skeleton=True, reusable=False)

    def prepare(self, planner: FramePlanner, fs: FrameSkeleton, frame: Frame, *, keep_off: np.ndarray | None,
                with_arms: bool) -> Prepared:  # fmt: skip
        return blind_problem(planner, left_goal(planner.geom))
