"""What the command lines share: argument types, strict-JSON conversion, the Table 2 reference line
and the scenario a sim / compare argument set names (no equation of the paper).

Its own module so that ``companion/cli.py`` and the subcommands it dispatches to (``tune``,
``compare --sweep``, ``replay``) import it and not each other.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from companion.scenario import Scenario, UsageError, load_scenario

PAPER_TABLE_2 = ("the paper's Table 2 (Q_x, Q_y, Q_z, sum): FOPID 200.56, 98.36, 33.8, 332.72; "
                 "FOPID-SPlane 90.54, 53.59, 26.14, 170.27; ratio 0.512")

def jsonable(o):
    """``o`` with numpy values as plain Python and non-finite floats as strings (strict JSON)."""
    if isinstance(o, dict):
        return {str(k): jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return jsonable(o.tolist())
    if isinstance(o, (np.bool_, bool)):
        return bool(o)
    if isinstance(o, (np.integer, int)):
        return int(o)
    if isinstance(o, (np.floating, float)):
        v = float(o)
        return v if math.isfinite(v) else ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    if isinstance(o, Path):
        return str(o)
    if o is None or isinstance(o, str):
        return o
    if hasattr(o, "__dataclass_fields__"):
        import dataclasses

        return jsonable(dataclasses.asdict(o))
    return str(o)


def positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a positive number, got {text!r}") from None
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"a positive number, got {text!r}")
    return v


def count(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a whole number >= 1, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"a whole number >= 1, got {text!r}")
    return v


def seed(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a whole number >= 0, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"a whole number >= 0, got {text!r}")
    return v


def load_for_args(args, controller: str) -> Scenario:
    """The scenario of ``companion sim`` / ``compare`` for one controller, from their arguments."""
    sc = load_scenario(args.trajectory, args.vehicle, controller, args.disturbance,
                       rate_pos_hz=args.rate_pos_hz, rate_att_hz=args.rate_att_hz,
                       physics_hz=args.physics_hz)
    if args.duration is not None and args.duration > sc.duration_s:
        raise UsageError(f"--duration: a number of seconds in (0, {sc.duration_s:g}] (the length "
                         f"of {sc.trajectory_name}), got {args.duration:g}")
    return sc
