"""MAVSDK 4 (the real library, as the companion uses it) against the plant over free loopback
ports, in real time: discovery, every telemetry stream at its rate, parameters, arming, takeoff,
OFFBOARD through ``Offboard.set_attitude`` and through quaternion SET_ATTITUDE_TARGET sent with
MavlinkDirect, a yaw change given as a quaternion, the offboard-loss failsafe, landing, disarm;
and the same link over a serial line (a pty).
"""
from __future__ import annotations

import asyncio
import json
import math
import time

import pytest

from companion.core import quaternion as quat
from tests.hil.conftest import collect, mavsdk_system, wait_for

pytestmark = [pytest.mark.hil, pytest.mark.timeout(120)]

from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync, MavlinkMessage  # noqa: E402
from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync  # noqa: E402
from mavsdk.plugins.mavlink_direct import MavlinkDirect  # noqa: E402

Z410_HOVER = 1.4 * 9.80665 / 36.0       # the vehicle's hover thrust (configs/vehicles/z410.yaml)


async def _takeoff(tel: TelemetryAsync, act: ActionAsync, alt_m: float = 2.5) -> None:
    await wait_for(lambda: _health_armable(tel), 5.0)
    await act.arm()
    await act.takeoff()
    await wait_for(lambda: _mode_is(tel, FlightMode.HOLD, min_alt=alt_m - 0.3), 15.0)


async def _health_armable(tel):
    return (await tel.health()).is_armable


# The interface tests below hold positions to centimetres: they fly on the truth (the default
# scenario's EKF2-like estimate wanders by decimetres, hil/estimator.py, tested on its own).
IDEAL_ESTIMATE = {"estimator": {"enabled": False}}


async def _mode_is(tel, mode, min_alt=None):
    if await tel.flight_mode() != mode:
        return False
    if min_alt is not None:
        return -(await tel.position_velocity_ned()).position.down_m >= min_alt
    return True


async def _land_and_disarm(tel, act) -> None:
    await act.land()
    await wait_for(lambda: _not_armed(tel), 20.0)
    assert abs((await tel.position_velocity_ned()).position.down_m) < 0.05


async def _not_armed(tel):
    return not await tel.armed()


async def test_mavsdk_reads_every_telemetry_stream_at_its_rate(plant_factory):
    # GIVEN a plant and MAVSDK connected to it on a free loopback port
    h = plant_factory()
    async with mavsdk_system(h) as (_, system):
        tel = TelemetryAsync(system)
        await asyncio.sleep(1.0)
        # WHEN every stream is read for 3 s at once
        streams = {
            "attitude_quaternion": (tel.subscribe_attitude_quaternion(), 100),   # ATTITUDE_QUATERNION
            "attitude_euler": (tel.subscribe_attitude_euler(), 100),             # ATTITUDE (+ quaternion)
            "position_velocity_ned": (tel.subscribe_position_velocity_ned(), 30),  # LOCAL_POSITION_NED
            "odometry": (tel.subscribe_odometry(), 30),                          # ODOMETRY
            "position": (tel.subscribe_position(), 50),                          # GLOBAL_POSITION_INT
            "altitude": (tel.subscribe_altitude(), 10),                          # ALTITUDE
            "landed_state": (tel.subscribe_landed_state(), 5),                   # EXTENDED_SYS_STATE
            "battery": (tel.subscribe_battery(), 1),                             # BATTERY_STATUS / SYS_STATUS
            "home": (tel.subscribe_home(), 0.5),                                 # HOME_POSITION
        }
        results = await asyncio.gather(*(collect(gen, 3.0) for gen, _ in streams.values()))
        # THEN each arrives at (at least) its PX4 SITL rate, not wildly above it
        rates = {name: len(r) / 3.0 for name, r in zip(streams, results)}
        for (name, (_, hz)) in streams.items():
            assert rates[name] >= 0.6 * hz, (name, rates)
            if hz >= 5 and name != "attitude_euler":
                assert rates[name] <= 1.5 * hz, (name, rates)
        # AND the values make sense: a unit quaternion, the home of the scenario, on the ground
        q = results[0][-1][1]
        assert math.isclose(q.w ** 2 + q.x ** 2 + q.y ** 2 + q.z ** 2, 1.0, rel_tol=1e-5)
        home = results[list(streams).index("home")][-1][1]
        assert home.latitude_deg == pytest.approx(47.397742, abs=1e-6)
        assert home.absolute_altitude_m == pytest.approx(488.0, abs=0.01)
        assert results[list(streams).index("landed_state")][-1][1] == LandedState.ON_GROUND
        health = await tel.health()
        assert health.is_armable and health.is_local_position_ok and health.is_home_position_ok
        # AND AUTOPILOT_VERSION, which MAVSDK requested at connect, says PX4 v1.15
        from mavsdk.asyncio.plugins.info import InfoAsync
        version = await InfoAsync(system).get_version()
        assert (version.flight_sw_major, version.flight_sw_minor) == (1, 15)


async def test_mavsdk_reads_and_sets_parameters(plant_factory):
    h = plant_factory()
    async with mavsdk_system(h) as (_, system):
        par = ParamAsync(system)
        # WHEN MAVSDK reads the parameters the companion uses
        hover = await par.get_param_float("MPC_THR_HOVER")
        loss_t = await par.get_param_float("COM_OF_LOSS_T")
        action = await par.get_param_int("COM_OBL_RC_ACT")
        # THEN they carry the PX4 defaults, MPC_THR_HOVER the vehicle's hover thrust
        assert hover == pytest.approx(Z410_HOVER, abs=1e-4)
        assert loss_t == pytest.approx(1.0) and action == 0
        # AND a set is read back, and the whole list holds them
        await par.set_param_float("MIS_TAKEOFF_ALT", 3.5)
        assert await par.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(3.5)
        await par.set_param_int("COM_OBL_RC_ACT", 5)
        assert await par.get_param_int("COM_OBL_RC_ACT") == 5
        all_params = await par.get_all_params()
        names = {p.name for p in all_params.float_params} | {p.name for p in all_params.int_params}
        assert {"MIS_TAKEOFF_ALT", "MPC_THR_HOVER", "COM_OF_LOSS_T", "COM_OBL_RC_ACT"} <= names


async def test_mavsdk_arms_takes_off_flies_offboard_set_attitude_holds_altitude_lands_and_disarms(plant_factory):
    h = plant_factory(overrides=IDEAL_ESTIMATE)
    async with mavsdk_system(h) as (_, system):
        tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        # GIVEN a vehicle hovering after a takeoff to MIS_TAKEOFF_ALT
        await _takeoff(tel, act)
        await wait_for(lambda: _landed_state_is(tel, LandedState.IN_AIR), 2.5)   # 1 Hz once Action exists
        # WHEN offboard starts with Offboard.set_attitude at the hover thrust
        await off.set_attitude(Attitude(0.0, 0.0, 0.0, Z410_HOVER))
        await off.start()
        await wait_for(lambda: _mode_is(tel, FlightMode.OFFBOARD), 3.0)
        z0 = (await tel.position_velocity_ned()).position.down_m
        await asyncio.sleep(3.0)
        # THEN it is still in OFFBOARD and holds its altitude
        assert await tel.flight_mode() == FlightMode.OFFBOARD
        pv = await tel.position_velocity_ned()
        assert abs(pv.position.down_m - z0) < 0.3 and abs(pv.velocity.down_m_s) < 0.2
        # AND a small climb thrust climbs
        await off.set_attitude(Attitude(0.0, 0.0, 0.0, Z410_HOVER * 1.15))
        await asyncio.sleep(1.5)
        assert (await tel.position_velocity_ned()).velocity.down_m_s < -0.2
        # WHEN offboard stops (HOLD) and it lands THEN it touches down and disarms itself
        await off.stop()
        await wait_for(lambda: _mode_is(tel, FlightMode.HOLD), 3.0)
        await _land_and_disarm(tel, act)


async def test_quaternion_setpoints_through_mavlink_direct_turn_the_vehicle_and_their_loss_ends_offboard(plant_factory):
    h = plant_factory(overrides=IDEAL_ESTIMATE)
    async with mavsdk_system(h) as (_, system):
        tel, act = TelemetryAsync(system), ActionAsync(system)
        direct = MavlinkDirectAsync(system)
        sync_direct = MavlinkDirect(system._system)     # the 4 us send path (mavsdk-notes)
        await _takeoff(tel, act)
        q_sp = [1.0, 0.0, 0.0, 0.0]
        streaming = True

        async def stream():
            while streaming:
                fields = {"time_boot_ms": 0, "type_mask": 7, "q": q_sp, "body_roll_rate": 0.0,
                          "body_pitch_rate": 0.0, "body_yaw_rate": 0.0, "thrust": Z410_HOVER,
                          "thrust_body": [0.0, 0.0, 0.0]}
                sync_direct.send_message(MavlinkMessage(message_name="SET_ATTITUDE_TARGET", target_system_id=1,
                                                        target_component_id=1, fields_json=json.dumps(fields)))
                await asyncio.sleep(0.02)
        task = asyncio.create_task(stream())
        try:
            # GIVEN a second of quaternion setpoints, WHEN OFFBOARD is asked for with DO_SET_MODE
            await asyncio.sleep(1.2)
            ack = await direct.send_command(MavlinkMessage(
                message_name="COMMAND_LONG", target_system_id=1, target_component_id=1,
                fields_json=json.dumps({"target_system": 1, "target_component": 1, "command": 176,
                                        "confirmation": 0, "param1": 129, "param2": 6, "param3": 0,
                                        "param4": 0, "param5": 0, "param6": 0, "param7": 0})))
            assert json.loads(ack.fields_json)["result"] == 0
            await wait_for(lambda: _mode_is(tel, FlightMode.OFFBOARD), 3.0)
            # WHEN the quaternion turns to a 90 degree heading
            q_sp = [float(v) for v in quat.from_euler(0.0, 0.0, math.radians(90.0))]
            await asyncio.sleep(3.0)
            # THEN the heading follows, level, at the same altitude
            e = await tel.attitude_euler()
            assert e.yaw_deg == pytest.approx(90.0, abs=4.0)
            assert abs(e.roll_deg) < 3.0 and abs(e.pitch_deg) < 3.0
            z_before = (await tel.position_velocity_ned()).position.down_m
            assert z_before == pytest.approx(-2.5, abs=0.5)
            # WHEN the setpoints stop (the companion stalls)
            streaming = False
            await task
            t_stop = time.monotonic()
            await wait_for(lambda: _mode_not(tel, FlightMode.OFFBOARD), 1.0 + 2.0)
            left_after = time.monotonic() - t_stop
            # THEN it left OFFBOARD after COM_OF_LOSS_T (1 s) plus a margin, into POSCTL
            # (COM_OBL_RC_ACT 0), and it does not fall
            assert left_after >= 0.8
            assert await tel.flight_mode() == FlightMode.POSCTL
            await asyncio.sleep(2.0)
            assert abs((await tel.position_velocity_ned()).position.down_m - z_before) < 0.5
            assert await tel.flight_mode() == FlightMode.POSCTL       # no return to OFFBOARD
        finally:
            streaming = False
            await task
        await _land_and_disarm(tel, act)


async def _landed_state_is(tel, state):
    return await tel.landed_state() == state


async def _mode_not(tel, mode):
    return await tel.flight_mode() != mode


async def test_mavsdk_connects_over_a_serial_line(plant_factory):
    # GIVEN the plant on the master side of a pty, MAVSDK on serial:///dev/pts/N:921600
    h = plant_factory(connect="pty")
    assert h.address.startswith("serial:///dev/pts/")
    async with mavsdk_system(h) as (_, system):
        tel, act = TelemetryAsync(system), ActionAsync(system)
        # THEN attitude flows and commands are answered over it
        got = await collect(tel.subscribe_attitude_quaternion(), 2.0)
        assert len(got) >= 100
        await wait_for(lambda: _health_armable(tel), 5.0)
        await act.arm()
        await wait_for(tel.armed, 2.5)                 # HEARTBEAT at 1 Hz carries it
        await act.disarm()
        await wait_for(lambda: _not_armed(tel), 3.0)


async def test_an_in_process_plant_serves_mavsdk_and_shows_its_true_state(plant_factory):
    # GIVEN the plant in a thread of this process (white-box access for tests)
    h = plant_factory(in_process=True)
    async with mavsdk_system(h) as (_, system):
        tel, act = TelemetryAsync(system), ActionAsync(system)
        await wait_for(lambda: _health_armable(tel), 5.0)
        # WHEN MAVSDK arms THEN the plant object itself is armed
        await act.arm()
        assert h.plant.autopilot.armed
        await act.disarm()
        assert not h.plant.autopilot.armed


async def test_the_companions_link_hands_a_late_heartbeat_subscriber_the_heartbeat_it_holds(plant_factory):
    # GIVEN the companion's MAVSDK link connected to the plant, and no HEARTBEAT subscriber for
    # longer than the heartbeat's period (PX4's 1 Hz): heartbeats went by unseen
    from companion.service.link import LinkError
    from companion.service.mavsdk_adapter import MavsdkLink
    from companion.service.modes import decode_heartbeat

    h = plant_factory()
    for attempt in range(3):
        link = MavsdkLink()
        try:
            await link.connect(h.address, 20.0)
            break
        except LinkError as exc:
            link.close()
            if attempt == 2 or "cannot open" not in str(exc):
                raise
            h.restart_on_new_port()        # the free port was taken meanwhile: new port
    try:
        await asyncio.sleep(1.5)
        subscribed = link.clock.now()
        # WHEN a subscriber comes
        stream = link.stream("HEARTBEAT")
        try:
            rx, f = await asyncio.wait_for(stream.__anext__(), 10.0)
            rx2, _ = await asyncio.wait_for(stream.__anext__(), 10.0)
        finally:
            await stream.aclose()
        # THEN it is handed the heartbeat the link holds, stamped when it arrived (before the
        # subscription), then the next one: the vehicle's mode and armed state from the start
        assert rx < subscribed < rx2
        md = decode_heartbeat(f["autopilot"], f["base_mode"], f["custom_mode"])
        assert md.autopilot == "px4" and not md.armed and not md.mode.startswith("UNKNOWN")
    finally:
        link.close()
