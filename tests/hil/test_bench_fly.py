"""`companion bench fly`'s timing flight: `companion fly` in its own process against the plant
reports its loop timing, each telemetry message's latency to its setpoint, its CPU share and peak
memory (figures are measured, never asserted: only that they are there and consistent)."""
import pytest

from companion.service import bench_fly

pytestmark = pytest.mark.hil


@pytest.mark.timeout(240)
def test_a_timing_flight_reports_the_loop_the_latency_per_message_and_the_process(tmp_path):
    # WHEN companion fly flies 3 s of the spiral at 250 Hz as bench fly flies it
    t = bench_fly.timing_flight(250.0, str(tmp_path), duration_s=3.0, timeout_s=220)
    # THEN its summary carries the figures, each consistent in itself
    assert "error" not in t, t
    assert t["rate_hz"] == 250.0 and t["steps"] > 0
    lat = t["telemetry_to_setpoint_ms"]
    for part in ("all", "position", "attitude", "tick_to_send"):
        h = lat[part]
        assert h["n"] > 0, (part, lat)
        assert 0.0 <= h["p50"] <= h["p99"] <= h["max"] + 0.01, (part, h)
    assert lat["all"]["n"] == lat["position"]["n"] + lat["attitude"]["n"]
    for h in (t["period_jitter_ms"], t["schedule_jitter_ms"], t["late_ms"]):
        assert h["n"] > 0 and h["p50"] <= h["p99"] <= h["max"] + 0.01, h
    # the default loop mode: ticks driven by the position stream, or on its fallback deadline
    assert t["sync"] == "telemetry" and t["driven_ticks"] > 0
    assert t["driven_ticks"] + t["fallback_ticks"] == t["steps"]
    hop = t["components_ms"]["arrival_to_handler"]
    assert 0 < hop["n"] <= t["driven_ticks"] and hop["p50"] <= hop["p99"] <= hop["max"] + 0.01
    pr = t["process"]
    assert pr["rss_peak_mb"] > 10.0 and 0.0 < pr["cpu_share"] and pr["cpu_s"] > 0.0
    assert "250 Hz" in bench_fly.format_timing([t])
