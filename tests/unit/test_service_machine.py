"""The flight sequence's state table, row by row, and the rules every row keeps."""
import itertools
from pathlib import Path

import pytest

from companion.service.machine import (IN_OFFBOARD, LEVEL, PHASE, STREAMING, TRANSITIONS, Event,
                                       FlightMachine, Phase, State, markdown_table)

ROWS = sorted(TRANSITIONS.items(), key=lambda kv: (kv[0][0].value, kv[0][1].value))
NOT_ROWS = [(s, e) for s, e in itertools.product(State, Event) if (s, e) not in TRANSITIONS]


@pytest.mark.parametrize("start,event,end", [(s, e, n) for (s, e), n in ROWS],
                         ids=[f"{s.name}-{e.name}" for (s, e), _ in ROWS])
def test_each_row_of_the_table_is_the_transition_the_machine_takes(start, event, end):
    # GIVEN a machine in the row's state, and a listener
    seen = []
    m = FlightMachine(start, listener=lambda *t: seen.append(t))
    # WHEN the row's event is fired
    new = m.fire(event)
    # THEN it is in the row's next state, says so, and recorded and announced the transition
    assert new is end and m.state is end
    assert m.history == [(start, event, end)] and seen == [(start, event, end)]
    assert m.happened(event)


@pytest.mark.parametrize("start,event", NOT_ROWS, ids=[f"{s.name}-{e.name}" for s, e in NOT_ROWS])
def test_an_event_without_a_row_for_the_state_is_ignored(start, event):
    seen = []
    m = FlightMachine(start, listener=lambda *t: seen.append(t))
    assert not m.can(event)
    assert m.fire(event) is None
    assert m.state is start and m.history == [] and seen == [] and not m.happened(event)


def test_the_pilot_wins_in_every_state_and_nothing_streams_after_a_takeover():
    for s in State:
        assert TRANSITIONS[(s, Event.TAKEOVER)] is State.RELEASED
    assert {n for (s, _), n in TRANSITIONS.items() if s is State.RELEASED} == {State.RELEASED}


def test_every_streaming_state_can_be_stopped_and_levelled_and_no_stop_streams_again():
    for s in STREAMING:
        assert TRANSITIONS[(s, Event.STOP)] is State.STOPPED
        assert TRANSITIONS[(s, Event.GO_LEVEL)] in LEVEL
    for s in (State.STOPPED, State.RELEASED):
        assert not any(n in STREAMING for (a, _), n in TRANSITIONS.items() if a is s)
    # only the sequence starts the stream, and only from IDLE
    assert [k for k, n in TRANSITIONS.items() if n in STREAMING and k[0] not in STREAMING] == \
        [(State.IDLE, Event.START_STREAM)]


def test_a_state_in_offboard_never_goes_back_to_one_before_offboard():
    for (s, _), n in TRANSITIONS.items():
        if s in IN_OFFBOARD:
            assert n in IN_OFFBOARD, (s, n)


def test_a_level_state_only_levels_stops_or_hands_over():
    for (s, e), n in TRANSITIONS.items():
        if s in LEVEL:
            assert n in LEVEL | {State.STOPPED, State.RELEASED}, (s, e, n)


def test_the_log_phase_numbers_are_unchanged():
    assert {s: int(PHASE[s]) for s in State} == {
        State.IDLE: 0, State.PRESTREAM: 1, State.PRESTREAM_IN_OFFBOARD: 1, State.OFFBOARD_ENTRY: 2,
        State.OFFBOARD_CONFIRMED: 2, State.TRANSITION: 3, State.TRACKING: 4, State.END_HOLD: 5,
        State.LEVEL: 6, State.LEVEL_IN_OFFBOARD: 6, State.STOPPED: 7, State.RELEASED: 7}
    assert State.TRACKING.phase is Phase.TRACKING and State.TRACKING.streaming


def test_a_normal_flight_is_a_path_through_the_table():
    m = FlightMachine()
    path = [Event.START_STREAM, Event.ASK_OFFBOARD, Event.OFFBOARD_SEEN, Event.BEGIN_TRANSITION,
            Event.REACHED_START, Event.TRAJECTORY_DONE, Event.LEFT_OFFBOARD, Event.STOP]
    states = [m.fire(e) for e in path]
    assert states == [State.PRESTREAM, State.OFFBOARD_ENTRY, State.OFFBOARD_CONFIRMED,
                      State.TRANSITION, State.TRACKING, State.END_HOLD, State.RELEASED, None]
    assert m.happened(Event.TRAJECTORY_DONE)


def test_the_documented_table_is_the_table_the_code_runs():
    doc = (Path(__file__).resolve().parents[2] / "docs" / "service.md").read_text()
    assert markdown_table() in doc
    from companion.service.machine import mermaid
    assert mermaid() in doc
