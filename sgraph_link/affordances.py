"""Affordances as data: rules that map a place's situation to behaviors and targets.

The rules live in `affordances.toml` (or any file given); `evaluate()` applies them
to one place and returns the edges that should exist from it. Nothing else knows
the rules, so adding one is adding a table to the file.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from sgraph_link.graph import FRONTIER, OBJECT, SituationalGraph

DEFAULT_RULES = Path(__file__).with_name("affordances.toml")
#: What a rule may need of the robot (teleop_hardware's Capabilities).
CAPABILITIES = frozenset({"arm", "gripper", "doors"})


@dataclass(frozen=True)
class Affordance:
    """One rule of the paper's h1-h4: what a situation affords, at what cost and reward."""

    name: str
    target: str  # "object" or "frontier"
    behavior: str
    cost: float = 0.0
    per_metre: float = 0.0
    reward: float = 0.0
    job: bool = True
    labels: frozenset = frozenset()
    when: dict = field(default_factory=dict)
    description: str = ""
    needs: frozenset = frozenset()  # what the robot must be able to do: "arm", "gripper", "doors"

    def matches(self, node: dict) -> bool:
        if self.labels and node.get("label") not in self.labels:
            return False
        for key, want in self.when.items():
            have = node.get(key, node.get("extra", {}).get(key))
            if have != want:
                return False
        return True


def load(path: Path | None = None) -> list[Affordance]:
    data = tomllib.loads(Path(path or DEFAULT_RULES).read_text())
    rules = []
    for r in data.get("rule", []):
        r = dict(r)
        if r.get("target") not in (OBJECT, FRONTIER):
            raise ValueError(f"rule {r.get('name')}: target must be 'object' or 'frontier'")
        r["labels"] = frozenset(r.get("labels", ()))
        r["needs"] = frozenset(r.get("needs", ()))
        unknown = r["needs"] - CAPABILITIES
        if unknown:
            raise ValueError(f"rule {r.get('name')}: needs {sorted(unknown)}: a robot can have {sorted(CAPABILITIES)}")
        rules.append(Affordance(**r))
    return rules


def for_robot(rules: list[Affordance], capabilities: dict) -> list[Affordance]:
    """The rules a robot with these capabilities ({"arm": bool, ...}) can act on: a base
    without an arm asks for no operator to grasp, a robot without doors opens none."""
    can = {name for name, yes in capabilities.items() if yes}
    return [r for r in rules if r.needs <= can]


@dataclass(frozen=True)
class Afforded:
    """A behavior a place affords now, with the rule that made it."""

    place: str
    target: str
    behavior: str
    cost: float
    reward: float
    rule: str
    objects: tuple = ()


def _targets(sg: SituationalGraph, place: str, kind: str) -> list[str]:
    if kind == OBJECT:
        return list(sg.node(place)["objects"])
    return [f for f in sg.nodes(FRONTIER) if sg.node(f)["source"] == place]


def evaluate(sg: SituationalGraph, place: str, rules: list[Affordance]) -> list[Afforded]:
    """Every behavior the rules afford at `place` now."""
    out = []
    px, py = sg.xy(place)
    for rule in rules:
        for t in _targets(sg, place, rule.target):
            if t not in sg.g:
                continue
            node = sg.node(t)
            if not rule.matches(node):
                continue
            tx, ty = sg.xy(t)
            cost = rule.cost + rule.per_metre * math.hypot(tx - px, ty - py)
            objects = (t,) if rule.target == OBJECT else ()
            out.append(Afforded(place, t, rule.behavior, cost, rule.reward, rule.name, objects))
    return out


def apply(sg: SituationalGraph, place: str, rules: list[Affordance]) -> list[Afforded]:
    """Bring the edges out of `place` in line with the rules: add what is afforded,
    invalidate rule-made edges that no longer are."""
    afforded = evaluate(sg, place, rules)
    keep = {(a.target, a.behavior) for a in afforded}
    for _, v, k, d in sg.edges(place, valid_only=False):
        if d.get("rule") and (v, k) not in keep:
            sg.set_valid(place, v, k, False)
    for a in afforded:
        sg.add_behavior(place, a.target, a.behavior, a.cost, a.objects, valid=True, rule=a.rule, reward=a.reward)
    return afforded
