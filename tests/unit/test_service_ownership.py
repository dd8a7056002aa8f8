"""Who has the vehicle: the takeover rules and the command guard, without asyncio."""
import pytest

from companion.service.modes import ModeState
from companion.service.ownership import NotOurs, Owner, Ownership


def hb(mode, armed=True):
    return ModeState(autopilot="px4", mode=mode, armed=armed, custom_mode=0, base_mode=1 | (128 if armed else 0))


def test_before_the_arm_request_nothing_may_be_commanded_and_no_heartbeat_is_a_takeover():
    o = Ownership()
    assert not o.claimed and not o.may_command(hb("POSCTL", armed=False))
    assert o.on_heartbeat(None, hb("POSCTL"), "IDLE") is None
    with pytest.raises(NotOurs, match="not the service's") as err:
        o.check("HOLD", hb("POSCTL"))
    assert err.value.what == "HOLD" and str(err.value).startswith("HOLD not sent: ")


def test_a_mode_the_service_did_not_set_while_armed_is_a_takeover():
    o = Ownership()
    o.claim("POSCTL")
    o.expect(o.takeoff_modes())
    assert o.on_heartbeat(hb("POSCTL", False), hb("TAKEOFF"), "IDLE") is None   # pending -> ours
    assert o.our_modes == {"TAKEOFF", "HOLD"} and o.pending == set()
    o.settle(o.takeoff_modes())
    assert o.on_heartbeat(hb("TAKEOFF"), hb("HOLD"), "PRESTREAM") is None
    assert o.on_heartbeat(hb("HOLD"), hb("POSCTL"), "PRESTREAM") == "vehicle switched to POSCTL during PRESTREAM"


def test_a_mode_asked_for_becomes_the_services_once_shown_and_the_old_ones_do_not_stay():
    o = Ownership()
    o.claim("POSCTL")
    o.settle({"HOLD"})
    o.asked("OFFBOARD")
    assert o.may_command(hb("HOLD")) and o.may_command(hb("OFFBOARD"))
    assert o.on_heartbeat(hb("HOLD"), hb("OFFBOARD"), "OFFBOARD_ENTRY") is None
    assert o.our_modes == {"OFFBOARD"}
    # now HOLD is not the service's until asked for again
    assert o.on_heartbeat(hb("OFFBOARD"), hb("HOLD"), "TRACKING") == "vehicle switched to HOLD during TRACKING"
    o.asked("HOLD")
    assert o.on_heartbeat(hb("OFFBOARD"), hb("HOLD"), "END_HOLD") is None


def test_a_refused_mode_command_leaves_nothing_pending():
    o = Ownership()
    o.claim("HOLD")
    o.asked("OFFBOARD")
    o.refused()
    assert o.pending == set() and not o.may_command(hb("OFFBOARD"))


def test_a_disarm_is_a_takeover_unless_the_service_expects_one():
    o = Ownership()
    o.claim("HOLD")
    assert o.on_heartbeat(hb("HOLD"), hb("HOLD", armed=False), "TRACKING") == "vehicle disarmed during TRACKING"
    o.asked("LAND")
    o.expect_disarm()
    assert o.state is Owner.LANDING
    assert o.on_heartbeat(hb("HOLD"), hb("LAND"), "STOPPED") is None
    assert o.on_heartbeat(hb("LAND"), hb("LAND", armed=False), "STOPPED") is None


def test_once_taken_the_vehicle_is_never_commanded_again():
    o = Ownership()
    o.claim("HOLD")
    o.take()
    assert o.taken and o.claimed and not o.may_command(hb("HOLD"))
    o.asked("HOLD")       # nothing revives the claim
    assert not o.may_command(hb("HOLD"))
    assert o.on_heartbeat(hb("HOLD"), hb("POSCTL"), "TRACKING") is None      # reported once
    with pytest.raises(NotOurs, match="the pilot has the vehicle"):
        o.check("LAND", hb("HOLD"))


def test_the_guard_names_the_mode_the_service_did_not_set():
    o = Ownership()
    o.claim("HOLD")
    with pytest.raises(NotOurs, match="in POSCTL, a mode the service did not set"):
        o.check("DO_SET_MODE HOLD", hb("POSCTL"))
    with pytest.raises(NotOurs, match="in unknown"):
        o.check("HOLD", None)
    o.check("HOLD", hb("HOLD"))     # ours: no exception


def test_ardupilot_names_its_own_modes():
    o = Ownership("ardupilot")
    assert (o.ap_mode("OFFBOARD"), o.ap_mode("HOLD"), o.ap_mode("LAND")) == ("GUIDED", "BRAKE", "LAND")
    assert o.takeoff_modes() == {"GUIDED"}
    o.claim("LOITER")
    o.asked("HOLD")
    assert o.pending == {"BRAKE"}
