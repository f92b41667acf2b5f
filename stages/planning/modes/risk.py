"""The risk mode: a chance constraint on the car's box being off the road
(:mod:`stages.planning.risk`), on a model's calibrated road probability."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from stages.planning.frame import FrameSkeleton, risk_problem
from stages.planning.modes.base import Frame, ModeSpec, PlannerMode, Prepared

if TYPE_CHECKING:
    from stages.planning.planner import FramePlanner


class RiskMode(PlannerMode):
    """The executed part within ``executed_risk``, the rest within ``guide_risk``; its own skeleton
    on the risk set; costs for risk and for clearance (:class:`~stages.planning.risk.RiskConfig`)."""

    spec = ModeSpec("risk", label="risk-aware", reads_road_prob=True, takes_calibration=True,
                    traces_own_skeleton=True)  # fmt: skip

    def prepare(self, planner: FramePlanner, fs: FrameSkeleton, frame: Frame, *, keep_off: np.ndarray | None,
                with_arms: bool) -> Prepared:  # fmt: skip
        risk = planner.risk
        rfs, field, prob = risk_problem(fs, frame.road_prob, frame.goal_px, planner.geom, planner.cfg, risk,
                                        planner.calibration, scan=frame.scan, with_arms=with_arms,
                                        keep_off=keep_off, min_ahead_m=frame.goal_min_ahead_m)  # fmt: skip
        return Prepared(rfs, prob, risk.planner(planner.cfg), field.cost, field.safe_near, risk.executed_m)
