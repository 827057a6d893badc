"""The authority state machine over random event sequences, and its timeline."""

import json

from hypothesis import given, settings
from hypothesis import strategies as st

from sgraph_link.authority import AUTONOMY, NOBODY, OPERATOR, Authority, AuthorityState
from sgraph_link.timeline import Timeline

request_ids = st.sampled_from(["r1", "r2", "r3"])
events = st.one_of(
    st.tuples(
        st.just("request_teleop"),
        st.fixed_dictionaries({"id": request_ids, "reason": st.just("bottle"), "object": st.just("bottle_1")}),
    ),
    st.tuples(st.just("accept"), st.fixed_dictionaries({"id": request_ids})),
    st.tuples(st.just("decline"), st.fixed_dictionaries({"id": request_ids})),
    st.tuples(st.just("take_over"), st.just({})),
    st.tuples(st.just("release"), st.fixed_dictionaries({"level": st.sampled_from([1, 2, 3])})),
    st.tuples(
        st.sampled_from(["operator_lost", "operator_back", "long_loss", "arrived_home", "estop", "reset"]), st.just({})
    ),
    st.tuples(st.just("start_autonomy"), st.fixed_dictionaries({"level": st.sampled_from([1, 2, 3])})),
)


def run(seq, state=AuthorityState()):
    out = []
    for ev, args in seq:
        t = Authority.handle(state, ev, **args)
        out.append(t)
        state = t.after
    return out


@settings(max_examples=600, deadline=None)
@given(st.lists(events, max_size=40))
def test_never_more_than_one_commander(seq):
    for t in run(seq):
        s = t.after
        assert s.commander in (OPERATOR, AUTONOMY, NOBODY)
        assert sum(s.may_command(w) for w in (OPERATOR, AUTONOMY)) <= 1
        assert s.level in (1, 2, 3, 4)
        assert (s.commander == OPERATOR) <= (s.level == 4)


@settings(max_examples=600, deadline=None)
@given(st.lists(events, max_size=40))
def test_the_operator_can_always_take_over_unless_e_stopped(seq):
    transitions = run(seq)
    states = [AuthorityState()] + [t.after for t in transitions]
    for s in states:
        t = Authority.handle(s, "take_over")
        if s.estopped:
            assert not t.accepted and t.after.commander == NOBODY
        else:
            assert t.accepted and t.after.commander == OPERATOR and t.after.pending is None


@settings(max_examples=600, deadline=None)
@given(st.lists(events, max_size=40))
def test_after_take_over_the_autonomy_never_commands_until_released(seq):
    seq = [("take_over", {})] + seq
    for t in run(seq):
        # Only a release (or the operator's station starting the autonomy, a release by
        # another name), or the long-loss safety return gives the autonomy command.
        if t.accepted and t.event in ("release", "start_autonomy", "long_loss"):
            break
        assert not t.after.may_command(AUTONOMY), t


@settings(max_examples=600, deadline=None)
@given(st.lists(events, max_size=40))
def test_an_e_stop_holds_until_reset(seq):
    stopped = False
    for t in run([("estop", {})] + seq):
        if t.event == "reset" and t.accepted:
            stopped = False
            assert t.after.commander == NOBODY  # a reset itself commands nothing
            continue
        if t.event == "estop":
            stopped = True
        if stopped:
            assert t.after.commander == NOBODY and t.after.estopped


def test_request_accept_release_decline_cycle():
    s = AuthorityState()
    s = Authority.handle(s, "start_autonomy", level=1).after
    assert s.commander == AUTONOMY
    t = Authority.handle(s, "request_teleop", id="r1", reason="bottle found", object="bottle_1", node="p3")
    assert t.accepted and t.after.commander == NOBODY and t.after.pending.object == "bottle_1"
    assert not Authority.handle(t.after, "accept", id="other").accepted
    s = Authority.handle(t.after, "accept", id="r1").after
    assert (s.commander, s.level, s.pending) == (OPERATOR, 4, None)
    s = Authority.handle(s, "release", level=2).after
    assert (s.commander, s.level) == (AUTONOMY, 2)
    s = Authority.handle(s, "request_teleop", id="r2", reason="person").after
    s = Authority.handle(s, "decline", id="r2").after
    assert s.commander == AUTONOMY and s.pending is None


def test_comms_loss_short_holds_long_returns_and_operator_resumes():
    s = Authority.handle(AuthorityState(), "take_over").after
    s = Authority.handle(s, "operator_lost").after
    assert s.commander == NOBODY and s.resume == OPERATOR
    s = Authority.handle(s, "long_loss").after
    assert s.commander == AUTONOMY and s.returning
    s = Authority.handle(s, "arrived_home").after
    assert s.commander == NOBODY
    s = Authority.handle(s, "operator_back").after
    assert s.commander == OPERATOR and s.level == 4


def test_a_short_loss_under_the_autonomy_holds_then_resumes_it():
    s = Authority.handle(AuthorityState(), "start_autonomy", level=1).after
    s = Authority.handle(s, "operator_lost").after
    assert s.commander == NOBODY
    s = Authority.handle(s, "operator_back").after
    assert s.commander == AUTONOMY and s.level == 1


def test_timeline_is_appended_and_survives_a_torn_line(tmp_path):
    path = tmp_path / "timeline.jsonl"
    tl = Timeline(path)
    t = Authority.handle(AuthorityState(), "take_over")
    tl.add("authority", event=t.event, before=t.before, after=t.after, reason=t.reason)
    tl.add("note", text="x")
    tl.close()
    with open(path, "a") as f:
        f.write('{"time": 1, "kind": "auth')  # a crash mid-write
    entries = Timeline.load(path)
    assert [e["kind"] for e in entries] == ["authority", "note"]
    assert entries[0]["after"]["commander"] == "operator"
    assert json.loads(path.read_text().splitlines()[0])["reason"] == "operator takes over"
