"""Who has the vehicle: the service's takeover rules and its command guard.

No equation of the paper: this is the project's rule that the pilot's mode switch always wins.
Synchronous and pure (no I/O, no clock): the heartbeat handler asks :meth:`Ownership.on_heartbeat`
and every command goes through :meth:`Ownership.check` first.

The service's claim on the vehicle goes through four states:

============  ===================================================================================
UNCLAIMED     before the arm request: the vehicle is not the service's; nothing may be commanded
OURS          from the arm request on, while the heartbeat shows a mode the service set or left
              the vehicle in (``our_modes``: the mode at arming, then the take-off's, then
              OFFBOARD, HOLD or LAND once asked for and shown) or has just asked for (``pending``)
LANDING       as OURS, and a disarm is expected (LAND or a disarm command was sent)
TAKEN         final: the heartbeat showed a mode the service did not set while armed, or a disarm
              it did not ask for (a kill switch), or the sequence found the vehicle elsewhere.
              The pilot (or the autopilot's own failsafe) has it: no command ever again.
============  ===================================================================================
"""
from __future__ import annotations

from enum import Enum

from companion.service.link import LinkError
from companion.service.modes import ModeState

# the heartbeat's names of the service's generic modes on ArduCopter (PX4 uses the generic ones)
ARDUPILOT_MODES = {"OFFBOARD": "GUIDED", "HOLD": "BRAKE"}


class Owner(str, Enum):
    UNCLAIMED = "unclaimed"
    OURS = "ours"
    LANDING = "landing"
    TAKEN = "taken"


class NotOurs(LinkError):
    """A command was withheld: the vehicle is not (or no longer) the service's to command."""

    def __init__(self, what: str, why: str):
        super().__init__(f"{what} not sent: {why}")
        self.what = what
        self.why = why


class Ownership:
    def __init__(self, autopilot: str = "px4"):
        self.autopilot = autopilot          # set once the link knows it ("px4" | "ardupilot" | ...)
        self.state = Owner.UNCLAIMED
        self.our_modes: set[str] = set()    # modes the service set, or left the vehicle in
        self.pending: set[str] = set()      # modes the service has just asked for

    # -------------------------------------------------------------- names
    def ap_mode(self, generic: str) -> str:
        """The heartbeat's name of one of the service's generic modes on this autopilot."""
        return ARDUPILOT_MODES.get(generic, generic) if self.autopilot == "ardupilot" else generic

    def takeoff_modes(self) -> set[str]:
        """The modes a take-off leaves the vehicle in: PX4 climbs in TAKEOFF and then holds;
        ArduCopter takes off in GUIDED."""
        return {"GUIDED"} if self.autopilot == "ardupilot" else {"TAKEOFF", "HOLD"}

    # -------------------------------------------------------------- state
    @property
    def claimed(self) -> bool:
        """The service has asked to arm (whether or not it still has the vehicle)."""
        return self.state is not Owner.UNCLAIMED

    @property
    def taken(self) -> bool:
        return self.state is Owner.TAKEN

    def claim(self, mode_now: str | None) -> None:
        """The arm request goes out: the vehicle is the service's, in the mode it is in now."""
        self.our_modes = {mode_now} if mode_now is not None else set()
        self.state = Owner.OURS

    def expect(self, modes) -> None:
        """Modes the service's next command will put the vehicle in (pending until shown)."""
        self.pending = set(modes)

    def asked(self, generic: str) -> None:
        """A mode command (DO_SET_MODE, HOLD, LAND) for ``generic`` goes out."""
        self.pending = {self.ap_mode(generic)}

    def refused(self) -> None:
        """The mode command was refused: nothing is pending."""
        self.pending = set()

    def settle(self, modes) -> None:
        """From now on only ``modes`` are the service's (in the air: no longer the pre-arm one)."""
        self.our_modes = set(modes)
        self.pending = set()

    def expect_disarm(self) -> None:
        if self.state is Owner.OURS:
            self.state = Owner.LANDING

    def take(self) -> None:
        """The pilot (or the autopilot) has the vehicle: final."""
        self.state = Owner.TAKEN

    def is_ours(self, mode: ModeState | None) -> bool:
        """The heartbeat shows a mode the service set or left the vehicle in."""
        return mode is not None and mode.mode in self.our_modes

    # -------------------------------------------------------------- the rules
    def on_heartbeat(self, prev: ModeState | None, mode: ModeState, during: str) -> str | None:
        """The takeover this heartbeat shows (its detail), or None. A pending mode it shows
        becomes the service's. ``during`` names the flight's phase for the detail."""
        if self.state not in (Owner.OURS, Owner.LANDING):
            return None
        if mode.mode in self.pending:
            self.our_modes = set(self.pending)
            self.pending = set()
        elif mode.armed and mode.mode not in self.our_modes:
            return f"vehicle switched to {mode.mode} during {during}"
        if prev is not None and prev.armed and not mode.armed and self.state is not Owner.LANDING:
            return f"vehicle disarmed during {during}"
        return None

    def may_command(self, mode: ModeState | None) -> bool:
        """True while the vehicle is the service's: claimed, not taken, and in a mode the service
        set or left it in (or one it has just asked for)."""
        return (self.state in (Owner.OURS, Owner.LANDING) and mode is not None
                and (mode.mode in self.our_modes or mode.mode in self.pending))

    def check(self, what: str, mode: ModeState | None) -> None:
        """The command guard: raises :class:`NotOurs` (saying why) unless the service may command."""
        if self.may_command(mode):
            return
        shown = mode.mode if mode is not None else "unknown"
        why = ("the pilot has the vehicle" if self.taken else
               "the vehicle is not the service's" if not self.claimed else
               f"the vehicle is in {shown}, a mode the service did not set")
        raise NotOurs(what, why)
