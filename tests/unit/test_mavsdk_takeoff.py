"""MavsdkLink.takeoff on a lossy link: the take-off altitude (an idempotent parameter write on PX4)
is written again when its echo was lost, and a real refusal still stands.

MAVSDK's Action plugin is replaced by a fake that answers each call through its callback as
MAVSDK does: the plant cannot lose exactly the echoes of one parameter write on demand."""
import asyncio

import pytest
from mavsdk.plugins.action import ActionResult

from companion.service import mavsdk_adapter
from companion.service.link import CommandDenied


class FakeAction:
    """Answers set_takeoff_altitude with the given results in turn, then SUCCESS; records calls."""

    def __init__(self, altitude_results):
        self.altitude_results = list(altitude_results)
        self.calls: list[tuple[str, float | None]] = []

    def set_takeoff_altitude_async(self, altitude_m, cb):
        self.calls.append(("set_takeoff_altitude", altitude_m))
        cb(self.altitude_results.pop(0) if self.altitude_results else ActionResult.SUCCESS, None)

    def takeoff_async(self, cb):
        self.calls.append(("takeoff", None))
        cb(ActionResult.SUCCESS, None)


def fly_takeoff(action: FakeAction):
    link = mavsdk_adapter.MavsdkLink()
    link._action = action
    asyncio.run(asyncio.wait_for(link.takeoff(2.5), 5.0))


def test_a_takeoff_altitude_write_whose_echoes_were_lost_is_written_again_then_takes_off():
    # GIVEN a link that lost the echo of the first two writes (MAVSDK: TIMEOUT, PARAMETER_ERROR)
    action = FakeAction([ActionResult.TIMEOUT, ActionResult.PARAMETER_ERROR])
    # WHEN the service takes off
    fly_takeoff(action)
    # THEN the altitude is written three times, the same value, and the take-off follows once
    assert action.calls == [("set_takeoff_altitude", 2.5)] * 3 + [("takeoff", None)]


def test_a_takeoff_altitude_write_that_never_gets_an_echo_is_given_up_and_no_takeoff_is_sent():
    # GIVEN a link that loses every echo
    action = FakeAction([ActionResult.TIMEOUT] * 10)
    # WHEN the service takes off, THEN the last refusal stands after the allowed tries
    with pytest.raises(CommandDenied, match="set takeoff altitude: TIMEOUT"):
        fly_takeoff(action)
    assert action.calls == [("set_takeoff_altitude", 2.5)] * mavsdk_adapter.TAKEOFF_ALTITUDE_TRIES


def test_a_refused_takeoff_altitude_is_not_retried():
    # GIVEN an autopilot that refuses the value (not a lost echo)
    action = FakeAction([ActionResult.INVALID_ARGUMENT])
    # WHEN the service takes off, THEN the refusal stands at once and nothing more is sent
    with pytest.raises(CommandDenied, match="INVALID_ARGUMENT"):
        fly_takeoff(action)
    assert action.calls == [("set_takeoff_altitude", 2.5)]
