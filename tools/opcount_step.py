"""Where the flight control step's Python work goes: bytecodes and C calls per step, per function.

Run from the repository's root: ``python tools/opcount_step.py [--steps N]``. The step is
:func:`companion.bench.flight_step_callable` as ``tools/callgrind_step.py`` runs it (the default
controller, the autopilot inner loop, the outer-loop options as shipped, the log row queued);
after 300 untraced steps (callgrind_step.py's warm-up and its shorter run), ``N`` steps
(default 2000: the steps its two runs differ by) are traced with ``sys.settrace`` (one event
per bytecode) and ``sys.setprofile`` (the C functions called). Prints, per step, each Python
function's own bytecodes and calls and the C functions called most. A guide to where to look,
not a measure of time (a bytecode's cost varies by 100x; callgrind_step.py counts instructions).
"""
from __future__ import annotations

import argparse
import collections
import os
import sys


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--top", type=int, default=40)
    ap.add_argument("--lines", action="store_true", help="also the source lines with most bytecodes")
    a = ap.parse_args()
    sys.path.insert(0, os.getcwd())
    from companion import bench

    name = bench.default_flight_controller() or "z410-fopid-splane"
    fn, _ = bench.flight_step_callable(name, "autopilot", log_row="queued")
    writer = fn.writer
    for _ in range(300):
        fn()
        writer()
    ops = collections.Counter()
    lines = collections.Counter()
    calls = collections.Counter()
    ccalls = collections.Counter()

    def where(code):
        return f"{os.path.basename(code.co_filename)}:{code.co_qualname}"

    def local(frame, event, arg):
        if event == "opcode":
            ops[where(frame.f_code)] += 1
            if a.lines:
                lines[(frame.f_code.co_filename, frame.f_lineno)] += 1
        return local

    def glob(frame, event, arg):
        frame.f_trace_opcodes = True
        calls[where(frame.f_code)] += 1
        return local

    def prof(frame, event, arg):
        if event == "c_call":
            ccalls[getattr(arg, "__qualname__", repr(arg))] += 1

    n = a.steps
    sys.settrace(glob)
    sys.setprofile(prof)
    for _ in range(n):
        fn()
    sys.setprofile(None)
    sys.settrace(None)
    print(f"bytecodes per step: {sum(ops.values()) / n:.0f}; Python calls per step: "
          f"{sum(calls.values()) / n:.1f}; C calls per step: {sum(ccalls.values()) / n:.1f}")
    print("\nown bytecodes / calls per step, by function:")
    for k, v in ops.most_common(a.top):
        print(f"  {v / n:7.1f}  {calls[k] / n:5.2f}  {k}")
    if a.lines:
        import linecache

        print("\nbytecodes per step, by source line:")
        for (f, ln), v in lines.most_common(2 * a.top):
            src = linecache.getline(f, ln).strip()[:80]
            print(f"  {v / n:6.1f}  {os.path.basename(f)}:{ln}  {src}")
    print("\nC calls per step:")
    for k, v in ccalls.most_common(a.top):
        print(f"  {v / n:6.2f}  {k}")


if __name__ == "__main__":
    main()
