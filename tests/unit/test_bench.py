"""companion/bench.py's step and summary benchmarks: what they measure and report (never how
fast: no test asserts a timing)."""
from __future__ import annotations

import json
import math

import pytest

from companion import bench, cli
from companion.core.position_loop import PositionCommand
from companion.service import recorder as rec
from companion.service import setpoint as sp


def test_time_calls_calls_the_callable_and_orders_its_statistics():
    # GIVEN a callable counting its calls; WHEN timed 50 times after 5 warm-up calls
    calls = []
    r = bench.time_calls(lambda: calls.append(1), 50, warmup=5)
    # THEN it was called 55 times and the statistics are per call, in order
    assert len(calls) == 55 and r["n"] == 50
    assert 0.0 <= r["median_us"] <= r["p99_us"] <= r["max_us"]
    with pytest.raises(ValueError, match="n: at least 1"):
        bench.time_calls(lambda: None, 0)


def test_time_calls_runs_between_untimed_and_lets_the_frozen_collector_go():
    # GIVEN a callable and a "between" each counting their calls, the collector not frozen
    import gc
    calls, between, frozen_then = [], [], []
    gc.unfreeze()       # (a flight flown earlier in this worker's process froze its objects)
    assert gc.get_freeze_count() == 0
    # WHEN timed 20 times after 3 warm-up calls with the collector frozen
    r = bench.time_calls(lambda: calls.append(gc.get_freeze_count()), 20, warmup=3,
                         between=lambda: between.append(1), freeze_gc=True)
    # THEN "between" followed every call, the timed calls ran frozen, and the freeze is undone
    assert len(calls) == len(between) == 23 and r["n"] == 20
    assert all(c > 0 for c in calls[3:]) and gc.get_freeze_count() == 0


def test_time_calls_leaves_a_freeze_made_before_it_in_place():
    # GIVEN a process that froze its objects (as companion fly does)
    import gc
    gc.freeze()
    try:
        # WHEN a call is timed with the collector frozen
        bench.time_calls(lambda: None, 5, warmup=0, freeze_gc=True)
        # THEN the process's own freeze is still there
        assert gc.get_freeze_count() > 0
    finally:
        gc.unfreeze()


def test_the_queued_flight_step_leaves_its_rows_to_the_writer_part():
    # GIVEN the flight step as bench step times it (its rows queued for the writer thread)
    fn, _ = bench.flight_step_callable("z410-fopid-splane", flight_s=0.5, log_row="queued")
    # WHEN a few steps run, then the writer part
    rows = [fn()[1] for _ in range(5)]
    # THEN each step queued a row record, and the writer part takes them all off the queue
    assert all(isinstance(r, rec.Row) for r in rows)
    assert fn.writer() == 5 and fn.writer() == 0


def test_stats_us_takes_the_nearest_rank_p99():
    us = [float(k) for k in range(1, 201)]            # 1 .. 200
    s = bench.stats_us(us)
    assert s["median_us"] == 100.5 and s["p99_us"] == 198.0 and s["max_us"] == 200.0


def test_the_step_callable_runs_the_position_loop_over_a_whole_flight_and_again():
    # GIVEN the step of a shipped controller replaying its simulated flight
    fn, info = bench.position_step_callable("pid", flight_s=1.0)
    n = info["replayed_steps"]
    assert info["type"] == "pid" and info["vehicle"] == "paper" and n == 101
    # WHEN called past the end of the flight
    first = [fn() for _ in range(n)]
    again = [fn() for _ in range(n)]
    # THEN each call is one PositionLoop.update, and after the reset the flight repeats exactly
    assert all(isinstance(c, PositionCommand) and math.isfinite(c.thrust_n) for c in first)
    assert [c.thrust_n for c in again] == [c.thrust_n for c in first]
    assert [c.q_d_f for c in again] == [c.q_d_f for c in first]


def test_the_flight_step_callable_runs_every_phase_of_a_flight_and_again():
    # GIVEN the whole flight step of the default controller replaying a 1 s simulated flight
    fn, info = bench.flight_step_callable("z410-fopid-splane", "companion", flight_s=1.0)
    n = info["replayed_steps"]
    assert info["inner_loop"] == "companion" and info["rate_hz"] == 100.0
    # WHEN called past the end of the flight
    first = [fn() for _ in range(n)]
    again = [fn() for _ in range(n)]
    # THEN each call gives the SET_ATTITUDE_TARGET fields and a full log row, the phases of a
    # flight in order (hold, transition, tracking, end hold), and after the reset the same again
    opts = info["outer_loop"]             # the shipped outer-loop options, with their columns
    cols = rec.header(rec.columns(("p", "i", "d", "s"), opts["lag_compensation"], opts["force_observer"]))
    phases = [row[cols.index("phase")] for _, row in first]
    assert [p for k, p in enumerate(phases) if k == 0 or p != phases[k - 1]] == [1, 3, 4, 5]
    assert all(f["type_mask"] == sp.TYPE_MASK_RATES and len(row) == len(cols) for f, row in first)
    assert again == first


def test_bench_step_json_names_each_controller_operator_and_the_machine(capsys):
    # WHEN `companion bench step --controller z410-pid --quick --json`
    assert cli.main(["bench", "step", "--controller", "z410-pid", "--quick", "--json"]) == 0
    r = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    # THEN one position-loop step per controller asked for, each operator against its size
    assert [(s["controller"], s["inner_loop"]) for s in r["flight_step"]] == \
        [("z410-pid", "autopilot"), ("z410-pid", "companion")]
    assert all(s["n"] == 2000 and s["median_us"] <= s["p99_us"] <= s["max_us"] for s in r["flight_step"])
    assert [s["controller"] for s in r["position_step"]] == ["z410-pid"]
    s = r["position_step"][0]
    assert s["vehicle"] == "z410" and s["n"] == 2000 and s["median_us"] <= s["p99_us"] <= s["max_us"]
    gl = [o["memory"] for o in r["operators"] if o["operator"] == "gl"]
    ou = [o["filter_order"] for o in r["operators"] if o["operator"] == "oustaloup"]
    assert gl == list(bench.GL_MEMORIES) and ou == list(bench.OUSTALOUP_ORDERS)
    assert r["machine"]["cpu"] and r["machine"]["cores"] >= 1


def test_every_shipped_gain_file_is_benched_by_default():
    names = bench.shipped_controllers()
    assert {"pid", "fopid", "fopid-splane", "z410-fopid-splane"} <= set(names)
    assert bench.default_flight_controller() in names


def test_the_quick_summary_has_every_key_and_a_reason_for_each_null(monkeypatch, capsys):
    # GIVEN the simulator's and the plant's benches shortened (their own tests are elsewhere)
    real_sim = bench.bench_sim
    monkeypatch.setattr(bench, "bench_sim", lambda repeat: real_sim(repeat=1, duration_s=0.5))
    monkeypatch.setattr(bench, "bench_plant", lambda repeat: {"lockstep_realtime_factor_median": 9.5})
    # WHEN `companion bench --quick --json`
    assert cli.main(["bench", "--quick", "--json"]) == 0
    r = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    # THEN the keys are all there, measured or null with the reason
    flat = {"control_step_us.median": r["control_step_us"]["median"],
            "control_step_us.p99": r["control_step_us"]["p99"],
            "loop_jitter_ms.p99_100hz": r["loop_jitter_ms"]["p99_100hz"],
            "loop_jitter_ms.p99_250hz": r["loop_jitter_ms"]["p99_250hz"],
            "latency_ms.p99": r["latency_ms"]["p99"], "rss_mb": r["rss_mb"],
            "sim_x_realtime": r["sim_x_realtime"], "plant_x_realtime": r["plant_x_realtime"]}
    for key, value in flat.items():
        assert value is not None or r["why"].get(key), key
    assert r["control_step_us"]["controller"] == bench.default_flight_controller()
    assert r["control_step_us"]["median"] > 0 and r["sim_x_realtime"] > 0
    assert r["plant_x_realtime"] == 9.5 and r["quick"] is True
