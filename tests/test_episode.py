"""Closed-loop episodes (stages.sim.episode): routes through junctions, the directions a car
gets at each, and a destination with a navigation system's noise."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stages.sim.episode import STRAIGHT_DEG, junction_passages, make_episode, turn_at
from stages.synth.town import Route, make_town
from tests.conftest import TINY_SPEC


@pytest.fixture(scope="module")
def town():
    return make_town(TINY_SPEC.town, TINY_SPEC.seed)


def _route(heading_deg: list[float], step_m: float = 1.0) -> Route:
    """A route driving each heading for 30 m in turn."""
    h = np.radians(np.repeat(heading_deg, int(30 / step_m)))
    xy = np.cumsum(np.c_[np.cos(h), np.sin(h)] * step_m, axis=0)
    return Route(xy, h, np.arange(len(h)) * step_m)


@pytest.mark.parametrize(("headings", "turn"), [([0, 0], "straight"), ([0, 90], "left"), ([0, -90], "right"),
                                                ([0, STRAIGHT_DEG - 5], "straight"), ([170, -100], "left")])  # fmt: skip
def test_the_turn_at_a_junction_is_the_route_s_heading_change(headings, turn):
    assert turn_at(_route(headings), 30.0) == turn


def test_an_episode_passes_its_junctions_and_says_what_to_do_at_each(town):
    ep = make_episode(town, seed=3, length_m=200.0)
    assert len(ep.instructions) >= 2
    s = [i.at_s_m for i in ep.instructions]
    assert s == sorted(s) and all(0 < v < ep.route.s_m[-1] for v in s)
    for ins in ep.instructions:
        assert town.graph.degree(int(np.argmin(np.hypot(*(town.graph.nodes - ins.junction_xy).T)))) >= 3
        assert ins.turn == turn_at(ep.route, ins.at_s_m)
    end = ep.route.xy[-1]
    assert math.hypot(ep.destination_xy[0] - end[0], ep.destination_xy[1] - end[1]) <= 3.0
    assert ep.start[:2] == pytest.approx(tuple(ep.route.xy[0]))
    # The same seed, the same episode; another seed, another one.
    again = make_episode(town, seed=3, length_m=200.0)
    assert again.instructions == ep.instructions and again.destination_xy == ep.destination_xy
    assert make_episode(town, seed=4, length_m=200.0).start != ep.start


def test_every_passage_is_a_junction_the_route_goes_through(town):
    ep = make_episode(town, seed=5, length_m=200.0)
    passages = junction_passages(ep.route, town.graph)
    assert len(passages) >= 2  # a 200 m route through the town crosses junctions; an empty list is a bug
    positions = [s for _, s in passages]
    assert positions == sorted(positions)
    g = town.graph

    def reach(n: int) -> float:  # half the node's widest street plus 2 m (the function's own rule)
        return max(g.streets[e].width_m for e in g.adjacency[n]) / 2 + 2.0

    for node, s in passages:
        assert g.degree(node) >= 3
        k = int(np.argmin(np.abs(ep.route.s_m - s)))
        assert np.hypot(*(ep.route.xy[k] - g.nodes[node])) <= reach(node) + 1e-9
    # A junction the route never comes near is not a passage; one it passes is.
    closest = {
        n: float(np.min(np.hypot(*(ep.route.xy - g.nodes[n]).T))) for n in range(len(g.nodes)) if g.degree(n) >= 3
    }
    passed = {n for n, _ in passages}
    assert {n for n, d in closest.items() if d <= reach(n)} == passed
    assert any(d > reach(n) for n, d in closest.items())


def test_a_town_too_small_for_the_junctions_asked_is_refused(town):
    with pytest.raises(ValueError, match="junctions"):
        make_episode(town, seed=1, length_m=40.0, min_junctions=6, tries=3)
