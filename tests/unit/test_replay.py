"""companion replay: recorded flights through the real flight service on a virtual clock, compared
with the setpoints they recorded; bad flight logs refused with exit status 2 and one line; the
config's provenance; --into-plant (when the plant's open-loop driver is in this checkout)."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from companion import report
from companion.replay import compare as cp
from companion.replay.recording import load_flight
from companion.replay.replay import replay
from companion.replay.tlog import read_tlog

REPO = Path(__file__).resolve().parents[2]
FLIGHTS = REPO / "tests" / "data" / "flights"
ALL = ("spiral", "failsafe-silence", "ardupilot-spiral", "px4-sih-spiral-attitude", "spiral-rates")
JSON_KEYS = {"log", "setpoints", "max_quat_angle_rad", "max_thrust_diff", "max_rate_diff_rad_s",
             "first_divergence_s", "failsafes", "config"}


def run_cli(*args, timeout=300) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    env.pop("COMPANION_CONFIG_DIR", None)
    return subprocess.run([sys.executable, "-m", "companion", "replay", *map(str, args)], cwd=REPO,
                          capture_output=True, text=True, timeout=timeout, env=env)


def _compare(run, **thresholds) -> cp.Comparison:
    recorded = [(t.tau, t.msg.fields) for t in run.tl.sent]
    return cp.compare(recorded, run.sent, run.tl.step_s, cp.Thresholds(**thresholds))


_CACHE: dict = {}


def _replayed(name: str):
    if name not in _CACHE:
        _CACHE[name] = replay(FLIGHTS / name)
    return _CACHE[name]


# ------------------------------------------------------------------------------------------------
# reproduction
# ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ALL)
def test_replay_reproduces_every_committed_flights_setpoints(name):
    # GIVEN a flight flown by companion fly (on the plant, or on PX4 SITL for the reference)
    # WHEN its telemetry drives the flight service again
    run = _replayed(name)
    c = _compare(run)
    # THEN every recorded setpoint comes out again, to the float32 of the wire
    assert c.n_recorded == c.n_replayed == c.n > 1000
    assert c.max_quat_angle_rad <= 1e-6
    assert c.max_thrust_diff <= 1e-6
    assert c.first_divergence_s is None
    # and the replayed service went through the same failsafes as the recorded one
    recorded = [e for e in (json.loads(x) for x in (FLIGHTS / name / "events.jsonl").read_text().splitlines())
                if e.get("event") == "failsafe"]
    assert [f["failsafe"] for f in run.failsafes] == [e["failsafe"] for e in recorded]


def test_a_body_rate_flight_replays_its_rates():
    # GIVEN a flight with --inner-loop companion (body rates + thrust)
    c = _compare(_replayed("spiral-rates"))
    # THEN the rates are compared, and come out again
    assert c.max_rate_diff_rad_s is not None and c.max_rate_diff_rad_s <= 1e-6
    sent_rates = np.isfinite(c.rates_rec).all(axis=1)
    assert sent_rates.sum() > 1000 and np.abs(c.rates_rec[sent_rates]).max() > 0.05
    # (the failsafe's level setpoints at the end are attitude setpoints: no rates)
    assert np.array_equal(sent_rates, np.isfinite(c.rates_rep).all(axis=1))


def test_the_failsafe_flight_replays_its_stale_telemetry_failsafe():
    run = _replayed("failsafe-silence")
    assert [f["failsafe"] for f in run.failsafes] == ["stale_telemetry"]
    # the level setpoints after it are replayed too (the flight's last setpoints are FAILSAFE_LEVEL)
    phases = np.array([r[3] for r in run.rows])
    assert phases[-1] == 6 and np.sum(phases == 6) > 10


def test_replay_is_deterministic_bit_for_bit():
    a = replay(FLIGHTS / "spiral")
    b = replay(FLIGHTS / "spiral")
    keys = ("type_mask", "q", "thrust", "body_roll_rate", "body_pitch_rate", "body_yaw_rate")
    assert len(a.sent) == len(b.sent)
    for (ta, fa), (tb, fb) in zip(a.sent, b.sent):
        assert ta == tb
        assert [fa[k] for k in keys] == [fb[k] for k in keys]
    assert a.rows and [r[4:40] for r in a.rows] == [r[4:40] for r in b.rows]


def test_replay_never_opens_a_connection(monkeypatch):
    import socket
    opened = []
    real = socket.socket

    def spy(*args, **kw):
        opened.append(args)
        return real(*args, **kw)

    monkeypatch.setattr(socket, "socket", spy)
    run = replay(FLIGHTS / "ardupilot-spiral")
    assert run.sent
    # the event loop's own self-pipe is a socketpair, not a connection to anything
    assert all(a[:1] != (socket.AF_INET,) and a[:1] != (socket.AF_INET6,) for a in opened)


def _late_heartbeat_subscriber(name: str, after_connect_s: float):
    """The first two heartbeats a ReplayLink hands a HEARTBEAT subscriber made ``after_connect_s``
    after the recorded connection, and the recording's timeline."""
    from companion.replay.recording import timeline
    from companion.replay.replay import ReplayLink, ReplayTimeLoop

    tl = timeline(load_flight(FLIGHTS / name))
    loop = ReplayTimeLoop(1.0e6, tl)
    link = ReplayLink(tl, loop)

    async def main():
        await link.connect("replay://", 5.0)
        await link._until(loop.time() + after_connect_s)
        stream = link.stream("HEARTBEAT")
        try:
            return [await stream.__anext__(), await stream.__anext__()]
        finally:
            await stream.aclose()

    try:
        got = loop.run_until_complete(main())
    finally:
        loop.close()
    return [(rx - loop.v0, f) for rx, f in got], tl, link


def test_a_replay_link_hands_a_late_heartbeat_subscriber_the_latest_recorded_heartbeat():
    # GIVEN a recorded flight, and a HEARTBEAT subscriber made 1.5 s after its connection (after
    # the first recorded heartbeat)
    got, tl, link = _late_heartbeat_subscriber("spiral", 1.5)
    hb = tl.streams["HEARTBEAT"]
    connected = next(t for t, e in tl.events if e.get("event") == "connected")
    assert connected < hb[0].tau < connected + 1.5 < hb[1].tau
    # THEN it starts with that heartbeat, stamped when it arrived, then the next one
    assert [rx for rx, _ in got] == pytest.approx([hb[0].tau, hb[1].tau], abs=1e-6)
    assert got[0][1] == hb[0].msg.fields and link.notes == []


def test_a_recording_without_its_discovery_heartbeat_replays_with_a_disarmed_one_in_its_place():
    # GIVEN a flight recorded before the link held its heartbeat (none logged before the arm)
    from companion.service.modes import decode_heartbeat
    got, tl, link = _late_heartbeat_subscriber("spiral", 0.0)
    connected = next(t for t, e in tl.events if e.get("event") == "connected")
    # THEN a subscriber made at the connection is handed a disarmed heartbeat with no mode,
    # stamped at the connection, then the first recorded one; and the replay says so
    (rx0, f0), (rx1, f1) = got
    md = decode_heartbeat(f0["autopilot"], f0["base_mode"], f0["custom_mode"])
    assert not md.armed and md.mode.startswith("UNKNOWN")
    assert rx0 == pytest.approx(connected, abs=1e-5) and rx1 == pytest.approx(tl.streams["HEARTBEAT"][0].tau)
    assert len(link.notes) == 1 and "no heartbeat from before the connection" in link.notes[0]


# ------------------------------------------------------------------------------------------------
# other gains
# ------------------------------------------------------------------------------------------------

def _gains(tmp_path, mutate) -> Path:
    # the gains the flight was flown with (its log's copy; the preset may have been retuned since)
    data = yaml.safe_load((FLIGHTS / "spiral" / "gains.yaml").read_text())
    mutate(data)
    p = tmp_path / "changed.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def test_a_changed_output_limit_diverges_at_the_first_step_it_clips(tmp_path):
    # GIVEN the flight's gains with the position controller's output limited to 3 m/s^2
    path = _gains(tmp_path, lambda d: d["position"].update(output_limit=3.0))
    csv = report.read_csv(FLIGHTS / "spiral" / "flight.csv")
    u = np.column_stack([sum(csv[f"term_{t}_{a}_m_s2"] for t in "pids") for a in "xyz"])
    first_clip = float(csv["t_loop_s"][np.argmax(np.abs(u).max(axis=1) > 3.0)])
    assert first_clip > csv["t_loop_s"][0] + 5.0          # mid-flight, not at the start
    # WHEN the flight is replayed with them
    run = replay(FLIGHTS / "spiral", controller=str(path))
    c = _compare(run, quat_angle_rad=1e-5, thrust=1e-5)
    # THEN the replay parts from the recording exactly where the recorded controller output (the
    # same telemetry, so the same output up to there) first passed the new limit
    assert c.first_divergence_s == pytest.approx(first_clip, abs=1e-9)
    i = c.first_divergence_index
    assert c.angle_rad[:i].max() <= 1e-6 and c.thrust_diff[:i].max() <= 1e-6
    assert run.provenance.controller_from == "--controller"
    assert run.provenance.gains_file == str(path)


def test_a_changed_proportional_gain_diverges_when_the_error_first_moves(tmp_path):
    path = _gains(tmp_path, lambda d: d["position"].update(kp=d["position"]["kp"] * 1.2))
    csv = report.read_csv(FLIGHTS / "px4-sih-spiral-attitude" / "flight.csv")
    term_p = np.abs(np.column_stack([csv[f"term_p_{a}_m_s2"] for a in "xyz"])).max(axis=1)
    # the P term is zero at the first step (the hold point is where the vehicle is)
    assert term_p[0] == 0.0
    first_p = float(csv["t_loop_s"][np.argmax(term_p > 1e-4)])
    run = replay(FLIGHTS / "px4-sih-spiral-attitude", controller=str(path))
    c = _compare(run, quat_angle_rad=1e-6, thrust=1e-6)
    assert c.first_divergence_s == pytest.approx(first_p, abs=1e-9)
    assert c.max_thrust_diff > 1e-4


# ------------------------------------------------------------------------------------------------
# the command line: --json, provenance, figures
# ------------------------------------------------------------------------------------------------

def test_replay_flies_the_gain_file_in_the_flight_log_not_todays_preset(tmp_path):
    # GIVEN a copy of a flight whose log's gains.yaml (the gains flown) has another kp than the
    # preset of the same name in configs/gains/
    d = tmp_path / "flight"
    shutil.copytree(FLIGHTS / "spiral", d)
    data = yaml.safe_load((d / "gains.yaml").read_text())
    data["position"]["kp"] *= 1.2
    (d / "gains.yaml").write_text(yaml.safe_dump(data))
    # WHEN it is replayed without --controller
    run = replay(d)
    # THEN the log's gain file is used: the setpoints part from the recording, and it says so
    assert _compare(run, quat_angle_rad=1e-5, thrust=1e-5).first_divergence_s is not None
    assert run.provenance.gains_file == str(d / "gains.yaml")
    assert run.provenance.controller_from == "meta.json"
    # AND without a gains.yaml (flights logged before it was written) the preset is used
    (d / "gains.yaml").unlink()
    run = replay(d)
    assert run.provenance.gains_file.endswith("z410-fopid-splane.yaml")
    assert str(d) not in run.provenance.gains_file


def test_json_last_line_has_exactly_the_documented_keys_and_says_which_config(tmp_path):
    proc = run_cli(FLIGHTS / "spiral", "--json", "--out", tmp_path / "fig")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert set(out) == JSON_KEYS
    assert out["setpoints"] > 1000 and out["max_quat_angle_rad"] <= 1e-6 and out["max_thrust_diff"] <= 1e-6
    assert out["max_rate_diff_rad_s"] is None and out["first_divergence_s"] is None
    assert out["failsafes"] == []
    meta = json.loads((FLIGHTS / "spiral" / "meta.json").read_text())
    assert out["config"]["settings"].endswith("meta.json")
    assert out["config"]["controller"] == meta["controller"]
    assert out["config"]["controller_from"] == "meta.json"
    assert "meta.json" in proc.stderr                  # the human summary says it too
    for f in ("setpoints.png", "difference.png", "replay.json"):
        assert (tmp_path / "fig" / f).stat().st_size > 0


def test_the_settings_in_meta_json_are_used_unless_config_overrides(tmp_path):
    # GIVEN a copy of the flight whose meta.json records other settings than configs/companion.yaml
    # (a 6 degree tilt limit), which the recorded setpoints did not obey
    d = tmp_path / "flight"
    shutil.copytree(FLIGHTS / "spiral", d)
    meta = json.loads((d / "meta.json").read_text())
    meta["settings"]["limits"]["tilt_max_deg"] = 6.0
    (d / "meta.json").write_text(json.dumps(meta))
    # WHEN it is replayed as it is, THEN the meta.json settings are used: the setpoints part
    proc = run_cli(d, "--json")
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["config"]["settings"] == str(d / "meta.json")
    assert out["first_divergence_s"] is not None and out["max_quat_angle_rad"] > 1e-3
    # WHEN --config names the file the flight was really flown with, THEN that one is used
    proc = run_cli(d, "--json", "--config", REPO / "configs" / "companion.yaml")
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["config"]["settings"] == str(REPO / "configs" / "companion.yaml")
    assert out["max_quat_angle_rad"] <= 1e-6 and out["first_divergence_s"] is None
    assert "--config" in proc.stderr


# ------------------------------------------------------------------------------------------------
# bad input: exit 2, one line naming the file (and the byte offset), no traceback
# ------------------------------------------------------------------------------------------------

def _copy_flight(tmp_path) -> Path:
    d = tmp_path / "flight"
    shutil.copytree(FLIGHTS / "ardupilot-spiral", d)
    return d


def _one_line_exit_2(proc, *needles):
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr + proc.stdout
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


def test_a_truncated_tlog_exits_2_naming_the_file_and_the_offset(tmp_path):
    d = _copy_flight(tmp_path)
    tlog = d / "flight.tlog"
    msgs = read_tlog(tlog)
    cut = msgs[500].offset
    tlog.write_bytes(tlog.read_bytes()[:cut + 13])      # the time stamp and part of a packet
    _one_line_exit_2(run_cli(d), str(tlog), f"byte {cut}", "truncated")
    # cut at that offset, the flight replays up to there (the CSV and events go on: not used)
    tlog.write_bytes(tlog.read_bytes()[:cut])
    run = replay(d)
    c = _compare(run)
    assert 0 < c.n == c.n_recorded < len(report.read_csv(d / "flight.csv")["t_loop_s"])
    assert c.max_quat_angle_rad <= 1e-6 and c.max_thrust_diff <= 1e-6 and run.failsafes == []


def test_a_corrupted_tlog_exits_2_naming_the_file_and_the_offset(tmp_path):
    d = _copy_flight(tmp_path)
    tlog = d / "flight.tlog"
    msgs = read_tlog(tlog)
    at = msgs[300].offset
    data = bytearray(tlog.read_bytes())
    data[at + 8 + 12] ^= 0xFF                            # a payload byte: the CRC no longer fits
    tlog.write_bytes(bytes(data))
    _one_line_exit_2(run_cli(tlog), str(tlog), f"byte {at}", "corrupt")


def test_a_file_that_is_not_a_tlog_exits_2(tmp_path):
    d = _copy_flight(tmp_path)
    _one_line_exit_2(run_cli(d / "meta.json"), str(d / "meta.json"), "not a tlog", "byte 0")
    empty = tmp_path / "empty.tlog"
    empty.write_bytes(b"")
    _one_line_exit_2(run_cli(empty), str(empty), "empty")


def test_a_folder_without_a_flight_exits_2(tmp_path):
    empty = tmp_path / "nothing"
    empty.mkdir()
    _one_line_exit_2(run_cli(empty), str(empty), "no flight.tlog")
    _one_line_exit_2(run_cli(tmp_path / "missing"), str(tmp_path / "missing"), "no such")
    # a flight-log folder in which nothing was flown: a tlog without setpoints, a CSV without rows
    d = _copy_flight(tmp_path)
    msgs = read_tlog(d / "flight.tlog")
    first_sp = next(m.offset for m in msgs if m.name == "SET_ATTITUDE_TARGET")
    (d / "flight.tlog").write_bytes((d / "flight.tlog").read_bytes()[:first_sp])
    header = (d / "flight.csv").read_text().splitlines()[0]
    (d / "flight.csv").write_text(header + "\n")
    _one_line_exit_2(run_cli(d), str(d / "flight.tlog"), "no flight")


def test_the_tlog_reader_gives_pymavlinks_messages_with_their_offsets():
    msgs = read_tlog(FLIGHTS / "spiral" / "flight.tlog")
    assert msgs[0].offset == 0
    assert all(b.offset > a.offset for a, b in zip(msgs, msgs[1:]))
    names = {m.name for m in msgs}
    assert {"HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "SET_ATTITUDE_TARGET",
            "COMMAND_ACK"} <= names
    rec = load_flight(FLIGHTS / "spiral")
    assert rec.meta["trajectory"] == "spiral"


# ------------------------------------------------------------------------------------------------
# --into-plant
# ------------------------------------------------------------------------------------------------

HAS_OPENLOOP = (REPO / "hil" / "openloop.py").exists()


@pytest.mark.skipif(not HAS_OPENLOOP, reason="the plant's open-loop driver (hil/openloop.py) is "
                                             "not in this checkout")
@pytest.mark.parametrize("name", ("spiral", "px4-sih-spiral-attitude"))
def test_into_plant_prints_its_comparison(name, tmp_path):
    # the project's own flights were flown on the plant before it had an estimator: their own plant
    scenario = (("--scenario", REPO / "tests" / "data" / "scenarios" / "default-no-estimator.yaml")
                if name == "spiral" else ())
    proc = run_cli(FLIGHTS / name, "--into-plant", *scenario, "--json", "--out", tmp_path)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["windows"] >= 10 and out["setpoints_fed"] > 1000
    for k in ("attitude_error_rms_rad", "attitude_error_p95_rad", "velocity_divergence_rms_m_s",
              "position_divergence_rms_m"):
        assert np.isfinite(out[k]) and out[k] >= 0.0
    # the flight's own plant, fed its own setpoints, follows the recording closely
    if name == "spiral":
        assert out["attitude_error_p95_rad"] < np.radians(2.0)
        assert out["velocity_divergence_p95_m_s"] < 0.2
    assert "attitude error" in proc.stderr and "re-anchored" in proc.stderr
    assert (tmp_path / "into_plant.png").stat().st_size > 0


def test_settings_at_another_control_rate_exit_2_naming_the_file_and_key(tmp_path):
    data = yaml.safe_load((REPO / "configs" / "companion.yaml").read_text())
    data["rates"]["control_hz"] = 50.0
    path = tmp_path / "fifty.yaml"
    path.write_text(yaml.safe_dump(data))
    _one_line_exit_2(run_cli(FLIGHTS / "spiral", "--config", path), str(path), "rates.control_hz", "100 Hz")
