"""Instructions per flight control step, as ``companion bench step`` times it (callgrind).

Run from the repository's root::

    python tools/callgrind_step.py            # runs valgrind twice and prints the difference
    python tools/callgrind_step.py --steps N  # (what valgrind runs) build, then N timed steps

The step is :func:`companion.bench.flight_step_callable` (the default controller of
configs/companion.yaml, ``--inner-loop autopilot`` unless ``--inner-loop`` says otherwise, the
outer-loop options as shipped unless ``--outer-loop off``, the log row queued) timed by
:func:`companion.bench.time_flight_step` (100 warm-up steps, the collector frozen, the queued
rows taken off between the steps): what ``bench step`` times. The driver runs it under
``valgrind --tool=callgrind`` for 200 and for 4200 steps (``--long``) and divides the difference
of the instructions counted by 4000: the building, the warm-up and the interpreter's start cancel
(they vary by about 10 M instructions from run to run, 2.5 k per step over 4000 steps: the
ring's 1677 steps are replayed 2.4 times, its phases in their flight's proportions).
``PYTHONHASHSEED=0``: the same hashes on every run. Not a test: a measuring tool (callgrind is deterministic, the load does not change its count).
"""
from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys


def run_steps(n: int, inner_loop: str, outer_loop: str) -> None:
    from companion import bench

    name = bench.default_flight_controller() or "z410-fopid-splane"
    fn, _ = bench.flight_step_callable(name, inner_loop, log_row="queued", outer_loop=outer_loop)
    bench.time_flight_step(fn, n)


def count(n: int, inner_loop: str, outer_loop: str) -> int:
    out = subprocess.run(["valgrind", "--tool=callgrind", "--callgrind-out-file=" + os.devnull,
                          sys.executable, __file__, "--steps", str(n), "--inner-loop", inner_loop,
                          "--outer-loop", outer_loop],
                         capture_output=True, text=True, check=True,
                         env=dict(os.environ, PYTHONHASHSEED="0"))
    m = re.search(r"Collected\s*:\s*(\d+)", out.stderr)
    if m is None:
        raise SystemExit("no 'Collected' line in valgrind's output:\n" + out.stderr[-2000:])
    return int(m.group(1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, help="run N timed steps (under valgrind) and exit")
    ap.add_argument("--inner-loop", default="autopilot", choices=("autopilot", "companion"))
    ap.add_argument("--outer-loop", default="shipped", choices=("shipped", "off"))
    ap.add_argument("--long", type=int, default=4000, help="the steps the two runs differ by")
    a = ap.parse_args()
    sys.path.insert(0, os.getcwd())
    if a.steps is not None:
        run_steps(a.steps, a.inner_loop, a.outer_loop)
        return
    n = a.long
    lo, hi = count(200, a.inner_loop, a.outer_loop), count(200 + n, a.inner_loop, a.outer_loop)
    print(f"{(hi - lo) / n / 1000:.1f} k instructions per step "
          f"(200 steps: {lo}, {200 + n} steps: {hi}; inner loop {a.inner_loop}, outer loop {a.outer_loop})")


if __name__ == "__main__":
    main()
