"""The optimistic-map reference mode: every pixel the scan did not see is road
(:mod:`stages.planning.reference`)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from stages.planning.frame import FrameSkeleton, plan_problem, skeletonize_frame
from stages.planning.modes.base import Frame, ModeSpec, PlannerMode, Prepared
from stages.planning.reference import optimistic_map

if TYPE_CHECKING:
    from stages.planning.planner import FramePlanner


class OptimisticMode(PlannerMode):
    """The argmax planner on the scan with the unseen made road, whatever layer it is given."""

    spec = ModeSpec("optimistic", label="optimistic map", traces_own_skeleton=True, reusable=False)

    def prepare(self, planner: FramePlanner, fs: FrameSkeleton, frame: Frame, *, keep_off: np.ndarray | None,
                with_arms: bool) -> Prepared:  # fmt: skip
        own = skeletonize_frame(optimistic_map(frame.scan), "pred", planner.geom, with_arms=with_arms)
        prob = plan_problem(own.drivable, own.graph, frame.goal_px, planner.geom, planner.cfg, keep_off=keep_off,
                            min_ahead_m=frame.goal_min_ahead_m)  # fmt: skip
        return Prepared(own, prob, planner.cfg)
