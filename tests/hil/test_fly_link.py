"""`companion fly` on a slow link: the round trip measured with TIMESYNC (MAVSDK against the
bundled plant over loopback UDP on free ports, real time) and the flight log's aligned error."""
import numpy as np
import pytest
import yaml

from companion import report
from companion.config import resolve_preset
from companion.replay import compare as cp
from companion.replay.replay import replay
from tests.hil.conftest import merge
from tests.hil.test_fly_support import last_json, only_flight_dir, run_cli, settings_file

pytestmark = pytest.mark.hil

ONE_WAY_S = 0.04


@pytest.mark.timeout(150)
def test_on_a_slow_link_the_log_has_the_measured_round_trip_and_the_aligned_error(tmp_path):
    # GIVEN the default vehicle behind a link 40 ms slow each way
    data = yaml.safe_load(resolve_preset("scenarios", "default").read_text())
    scenario = tmp_path / "slow.yaml"
    scenario.write_text(yaml.safe_dump(merge(data, {"link": {"latency_s": ONE_WAY_S,
                                                             "direction": "both"}})))
    s = settings_file(tmp_path, {"connection": {"plant_scenario": str(scenario)}})
    # WHEN part of the spiral is flown
    proc = run_cli(["fly", "--trajectory", "spiral", "--duration", "8", "--config", str(s), "--json"],
                   timeout_s=140)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = last_json(proc.stdout)
    flight = only_flight_dir(tmp_path / "flights")
    cols = report.read_csv(flight / "flight.csv")
    trk = cols["phase"] == 4
    rtt = cols["link_rtt_s"][trk]
    # THEN the round trip was measured all through the tracking: twice the one-way latency
    # (queueing only adds to it, and the estimate is a low quantile of the answers; the plant
    # stamps a packet with the physics step it arrived in, up to 1 ms early each way)
    assert np.isfinite(rtt).all()
    assert 2 * ONE_WAY_S - 0.003 <= np.median(rtt) <= 2 * ONE_WAY_S + 0.05
    # the lag compensation used it (link_rtt: measured, delay_s 0)
    assert cols["lag_delay_s"][trk] == pytest.approx(rtt)
    # and the aligned error is there beside the held one: the reference at the estimate's own
    # time, which on this link is not the held error
    for a in "xyz":
        assert np.isfinite(cols[f"ea_{a}_m"][trk]).all()
    held = np.abs(np.column_stack([cols[f"e_{a}_m"][trk] for a in "xy"])).mean()
    aligned = np.abs(np.column_stack([cols[f"ea_{a}_m"][trk] for a in "xy"])).mean()
    assert aligned != pytest.approx(held, rel=0.05)
    # the summary names both
    assert out["aligned"] is not None and set(out["aligned"]["iae"]) == {"x", "y", "z", "total"}
    assert out["loop"]["timesync"]["answers"] > 0
    # and the flight replays to its setpoints: each step given the round trip it measured
    run = replay(flight)
    c = cp.compare([(t.tau, t.msg.fields) for t in run.tl.sent], run.sent, run.tl.step_s, cp.Thresholds())
    assert c.n > 500 and c.first_divergence_s is None and c.max_quat_angle_rad <= 1e-6
