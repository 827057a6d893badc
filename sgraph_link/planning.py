"""Planning on the graph: shortest plans (Dijkstra over behavior costs) and job
selection, argmax over jobs of reward minus plan cost (the paper's eq. 2 and 3).

A job is a rule-made behavior edge worth doing (reward > 0): explore a frontier,
open a door, ask the operator about a hazard. Its cost is the cheapest way to the
place the edge starts from, plus the edge's own cost.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import networkx as nx

from sgraph_link.graph import FRONTIER, PLACE, SituationalGraph

MODES = ("fast", "thorough")


@dataclass(frozen=True)
class Job:
    """A rewarded behavior to reach and perform, with its plan's cost."""

    target: str  # the node the job is about (frontier, object)
    behavior: str
    place: str  # where the behavior starts
    reward: float
    cost: float

    @property
    def value(self) -> float:
        return self.reward - self.cost


def _weight(u, v, edges: dict):
    costs = [d["cost"] for d in edges.values() if d["valid"]]
    return min(costs) if costs else None  # None hides the pair from Dijkstra


def place_graph(sg: SituationalGraph) -> nx.MultiDiGraph:
    """The places and the goTo edges between them: where plans travel."""
    places = set(sg.nodes(PLACE))
    return sg.g.subgraph(places)


def plan(sg: SituationalGraph, source: str, target: str) -> list[tuple[str, str, str]]:
    """The cheapest sequence of behavior edges (u, v, behavior) from source to target."""
    path = nx.dijkstra_path(sg.g, source, target, weight=_weight)
    steps = []
    for u, v in zip(path, path[1:]):
        k = min((k for k, d in sg.g[u][v].items() if d["valid"]), key=lambda k: sg.g[u][v][k]["cost"])
        steps.append((u, v, k))
    return steps


def plan_cost(sg: SituationalGraph, steps) -> float:
    return sum(sg.g.edges[u, v, k]["cost"] for u, v, k in steps)


def frontier_reward(base: float, node: dict, mode: str) -> float:
    """fast: wide frontiers first (reward grows with width); thorough: every frontier alike."""
    if mode == "fast":
        return base * min(3.0, max(0.5, node.get("width", 1.0) / 1.0))
    return base


def jobs(sg: SituationalGraph, source: str, mode: str = "fast") -> list[Job]:
    """Every job reachable from `source`, with its reward and cost."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}")
    distance = nx.single_source_dijkstra_path_length(place_graph(sg), source, weight=_weight)
    cost_scale = 1.0 if mode == "fast" else 2.0  # thorough: nearer first, so nothing is skipped
    out = []
    for u, v, k, d in sg.edges():
        if not d.get("rule") or d.get("reward", 0.0) <= 0 or u not in distance:
            continue
        node = sg.node(v)
        reward = d["reward"]
        if node["kind"] == FRONTIER:
            reward = frontier_reward(reward, node, mode)
        out.append(Job(v, k, u, reward, cost_scale * (distance[u] + d["cost"])))
    return out


def select_job(sg: SituationalGraph, source: str, mode: str = "fast", exclude=()) -> Job | None:
    """argmax over jobs of reward - cost; None when nothing is worth doing."""
    best = None
    for j in jobs(sg, source, mode):
        if j.target in exclude:
            continue
        if best is None or j.value > best.value + 1e-12:
            best = j
    return best if best is not None and best.value > -math.inf else None
