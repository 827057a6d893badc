"""Which robot does which job: the paper's reward minus cost, per robot, across the fleet.

Each robot offers the jobs its own graph affords it (a frontier to explore, a hazard to
report), each with the reward and the robot's own cost to do it (its route there and
the behaviour's cost): its rules already leave out what it cannot do, and a job's
`needs` are checked against its capabilities again here. Jobs the station knows to be
one (the same object, frontiers a metre apart) share one id. A job goes to one robot
at most; a robot that is lost or that an operator holds gets none. Greedy by value: the
best (robot, job) offer first, then the best of what is left, so each robot's job is
the best one that no robot with a better claim took.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Offer:
    """One robot's offer to do one job, at its own cost."""

    robot: str
    job: str  # the job's fleet-wide id
    reward: float
    cost: float
    needs: frozenset = frozenset()  # "arm", "gripper", "doors"

    @property
    def value(self) -> float:
        return self.reward - self.cost


@dataclass(frozen=True)
class RobotSlot:
    """A robot as allocation sees it: what it can do, whether it takes jobs now."""

    name: str
    capabilities: frozenset = field(default_factory=frozenset)
    available: bool = True  # False: lost, or held by an operator


def allocate(robots: list[RobotSlot], offers: list[Offer], keep: dict[str, str] | None = None) -> dict[str, str]:
    """robot name -> job id. `keep`: the current allocation, kept where its robot still
    takes jobs and still offers it (a robot is not pulled off a job halfway for a
    slightly better one)."""
    able = {r.name: r for r in robots if r.available}
    valid = [o for o in offers if o.robot in able and o.needs <= able[o.robot].capabilities]
    out: dict[str, str] = {}
    offered = {(o.robot, o.job) for o in valid}
    for name, job in (keep or {}).items():
        if (name, job) in offered and job not in out.values():
            out[name] = job
    taken = set(out.values())
    for o in sorted(valid, key=lambda o: (-o.value, o.robot, o.job)):
        if o.value <= 0:
            break
        if o.robot in out or o.job in taken:
            continue
        out[o.robot] = o.job
        taken.add(o.job)
    return out
