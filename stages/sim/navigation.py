"""Where a closed-loop car aims: a target from its directions, never from the road geometry.

The car knows what a navigation system tells it (:class:`~stages.sim.episode.Episode`): the next
junction's position, what to do there (``straight``, ``left``, ``right``) and the destination, a
few metres off. :class:`Navigator` turns that and the car's pose into a **target** in the world,
and :func:`goal_px_of` into the BEV's pixels; the planner's local goal is then the waypoint of the
car's own map (scan or prediction) nearest the target (:func:`~stages.planning.frame.local_goal`),
exactly as a frame's goal is used in ``occplan plan``.

The rule, each step:

* **Next junction within** ``see_m`` (``see_m``: the BEV's half side, :data:`SEE_M`; as soon
  as the junction can be in view): the target lies :data:`EXIT_M` beyond the junction, in the
  instruction's direction: the approach direction (from the car to the junction, frozen once
  the car is within :data:`NEAR_M`) turned by 0, +90 or -90 degrees. While the junction is
  farther than :data:`NEAR_M`, the local goal must lie no more than :data:`EXIT_IN_VIEW_M`
  short of it along the car's heading (:attr:`Navigator.min_ahead_m`). Without that, aimed at
  while the junction sat at the view's edge and the car's map did not show the exit yet, the
  target's nearest waypoint was another road's end: a car starting at a T-junction heading into
  the side street, told to turn right 48 m on, was sent along the cross street behind it, a turn
  it could not make forwards, and stuck (episode 8; an earlier fix aimed only within
  ``see_m - 15 m``, so no plan could commit to a turn earlier than 36 m).
* **Farther**: the target is :data:`AHEAD_M` straight ahead: along the exit of the junction just
  done while the car is within :data:`NEAR_M` + :data:`LEFT_BEHIND_M` of it, else along the car's
  heading. Every junction the route passes is an instruction
  (:func:`~stages.sim.episode.junction_passages`), so between two of them "follow the road" is
  right, and the waypoint nearest a point far ahead is the road's forward end, not a side
  street's. Along the car's heading half-way round a corner (23 degrees off the new street),
  the point ahead was 23 m off the street and its nearest waypoint one the car could not reach.
* **A junction is done** once the car has been within :data:`NEAR_M` of it and is then
  :data:`PASSED_M` along the exit direction beyond it, or :data:`NEAR_M` + :data:`LEFT_BEHIND_M`
  away (it went another way: a navigation system would reroute; this one moves on, and route
  completion records where the car left the route).
* **After the last junction**: :data:`EXIT_M` beyond the destination, on the line from the car
  to it (frozen within :data:`NEAR_M`), when it is within ``see_m``; else straight on. The
  waypoints are the skeleton's junctions and ends, so aiming at the destination itself would
  stop the car at the junction before it whenever that is nearer; aiming beyond it drives the car
  through it (the loop's ``reached`` is passing within ``reach_m`` of the route's end).

How this differs from the frames' goal: there, the goal is a future logged pose, where the car
really went, so it always lies on the right road. Here it is a point off the road (beyond the
junction, or the noisy destination) that the car's map must make sense of; a map that does not
show the side street gives a local goal on the road ahead instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from stages.core.geometry import BevGeometry, invert_rigid
from stages.sim.episode import Episode

#: How far the car sees (m): the loop passes the BEV's half side
#: (:attr:`~stages.core.geometry.BevGeometry.half_extent_m`; 51.2 m for the default BEV). A junction
#: outside the car's view cannot be planned into, and aimed at from farther the exit's target
#: picked the arm of a junction just behind the car (a local goal it cannot drive to).
SEE_M = 51.2
#: A junction's exit is aimed at as soon as the junction can be in view (within ``see_m``), and
#: while it is farther than :data:`NEAR_M` only waypoints at most this much (m) short of the
#: junction, along the car's heading, may be the local goal (:attr:`Navigator.min_ahead_m`):
#: the car's map may not show the exit yet, and a waypoint behind the car (the cross street of
#: a T-junction it starts at) must not win. The destination is aimed at within ``see_m``.
EXIT_IN_VIEW_M = 15.0
#: The target's distance beyond a junction, along the exit (m): beyond the view, so that the
#: waypoint nearest it is the end of the exit's road, not the junction itself.
EXIT_M = 60.0
#: The straight-ahead target's distance (m).
AHEAD_M = 60.0
#: Within this of a junction (m) the car is at it: the approach direction is frozen.
NEAR_M = 12.0
#: This far past the junction along the exit (m), the instruction is done.
PASSED_M = 6.0
#: Or this much farther than NEAR_M from it, after having been near (m).
LEFT_BEHIND_M = 8.0

_TURN_RAD = {"straight": 0.0, "left": math.pi / 2, "right": -math.pi / 2}


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.hypot(*v))
    return v / n if n > 1e-9 else np.array([1.0, 0.0])


def _rotate(v: np.ndarray, a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


@dataclass
class Navigator:
    """The target rule of the module docstring, for one episode; call :meth:`target` each step."""

    episode: Episode
    see_m: float = SEE_M
    next_index: int = 0
    #: Per instruction done, in order: whether the car left the junction along its exit (else it
    #: was left behind another way).
    took_exit: list[bool] = field(default_factory=list)
    _approach: np.ndarray | None = field(default=None, repr=False)
    _was_near: bool = False
    #: The junction last left along its exit, and that exit's direction: "ahead" near it.
    _left_along: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)
    #: Set by :meth:`target`: how far ahead of the car (m) the local goal must be (None: anywhere).
    min_ahead_m: float | None = None

    @property
    def next_turn(self) -> str | None:
        """The instruction at the next junction, or None after the last one."""
        ins = self.episode.instructions
        return ins[self.next_index].turn if self.next_index < len(ins) else None

    @property
    def approach_rad(self) -> float | None:
        """Heading (rad) of the approach to the next junction (the car towards it, frozen within
        :data:`NEAR_M`); None before :meth:`target` has seen one."""
        return None if self._approach is None else math.atan2(self._approach[1], self._approach[0])

    def junction_distance_m(self, xy: np.ndarray) -> float:
        """Distance (m) from ``xy`` to the next junction (inf after the last one)."""
        ins = self.episode.instructions
        if self.next_index >= len(ins):
            return math.inf
        return float(np.hypot(*(np.asarray(ins[self.next_index].junction_xy) - xy)))

    def target(self, xy: np.ndarray, heading_rad: float) -> np.ndarray:
        """(2,) world target (m) for the car at ``xy`` (2,) heading ``heading_rad``; updates
        which junction is next."""
        xy = np.asarray(xy, np.float64)
        ins = self.episode.instructions
        self.min_ahead_m = None
        while self.next_index < len(ins):
            j = np.asarray(ins[self.next_index].junction_xy, np.float64)
            d = float(np.hypot(*(j - xy)))
            if d > NEAR_M and not self._was_near:
                self._approach = _unit(j - xy)
            elif self._approach is None:
                self._approach = np.array([math.cos(heading_rad), math.sin(heading_rad)])
            self._was_near |= d <= NEAR_M
            exit_dir = _rotate(self._approach, _TURN_RAD[ins[self.next_index].turn])
            along = float(np.dot(xy - j, exit_dir))
            done = self._was_near and (along > PASSED_M or d > NEAR_M + LEFT_BEHIND_M)
            if not done:
                if d > self.see_m:
                    return self._ahead(xy, heading_rad)
                if d > NEAR_M:
                    forward = float(np.dot(j - xy, [math.cos(heading_rad), math.sin(heading_rad)]))
                    self.min_ahead_m = forward - EXIT_IN_VIEW_M
                return j + EXIT_M * exit_dir
            self.took_exit.append(along > PASSED_M)
            self._left_along = (j, exit_dir) if along > PASSED_M else None
            self.next_index += 1
            self._approach, self._was_near = None, False
        dest = np.asarray(self.episode.destination_xy, np.float64)
        d = float(np.hypot(*(dest - xy)))
        if d > NEAR_M or self._approach is None:
            self._approach = _unit(dest - xy)
        return dest + EXIT_M * self._approach if d <= self.see_m else self._ahead(xy, heading_rad)

    def _ahead(self, xy: np.ndarray, heading_rad: float) -> np.ndarray:
        """The straight-ahead target: along the exit just taken while near it, else the heading."""
        forward = np.array([math.cos(heading_rad), math.sin(heading_rad)])
        if self._left_along is not None and np.hypot(*(xy - self._left_along[0])) <= NEAR_M + LEFT_BEHIND_M:
            forward = self._left_along[1]
        return xy + AHEAD_M * forward


def goal_px_of(target_xy: np.ndarray, world_from_ego: np.ndarray, geom: BevGeometry) -> np.ndarray:
    """(2,) continuous pixels (px, py) of a world point in the BEV of the level ego pose (4, 4);
    it may lie outside the image (the local goal is the waypoint nearest it)."""
    ego = invert_rigid(np.asarray(world_from_ego, np.float64))
    p = ego[:2, :2] @ np.asarray(target_xy, np.float64) + ego[:2, 3]
    return geom.ego_to_px(p)
