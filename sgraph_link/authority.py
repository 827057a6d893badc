"""Who commands the robot, and at which level of autonomy: a small, pure state machine.

Exactly one commander at a time: the operator, the autonomy, or nobody (the robot
holds). Levels as in the paper: 1 full autonomy, 2 the operator picks the job, 3 the
operator picks a behavior at the current node, 4 teleoperation. The operator can
always take over (teleoperation first); the autonomy can only ask. An e-stop holds
everything until reset. Each `handle()` returns the new state and a transition
record for the mission timeline; nothing here has side effects or a clock.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

OPERATOR, AUTONOMY, NOBODY = "operator", "autonomy", "nobody"
EVENTS = (
    "request_teleop",
    "accept",
    "decline",
    "take_over",
    "release",
    "operator_lost",
    "operator_back",
    "long_loss",
    "arrived_home",
    "estop",
    "reset",
    "start_autonomy",
)


@dataclass(frozen=True)
class Request:
    """An open request of the autonomy for the operator: why, about which object, where."""

    id: str
    reason: str
    object: str | None
    node: str | None


@dataclass(frozen=True)
class AuthorityState:
    """Who commands, at which level, with the e-stop, the link and the open request."""

    commander: str = NOBODY
    level: int = 1
    estopped: bool = False
    link: str = "ok"  # ok, lost (short: hold), long (the autonomy brings the robot back)
    pending: Request | None = None
    resume: str = NOBODY  # who was in command when the link dropped, and takes it back when it returns
    returning: bool = False  # the autonomy is bringing the robot to the last good node

    def may_command(self, who: str) -> bool:
        return self.commander == who and not self.estopped

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Transition:
    """One authority event's outcome: the states before and after, accepted or not, and why."""

    event: str
    before: AuthorityState
    after: AuthorityState
    accepted: bool
    reason: str


class Authority:
    """Pure: `handle(state, event, **args)` -> Transition."""

    @staticmethod
    def handle(s: AuthorityState, event: str, **a) -> Transition:
        if event not in EVENTS:
            raise ValueError(f"unknown authority event {event!r}")
        new, why = getattr(Authority, f"_{event}")(s, **a)
        accepted = new is not None
        return Transition(event, s, new if accepted else s, accepted, why)

    # Each returns (new state or None if refused, reason).
    @staticmethod
    def _start_autonomy(s, level: int = 1, released: bool = False, **_):
        if s.estopped:
            return None, "e-stopped: reset first"
        if s.commander == OPERATOR:
            return None, "the operator is in command: only the operator releases"
        if s.link != "ok":
            return None, "the operator's link is down: the robot holds until it returns"
        if released and (s.commander != NOBODY or s.pending is not None):
            return None, "an external autonomy starts only when the robot is released to nobody"
        return replace(s, commander=AUTONOMY, level=_autonomy_level(level)), f"autonomy starts at level {level}"

    @staticmethod
    def _request_teleop(s, id: str = "", reason: str = "", object=None, node=None, **_):
        if s.estopped or s.commander != AUTONOMY:
            return None, "only the autonomy in command asks for the operator"
        if s.pending is not None:
            return None, f"request {s.pending.id} is still open"
        return replace(
            s, commander=NOBODY, pending=Request(id, reason, object, node)
        ), f"autonomy asks for the operator: {reason}"

    @staticmethod
    def _accept(s, id: str = "", **_):
        if s.pending is None or s.pending.id != id:
            return None, "no such open request"
        if s.estopped:
            return None, "e-stopped: reset first"
        if s.link != "ok":
            return None, "the operator's link is down"
        return replace(
            s, commander=OPERATOR, level=4, pending=None, resume=NOBODY, returning=False
        ), f"operator accepts: {s.pending.reason}"

    @staticmethod
    def _decline(s, id: str = "", **_):
        if s.pending is None or s.pending.id != id:
            return None, "no such open request"
        commander = NOBODY if s.estopped else AUTONOMY
        return replace(s, commander=commander, pending=None), f"operator declines: {s.pending.reason}"

    @staticmethod
    def _take_over(s, **_):
        if s.estopped:
            return None, "e-stopped: reset first"
        why = "operator takes over" + (f" (superseding request {s.pending.id})" if s.pending else "")
        return replace(s, commander=OPERATOR, level=4, pending=None, link="ok", resume=NOBODY, returning=False), why

    @staticmethod
    def _release(s, level: int = 1, **_):
        if s.commander != OPERATOR:
            return None, "only the operator in command releases"
        level = _autonomy_level(level)
        return replace(s, commander=AUTONOMY, level=level), f"operator releases to level {level}"

    @staticmethod
    def _operator_lost(s, **_):
        if s.link != "ok":
            return None, "already lost"
        # A short loss holds the robot, whoever commanded; they resume when the link returns.
        return replace(
            s, commander=NOBODY, link="lost", resume=s.commander
        ), f"operator link lost: hold ({s.commander} resumes when it returns)"

    @staticmethod
    def _operator_back(s, **_):
        if s.link == "ok":
            return None, "not lost"
        if s.estopped:
            return replace(s, link="ok", resume=NOBODY), "operator link back (e-stopped: hold)"
        commander = s.resume if s.resume != NOBODY else (NOBODY if s.returning else s.commander)
        level = 4 if commander == OPERATOR else s.level
        return replace(
            s, link="ok", commander=commander, level=level, resume=NOBODY, returning=False
        ), f"operator link back: {commander} in command"

    @staticmethod
    def _long_loss(s, **_):
        if s.link != "lost" or s.estopped:
            return None, "only after a short loss, and not while e-stopped"
        return replace(
            s, link="long", commander=AUTONOMY, returning=True, pending=None
        ), "operator link lost for long: autonomy returns to the last good node"

    @staticmethod
    def _arrived_home(s, **_):
        if not s.returning or s.commander != AUTONOMY:
            return None, "not returning"
        return replace(s, commander=NOBODY, returning=False), "at the last good node: hold"

    @staticmethod
    def _estop(s, reason: str = "e-stop", **_):
        return replace(s, commander=NOBODY, estopped=True, pending=None, returning=False, resume=NOBODY), reason

    @staticmethod
    def _reset(s, **_):
        if not s.estopped:
            return None, "not e-stopped"
        return replace(s, estopped=False, commander=NOBODY), "e-stop reset: hold until someone takes command"


def _autonomy_level(level) -> int:
    level = int(level)
    if level not in (1, 2, 3):
        raise ValueError("the autonomy runs at level 1, 2 or 3")
    return level
