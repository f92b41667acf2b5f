"""Status and outcome codes that artifacts store as small integers (their index in a tuple).

One source of truth: the planner returns these names, the plan and sim artifacts store their
index and name the tuple in an attribute, and a reader refuses a file whose tuple differs.
"""

from __future__ import annotations

#: How one Hybrid A* search ended (:func:`stages.planning.hybrid_astar.hybrid_astar`); index 0 is success.
STATUSES: tuple[str, ...] = ("ok", "no_path", "start_blocked", "goal_blocked", "no_road", "node_limit", "goal_at_start")
#: How one closed-loop episode ended (:func:`stages.sim.loop.run_episode`).
OUTCOMES: tuple[str, ...] = ("reached", "collision", "off_road", "stuck", "timeout", "route_deviation")
