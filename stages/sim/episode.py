"""Episodes of a closed loop: where the car starts, where it must go, and the directions it gets.

An episode is a lane-following route through the town's road graph (the route ``synth`` drives,
:func:`~stages.synth.town.make_route`), kept only when it passes at least ``min_junctions``
junctions (nodes where three or more streets meet). The car gets three things. It gets the
route's start pose. It gets a destination: the route's end, moved by up to
``destination_noise_m`` in a random direction, as a navigation system would have it. And it
gets one instruction per junction: ``straight``, ``left`` or ``right``, from the route's heading
15 m before and after the junction, turns under 30 degrees counting as straight. It never gets
the road geometry; the route itself is kept only to score how far along it the car got.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stages.core.geometry import wrap_angle
from stages.synth.town import RoadGraph, Route, Town, make_route

#: Turns under this are "straight" (the town's own rule for going straight on).
STRAIGHT_DEG = 30.0
#: How far before and after a junction its turn is measured along the route (m).
TURN_SPAN_M = 15.0


class EpisodeError(ValueError):
    """No episode of the asked shape in this town (a route too short for its junctions)."""


@dataclass(frozen=True)
class Instruction:
    """What to do at a junction: ``turn`` (straight, left, right) at ``junction_xy`` (m), which
    the route reaches ``at_s_m`` along it."""

    turn: str
    junction_xy: tuple[float, float]
    at_s_m: float


@dataclass(frozen=True)
class Episode:
    """One closed-loop episode (module docstring)."""

    start: tuple[float, float, float]  # x, y (m), heading (rad)
    destination_xy: tuple[float, float]  # what the car is told: the route's end plus noise
    instructions: tuple[Instruction, ...]
    route: Route  # for scoring only: route completion, never shown to the car
    seed: int


def junction_passages(route: Route, graph: RoadGraph) -> list[tuple[int, float]]:
    """(node, route position in m) of each junction the route drives through, in order: a node
    of degree >= 3 that the route passes within half its widest street plus 2 m."""
    out = []
    for n, xy in enumerate(graph.nodes):
        if graph.degree(n) < 3:
            continue
        reach = max(graph.streets[e].width_m for e in graph.adjacency[n]) / 2 + 2.0
        d = np.hypot(route.xy[:, 0] - xy[0], route.xy[:, 1] - xy[1])
        near = d <= reach
        if not near.any():
            continue
        # A route may pass a junction more than once: one passage per run of near points.
        edges = np.flatnonzero(np.diff(np.r_[0, near.astype(np.int8), 0]))
        for a, b in zip(edges[::2], edges[1::2], strict=True):
            k = a + int(np.argmin(d[a:b]))
            out.append((n, float(route.s_m[k])))
    return sorted(out, key=lambda p: p[1])


def turn_at(route: Route, s_m: float) -> str:
    """``straight``, ``left`` or ``right``: the route's heading change over the junction at ``s_m``."""
    h = np.unwrap(route.heading_rad)
    before = float(np.interp(s_m - TURN_SPAN_M, route.s_m, h))
    after = float(np.interp(s_m + TURN_SPAN_M, route.s_m, h))
    change = math.degrees(float(wrap_angle(after - before)))
    if abs(change) < STRAIGHT_DEG:
        return "straight"
    return "left" if change > 0 else "right"


def make_episode(town: Town, seed: int, *, length_m: float = 250.0, min_junctions: int = 2,
                 destination_noise_m: float = 3.0, tries: int = 50) -> Episode:  # fmt: skip
    """An episode of ``town`` drawn from ``seed`` (the same seed, the same episode)."""
    rng = np.random.default_rng(seed)
    for _ in range(tries):
        route = make_route(town.graph, length_m, rng)
        inside = route.s_m[-1] - TURN_SPAN_M
        passages = [p for p in junction_passages(route, town.graph) if TURN_SPAN_M < p[1] < inside]
        if len(passages) >= min_junctions:
            break
    else:
        raise EpisodeError(f"no route of {length_m:g} m through {min_junctions} junctions in {tries} tries")
    nodes = town.graph.nodes
    instructions = tuple(
        Instruction(turn_at(route, s), (float(nodes[n][0]), float(nodes[n][1])), s) for n, s in passages
    )
    angle, radius = rng.uniform(0, 2 * math.pi), destination_noise_m * math.sqrt(rng.uniform())
    end = route.xy[-1] + radius * np.array([math.cos(angle), math.sin(angle)])
    start = (float(route.xy[0, 0]), float(route.xy[0, 1]), float(route.heading_rad[0]))
    return Episode(start, (float(end[0]), float(end[1])), instructions, route, seed)
