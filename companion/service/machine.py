"""The flight sequence as a state machine: its states, its events and the one table it runs.

No equation of the paper: this is the integrator's sequence around Fig. 2's loop (stream before
OFFBOARD, fly to the trajectory's start, track, hold, hand back), with the project's rules that a
stalled or failed loop never leaves a stale setpoint flowing and that the pilot always wins.

:data:`TRANSITIONS` is the whole of it: ``(state, event) -> next state``. The service fires
events (:meth:`FlightMachine.fire`); an event that the table has no row for in the present state
is ignored, and ``fire`` says so (it returns ``None``), so that for example a HOLD the heartbeat
confirms after the stream has already stopped changes nothing. What a state means for the
service is read from the state, never kept beside it:

- :data:`STREAMING`: the control loop sends a setpoint each step (else it only pets the watchdog);
- :data:`IN_OFFBOARD`: the vehicle has flown the service's setpoints in its offboard mode
  (OFFBOARD; GUIDED on ArduPilot), so a HOLD or LAND that the heartbeat then shows is the vehicle
  leaving OFFBOARD (:attr:`Event.LEFT_OFFBOARD`), and a stop waits for it;
- :data:`LEVEL`: level attitude at the hover thrust (stale telemetry, a failed step);
- ``RELEASED``: the vehicle left OFFBOARD for a mode the service asked for, or the pilot took it,
  or (levelling before OFFBOARD) the heartbeat shows the HOLD the service then asked for;
  ``STOPPED``: the service stopped its stream (the vehicle may still be in OFFBOARD until the
  autopilot's offboard-loss failsafe acts).

:class:`Phase` is the number the flight log's ``phase`` column carries (several states share one).
docs/service.md draws the same table; a unit test holds the drawing to :data:`TRANSITIONS`.
"""
from __future__ import annotations

from enum import Enum
from typing import Callable


class Phase(int, Enum):
    """The flight log's ``phase`` column (and the events' ``phase``)."""

    IDLE = 0
    PRESTREAM = 1        # streaming hold setpoints before OFFBOARD (>= prestream_s)
    OFFBOARD_ENTRY = 2   # DO_SET_MODE sent, waiting for the heartbeat to show OFFBOARD
    TRANSITION = 3       # quintic from where the vehicle is to the trajectory's start
    TRACKING = 4         # the trajectory
    END_HOLD = 5         # hold a point at rest until the autopilot holds
    FAILSAFE_LEVEL = 6   # level attitude at hover thrust while HOLD is asked for
    STOPPED = 7          # no more setpoints


class State(str, Enum):
    IDLE = "idle"                                     # connect, estimate, arm, take off: no setpoints
    PRESTREAM = "prestream"                           # hold setpoints, the vehicle in its take-off mode
    PRESTREAM_IN_OFFBOARD = "prestream_in_offboard"   # the same, the take-off mode is the offboard one (ArduCopter GUIDED)
    OFFBOARD_ENTRY = "offboard_entry"                 # DO_SET_MODE OFFBOARD asked, heartbeat awaited
    OFFBOARD_CONFIRMED = "offboard_confirmed"         # the heartbeat shows it: the sequence starts the transition
    TRANSITION = "transition"                         # fly to the trajectory's start
    TRACKING = "tracking"                             # fly the trajectory
    END_HOLD = "end_hold"                             # hold a point at rest (the trajectory's end, or where a stop found the vehicle)
    LEVEL = "level"                                   # level at hover thrust, before OFFBOARD
    LEVEL_IN_OFFBOARD = "level_in_offboard"           # level at hover thrust, in OFFBOARD
    STOPPED = "stopped"                               # the service stopped its stream
    RELEASED = "released"                             # the vehicle left OFFBOARD (a mode asked for, or the pilot)

    @property
    def phase(self) -> Phase:
        return PHASE[self]

    @property
    def streaming(self) -> bool:
        return self in STREAMING


class Event(str, Enum):
    START_STREAM = "start_stream"           # sequence: the take-off has settled
    ASK_OFFBOARD = "ask_offboard"           # sequence: prestream_s is up, DO_SET_MODE goes out
    OFFBOARD_SEEN = "offboard_seen"         # heartbeat: the vehicle is in its offboard mode
    BEGIN_TRANSITION = "begin_transition"   # sequence: OFFBOARD confirmed, the transition is built
    REACHED_START = "reached_start"         # loop (grid time): the transition is over
    TRAJECTORY_DONE = "trajectory_done"     # loop (grid time): the trajectory is over
    HOLD_HERE = "hold_here"                 # geofence failsafe, or a signal: hold the present position
    GO_LEVEL = "go_level"                   # stale telemetry, or a step that failed: level at hover thrust
    LEFT_OFFBOARD = "left_offboard"         # heartbeat: a mode of the service's that is not offboard (HOLD, LAND)
    HOLD_SEEN = "hold_seen"                 # heartbeat: the HOLD the service asked for (the hand-over before OFFBOARD)
    TAKEOVER = "takeover"                   # the pilot (or the autopilot) has the vehicle
    STOP = "stop"                           # the service ends its stream (hold done, heartbeat lost, loop dead, the end)


S, E = State, Event

PHASE: dict[State, Phase] = {
    S.IDLE: Phase.IDLE, S.PRESTREAM: Phase.PRESTREAM, S.PRESTREAM_IN_OFFBOARD: Phase.PRESTREAM,
    S.OFFBOARD_ENTRY: Phase.OFFBOARD_ENTRY, S.OFFBOARD_CONFIRMED: Phase.OFFBOARD_ENTRY,
    S.TRANSITION: Phase.TRANSITION, S.TRACKING: Phase.TRACKING, S.END_HOLD: Phase.END_HOLD,
    S.LEVEL: Phase.FAILSAFE_LEVEL, S.LEVEL_IN_OFFBOARD: Phase.FAILSAFE_LEVEL,
    S.STOPPED: Phase.STOPPED, S.RELEASED: Phase.STOPPED,
}

STREAMING = frozenset({S.PRESTREAM, S.PRESTREAM_IN_OFFBOARD, S.OFFBOARD_ENTRY, S.OFFBOARD_CONFIRMED,
                       S.TRANSITION, S.TRACKING, S.END_HOLD, S.LEVEL, S.LEVEL_IN_OFFBOARD})
# the vehicle has flown (or may still fly) the service's setpoints in its offboard mode
IN_OFFBOARD = frozenset({S.PRESTREAM_IN_OFFBOARD, S.OFFBOARD_CONFIRMED, S.TRANSITION, S.TRACKING,
                         S.END_HOLD, S.LEVEL_IN_OFFBOARD, S.STOPPED, S.RELEASED})
LEVEL = frozenset({S.LEVEL, S.LEVEL_IN_OFFBOARD})
# the geofence is checked while the vehicle flies to, along or at the end of the trajectory
GEOFENCED = frozenset({S.TRANSITION, S.TRACKING, S.END_HOLD})
# the hover-thrust estimate fuses the vertical response only while the autopilot flies our thrust
HOVER_FUSED = GEOFENCED

# (state, event) -> next state. Every row is tested; any pair not here is ignored.
TRANSITIONS: dict[tuple[State, Event], State] = {
    (S.IDLE, E.START_STREAM): S.PRESTREAM,
    (S.IDLE, E.TAKEOVER): S.RELEASED,

    (S.PRESTREAM, E.ASK_OFFBOARD): S.OFFBOARD_ENTRY,
    (S.PRESTREAM, E.OFFBOARD_SEEN): S.PRESTREAM_IN_OFFBOARD,
    (S.PRESTREAM, E.HOLD_HERE): S.PRESTREAM,
    (S.PRESTREAM, E.GO_LEVEL): S.LEVEL,
    (S.PRESTREAM, E.TAKEOVER): S.RELEASED,
    (S.PRESTREAM, E.STOP): S.STOPPED,

    (S.PRESTREAM_IN_OFFBOARD, E.ASK_OFFBOARD): S.OFFBOARD_CONFIRMED,
    (S.PRESTREAM_IN_OFFBOARD, E.HOLD_HERE): S.PRESTREAM_IN_OFFBOARD,
    (S.PRESTREAM_IN_OFFBOARD, E.GO_LEVEL): S.LEVEL_IN_OFFBOARD,
    (S.PRESTREAM_IN_OFFBOARD, E.LEFT_OFFBOARD): S.RELEASED,
    (S.PRESTREAM_IN_OFFBOARD, E.TAKEOVER): S.RELEASED,
    (S.PRESTREAM_IN_OFFBOARD, E.STOP): S.STOPPED,

    (S.OFFBOARD_ENTRY, E.OFFBOARD_SEEN): S.OFFBOARD_CONFIRMED,
    (S.OFFBOARD_ENTRY, E.HOLD_HERE): S.OFFBOARD_ENTRY,
    (S.OFFBOARD_ENTRY, E.GO_LEVEL): S.LEVEL,
    (S.OFFBOARD_ENTRY, E.TAKEOVER): S.RELEASED,
    (S.OFFBOARD_ENTRY, E.STOP): S.STOPPED,

    (S.OFFBOARD_CONFIRMED, E.BEGIN_TRANSITION): S.TRANSITION,
    (S.OFFBOARD_CONFIRMED, E.HOLD_HERE): S.OFFBOARD_CONFIRMED,
    (S.OFFBOARD_CONFIRMED, E.GO_LEVEL): S.LEVEL_IN_OFFBOARD,
    (S.OFFBOARD_CONFIRMED, E.LEFT_OFFBOARD): S.RELEASED,
    (S.OFFBOARD_CONFIRMED, E.TAKEOVER): S.RELEASED,
    (S.OFFBOARD_CONFIRMED, E.STOP): S.STOPPED,

    (S.TRANSITION, E.REACHED_START): S.TRACKING,
    (S.TRANSITION, E.HOLD_HERE): S.END_HOLD,
    (S.TRANSITION, E.GO_LEVEL): S.LEVEL_IN_OFFBOARD,
    (S.TRANSITION, E.LEFT_OFFBOARD): S.RELEASED,
    (S.TRANSITION, E.TAKEOVER): S.RELEASED,
    (S.TRANSITION, E.STOP): S.STOPPED,

    (S.TRACKING, E.TRAJECTORY_DONE): S.END_HOLD,
    (S.TRACKING, E.HOLD_HERE): S.END_HOLD,
    (S.TRACKING, E.GO_LEVEL): S.LEVEL_IN_OFFBOARD,
    (S.TRACKING, E.LEFT_OFFBOARD): S.RELEASED,
    (S.TRACKING, E.TAKEOVER): S.RELEASED,
    (S.TRACKING, E.STOP): S.STOPPED,

    (S.END_HOLD, E.HOLD_HERE): S.END_HOLD,
    (S.END_HOLD, E.GO_LEVEL): S.LEVEL_IN_OFFBOARD,
    (S.END_HOLD, E.LEFT_OFFBOARD): S.RELEASED,
    (S.END_HOLD, E.TAKEOVER): S.RELEASED,
    (S.END_HOLD, E.STOP): S.STOPPED,

    (S.LEVEL, E.OFFBOARD_SEEN): S.LEVEL_IN_OFFBOARD,
    (S.LEVEL, E.GO_LEVEL): S.LEVEL,
    (S.LEVEL, E.HOLD_SEEN): S.RELEASED,
    (S.LEVEL, E.TAKEOVER): S.RELEASED,
    (S.LEVEL, E.STOP): S.STOPPED,

    (S.LEVEL_IN_OFFBOARD, E.GO_LEVEL): S.LEVEL_IN_OFFBOARD,
    (S.LEVEL_IN_OFFBOARD, E.LEFT_OFFBOARD): S.RELEASED,
    (S.LEVEL_IN_OFFBOARD, E.TAKEOVER): S.RELEASED,
    (S.LEVEL_IN_OFFBOARD, E.STOP): S.STOPPED,

    (S.STOPPED, E.TAKEOVER): S.RELEASED,
    (S.RELEASED, E.TAKEOVER): S.RELEASED,
}

Listener = Callable[[State, Event, State], None]


class FlightMachine:
    """Runs :data:`TRANSITIONS`. Synchronous, no clock: the service fires the events."""

    def __init__(self, state: State = State.IDLE, listener: Listener | None = None):
        self.state = state
        self.history: list[tuple[State, Event, State]] = []   # every transition taken, in order
        self._listener = listener

    def can(self, event: Event) -> bool:
        return (self.state, event) in TRANSITIONS

    def fire(self, event: Event) -> State | None:
        """Take the table's row for (state, event); returns the new state, or None (no row:
        the event is ignored and the state stays)."""
        new = TRANSITIONS.get((self.state, event))
        if new is None:
            return None
        old = self.state
        self.state = new
        self.history.append((old, event, new))
        if self._listener is not None:
            self._listener(old, event, new)
        return new

    def happened(self, event: Event) -> bool:
        """Whether a transition by ``event`` was ever taken (e.g. the trajectory was flown)."""
        return any(e is event for _, e, _ in self.history)


def markdown_table() -> str:
    """:data:`TRANSITIONS` as the markdown table docs/service.md shows (one row per transition)."""
    lines = ["| state | event | next state |", "|---|---|---|"]
    lines += [f"| {s.name} | {e.name} | {n.name} |" for (s, e), n in TRANSITIONS.items()]
    return "\n".join(lines)


def mermaid() -> str:
    """:data:`TRANSITIONS` as the mermaid stateDiagram docs/service.md draws."""
    lines = ["stateDiagram-v2", "    [*] --> IDLE"]
    lines += [f"    {s.name} --> {n.name}: {e.name}" for (s, e), n in TRANSITIONS.items()]
    return "\n".join(lines)
