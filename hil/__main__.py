"""``python -m hil`` (``companion plant ...``): run the MAVLink software plant, or benchmark it.

    python -m hil [--scenario NAME|FILE] [--connect udpout://127.0.0.1:14540 | serial:///dev/X:BAUD | pty]
                  [--bind-port N] [--speed F | --lockstep] [--duration S] [--truth-csv PATH] [--seed N]
    python -m hil bench [--json] [--scenario NAME|FILE] [--repeats N] [--seconds S]
    python -m hil lockstep --scenario S --trajectory T [--seeds N | --seed K] [--json] ...  (hil/lockstep.py)
    python -m hil openloop STREAM.json [--scenario S] [--seed N] [--sample-hz F] [--tail S] [--out F]

A user's mistake (bad scenario key, unknown address form, missing file) exits with status 2 and a
one-line message on stderr, no traceback. When the plant is ready it prints one line on stdout
(``plant ready: ...``, with the companion's address for ``pty``); SIGTERM / SIGINT stop it cleanly
(the truth CSV is flushed and closed).
"""
from __future__ import annotations

import argparse
import json
import signal
import sys

from companion.config import ConfigError
from hil.transport import AddressError, open_transport, parse_address


def _run_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="companion plant", description="MAVLink software plant (PX4 / ArduPilot)")
    p.add_argument("--scenario", default="default", help="scenario preset (configs/scenarios/) or YAML path")
    p.add_argument("--connect", default="udpout://127.0.0.1:14540",
                   help="udpout://HOST:PORT (the companion's udpin), serial:///dev/X:BAUD, or pty")
    p.add_argument("--bind-port", type=int, default=0, help="local UDP port of the plant (0: any free one)")
    pace = p.add_mutually_exclusive_group()
    pace.add_argument("--speed", type=float, default=1.0, help="plant seconds per wall-clock second")
    pace.add_argument("--lockstep", action="store_true",
                      help="as fast as possible, no pacing (scripted runs and benchmarks; MAVSDK needs real time)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many plant seconds")
    p.add_argument("--truth-csv", default=None, help="write the ground-truth CSV here")
    p.add_argument("--seed", type=int, default=None, help="override the scenario's seed")
    p.add_argument("--quiet", action="store_true", help="no status lines on stdout")
    return p


def _bench_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="companion plant bench", description="benchmark the plant")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--scenario", default="default")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--seconds", type=float, default=2.0, help="simulated seconds per repeat")
    return p


def _fail(text: str) -> int:
    print(text, file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        if argv and argv[0] == "bench":
            return _bench(_bench_parser().parse_args(argv[1:]))
        if argv and argv[0] == "lockstep":
            from hil.lockstep import main as lockstep_main
            return lockstep_main(argv[1:])
        if argv and argv[0] == "openloop":
            from hil.openloop import main as openloop_main
            return openloop_main(argv[1:])
        return _run(_run_parser().parse_args(argv))
    except ConfigError as e:
        return _fail(str(e))
    except AddressError as e:
        return _fail(str(e))


def _bench(args) -> int:
    from hil.bench import format_bench, run_bench
    if args.repeats < 1 or not args.seconds > 0:
        return _fail("bench: --repeats >= 1 and --seconds > 0")
    r = run_bench(args.scenario, args.repeats, args.seconds)
    print(json.dumps(r, indent=2) if args.json else format_bench(r))
    return 0


def _run(args) -> int:
    from hil.plant import Plant
    from hil.runner import Runner
    from hil.scenario import load_scenario

    if args.seed is not None and args.seed < 0:
        return _fail("--seed: a non-negative integer")
    if not args.lockstep and not args.speed > 0:
        return _fail(f"--speed: a number > 0, got {args.speed}")
    if not 0 <= args.bind_port <= 65535:
        return _fail(f"--bind-port: 0..65535, got {args.bind_port}")
    address = parse_address(args.connect)
    scenario = load_scenario(args.scenario)
    try:
        transport = open_transport(address, bind_port=args.bind_port)
    except OSError as e:
        return _fail(f"--connect {args.connect}: {e.strerror or e}")
    plant = Plant(scenario, seed=args.seed, truth_csv=args.truth_csv)
    runner = Runner(plant, transport, speed=1.0 if args.lockstep else args.speed)
    if plant.authority_warning:
        print(f"plant: warning: {plant.authority_warning}", file=sys.stderr, flush=True)

    def on_signal(signum, frame):
        runner.stop_event.set()
    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    if not args.quiet:
        where = args.connect
        if address.kind == "pty":
            where = f"pty, companion connects to serial://{transport.slave_path}:921600"
        elif address.kind == "udpout":
            where += f" (plant's local port {transport.local_port})"
        print(f"plant ready: {scenario['autopilot']} {plant.vehicle.name} scenario {scenario['file']} "
              f"seed {plant.seed} on {where}", flush=True)
    try:
        if args.lockstep:
            runner.run_fast(args.duration if args.duration is not None else float("inf"))
        else:
            runner.run(args.duration)
    finally:
        plant.close()
        transport.close()
    if not args.quiet:
        print(f"plant stopped at t={plant.t_s:.3f} s ({runner.overruns} overruns, "
              f"{plant.messages_in} messages in, {plant.bad_packets_in} bad packets)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
