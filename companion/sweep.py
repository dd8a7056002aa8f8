"""``companion compare --sweep FILE``: the Table 2 ratio over a set of vehicles, in parallel.

The scenario is the one ``companion compare`` would run (trajectory, controllers, disturbance,
seed, duration, rates); only the vehicle changes. ``FILE`` (YAML) lists the vehicles, draws them,
or both:

    notes: "..."                            # optional
    vehicles:                               # presets, paths, or a base vehicle with overrides
      - paper
      - {label: "T/W 5.0", base: paper, rotor_max_rad_s: 1106.8}
    distribution:                           # n vehicles drawn around base (companion.montecarlo:
      {base: paper, n: 8, seed: 0}          #  mass, drag, inertia, motor lag), seeded

For each vehicle and controller one closed-loop run (``companion.core.simulate``) is submitted to
Dask (:mod:`companion.cluster`: a local cluster, or ``--scheduler``); the table gives each
controller's IAE sum (eq. 22) and the ratio last / first, with the median and range over the set;
``--out DIR`` also writes ``sweep.json`` and the figure ``sweep.png``. A vehicle the gain files'
loop settings cannot fly (thrust) or that diverges is listed as such and left out of the range.
"""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Mapping

SWEEP_KEYS = ("notes", "vehicles", "distribution")
DIST_KEYS = ("base", "n", "seed", "spread")
FIGURE = "sweep.png"


def add_arguments(p) -> None:
    """The options ``companion compare`` takes for a sweep."""
    from companion.cliargs import count as _count

    p.add_argument("--sweep", default=None, metavar="FILE",
                   help="the Table 2 ratio over the vehicles FILE lists or draws (YAML; "
                        "docs/tuning.md), in parallel")
    p.add_argument("--workers", type=_count, default=None, metavar="N",
                   help="--sweep on a local cluster: worker processes [one per core]")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="--sweep on a running Dask scheduler [a local cluster]")


def _fail(path, key: str, allowed: str, got) -> None:
    from companion.cliargs import UsageError

    raise UsageError(f"{path}: {key}: {allowed}, got {got!r}")


def _vehicle(path, key: str, entry) -> tuple[str, dict]:
    """One ``vehicles`` entry -> (label, vehicle-file mapping)."""
    from companion import config

    if isinstance(entry, str):
        return config.resolve_preset("vehicles", entry).stem, _mapping(entry)
    if not isinstance(entry, Mapping) or "base" not in entry:
        _fail(path, key, "a vehicle preset, a path, or a mapping with 'base' (and 'label', "
                         "vehicle-file keys to override)", entry)
    from companion.core.vehicle import VehicleParams

    m = _mapping(entry["base"])
    over = {k: v for k, v in entry.items() if k not in ("base", "label")}
    unknown = [k for k in over if k not in VehicleParams.field_names()]
    if unknown:
        _fail(path, f"{key}.{unknown[0]}", "a vehicle-file key (" +
              ", ".join(VehicleParams.field_names()) + ")", over[unknown[0]])
    m.update(over)
    try:
        VehicleParams.from_mapping(m)
    except ValueError as e:
        _fail(path, key, "a valid vehicle", f"{e}")
    label = entry.get("label") or ", ".join(f"{k} {v}" for k, v in over.items()) or str(entry["base"])
    return str(label), m


def _mapping(name_or_path) -> dict:
    from companion import config

    return config.load_vehicle(config.resolve_preset("vehicles", name_or_path)).to_mapping()


def load(path) -> tuple[list[tuple[str, dict]], str]:
    """The vehicles of a sweep file: [(label, vehicle-file mapping)], and its notes."""
    from companion import config, montecarlo

    data = config.load_yaml(path)
    if not isinstance(data, Mapping):
        _fail(path, "(file)", "a mapping with 'vehicles' and/or 'distribution'", data)
    unknown = [k for k in data if k not in SWEEP_KEYS]
    if unknown:
        _fail(path, unknown[0], f"not a known key; allowed: {', '.join(SWEEP_KEYS)}", data[unknown[0]])
    if not data.get("vehicles") and not data.get("distribution"):
        _fail(path, "vehicles", "a non-empty list (or a 'distribution')", data.get("vehicles"))
    out = []
    vs = data.get("vehicles") or []
    if not isinstance(vs, list):
        _fail(path, "vehicles", "a list", vs)
    for i, entry in enumerate(vs):
        out.append(_vehicle(path, f"vehicles[{i}]", entry))
    d = data.get("distribution")
    if d:
        if not isinstance(d, Mapping) or "base" not in d:
            _fail(path, "distribution", "a mapping {base, n, seed[, spread]}", d)
        bad = [k for k in d if k not in DIST_KEYS]
        if bad:
            _fail(path, f"distribution.{bad[0]}", f"not a known key; allowed: {', '.join(DIST_KEYS)}",
                  d[bad[0]])
        n, seed = d.get("n", 8), d.get("seed", 0)
        if not isinstance(n, int) or isinstance(n, bool) or n < 1:
            _fail(path, "distribution.n", "a whole number >= 1", n)
        if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
            _fail(path, "distribution.seed", "a whole number >= 0", seed)
        spread = dict(montecarlo.DEFAULT_SPREAD)
        extra = d.get("spread") or {}
        if not isinstance(extra, Mapping) or any(k not in spread for k in extra):
            _fail(path, "distribution.spread", f"a mapping of {', '.join(spread)}", extra)
        spread.update(extra)
        import numpy as np

        base = _mapping(d["base"])
        rng = np.random.default_rng([seed, 0x5EE9])
        for i in range(n):
            m, draw = montecarlo.perturb_vehicle(base, rng, spread)
            out.append((f"{Path(str(d['base'])).stem} #{i} (mass x{draw['mass_factor']:.2f}, drag "
                        f"x{draw['drag_factor']:.2f}, inertia x{draw['inertia_factor']:.2f}, tau "
                        f"+{1000 * draw['motor_tau_add_s']:.0f} ms)", m))
    return out, str(data.get("notes") or "")


def simulate_one(vehicle_mapping: Mapping, trajectory_spec: Mapping, gains: Mapping,
                 disturbance_spec: Mapping, seed: int, duration_s: float | None,
                 rates: Mapping) -> dict:
    """One controller on one vehicle (run on a worker): eq. 22's IAE per axis and the sum."""
    from companion.core import simulate as sim
    from companion.core import trajectories
    from companion.core.vehicle import VehicleParams

    vehicle = VehicleParams.from_mapping(vehicle_mapping)
    try:
        sim.LoopSettings.from_mapping(gains["loop"], vehicle)
    except ValueError as e:
        return {"error": f"not flyable with these loop settings: {e}"}
    traj = trajectories.build(trajectory_spec)
    try:
        r = sim.simulate(vehicle, traj, gains["position"], gains["attitude"], disturbance_spec,
                         duration_s, seed=seed, loop=gains["loop"], **rates)
    except sim.SimulationDiverged as e:
        return {"error": f"diverged at {e.t_s:.2f} s"}
    q = r.metrics.iae
    return {"iae": {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]),
                    "total": float(r.metrics.iae_total)}}


def _vehicle_facts(m: Mapping) -> dict:
    from companion.core.vehicle import VehicleParams

    v = VehicleParams.from_mapping(m)
    return {"thrust_to_weight": v.thrust_to_weight, "mass_kg": v.mass_kg}


def run(args, argv) -> int:
    """``companion compare --sweep FILE``."""
    from companion import cliargs as cli, cluster
    from companion.tune import missing_extra

    why = missing_extra()
    if why:
        raise cli.UsageError(f"compare --sweep {why}")
    vehicles, notes = load(args.sweep)
    names = [c.strip() for c in args.controllers.split(",") if c.strip()]
    if len(names) < 2:
        raise cli.UsageError(f"--controllers: at least two gain presets or files separated by "
                             f"commas, got {args.controllers!r}")
    scenarios = [cli.load_for_args(args, c) for c in names]
    labels = [sc.controller_name for sc in scenarios]
    sc0 = scenarios[0]
    out = sys.stderr if args.json else sys.stdout
    rates = {"rate_pos_hz": sc0.rate_pos_hz, "rate_att_hz": sc0.rate_att_hz,
             "physics_hz": sc0.physics_hz}
    from tqdm import tqdm
    from distributed import as_completed

    with cluster.client(args.scheduler, args.workers) as c:
        futures, where = [], {}
        for i, (_, m) in enumerate(vehicles):
            for j, sc in enumerate(scenarios):
                f = c.submit(simulate_one, m, sc.trajectory_spec, sc.gains, sc.disturbance_spec,
                             args.seed, args.duration, rates, pure=False)
                futures.append(f)
                where[f.key] = (i, j)
        res: dict[tuple[int, int], dict] = {}
        with tqdm(total=len(futures), desc="sweep", unit="sim", file=sys.stderr,
                  disable=None if not args.json else True) as bar:
            for f in as_completed(futures):
                res[where[f.key]] = f.result()
                bar.update(1)
    rows = []
    for i, (label, m) in enumerate(vehicles):
        runs = [res[(i, j)] for j in range(len(scenarios))]
        err = next((r["error"] for r in runs if "error" in r), None)
        first = None if err else runs[0]["iae"]["total"]
        last = None if err else runs[-1]["iae"]["total"]
        rows.append({"vehicle": label, **_vehicle_facts(m), "vehicle_params": m,
                     "iae": None if err else {lab: r["iae"] for lab, r in zip(labels, runs)},
                     "ratio": None if err else (last / first if first > 0 else math.inf),
                     "error": err})
    ratios = [r["ratio"] for r in rows if r["ratio"] is not None]
    print(f"{sc0.trajectory_name} / {sc0.disturbance_name}, seed {args.seed}, "
          f"{args.duration or sc0.duration_s:g} s; {len(vehicles)} vehicles from {args.sweep}"
          + (f" ({notes})" if notes else ""), file=out)
    print(format_table(rows, labels), file=out)
    summary = {}
    if ratios:
        import numpy as np

        summary = {"median": float(np.median(ratios)), "min": min(ratios), "max": max(ratios),
                   "n": len(ratios)}
        print(f"ratio {labels[-1]} / {labels[0]} over {len(ratios)} vehicles: median "
              f"{summary['median']:.3f}, {summary['min']:.3f}-{summary['max']:.3f}", file=out)
    if sc0.trajectory_name == "spiral-paper":
        print(cli.PAPER_TABLE_2, file=out)
    doc = {"sweep": str(args.sweep), "notes": notes, "trajectory": sc0.trajectory_name,
           "disturbance": sc0.disturbance_name, "controllers": labels, "seed": args.seed,
           "duration_s": args.duration or sc0.duration_s, "rows": rows, "ratio": summary,
           "command": ["companion", *argv]}
    if args.out is not None:
        d = Path(args.out)
        d.mkdir(parents=True, exist_ok=True)
        (d / "sweep.json").write_text(json.dumps(cli.jsonable(doc), indent=2) + "\n",
                                      encoding="utf-8")
        draw_figure(d / FIGURE, rows, labels, f"{sc0.trajectory_name} / {sc0.disturbance_name}, "
                                              f"seed {args.seed}")
        print(f"sweep.json and {FIGURE} in {d}", file=out)
    if args.json:
        print(json.dumps(cli.jsonable(doc)))
    return 0 if ratios else 1


def format_table(rows: list[dict], labels: list[str]) -> str:
    w = max([len("vehicle")] + [len(r["vehicle"]) for r in rows]) + 2
    cw = max(12, *(len(x) + 2 for x in labels))
    lines = [f"{'vehicle':<{w}}{'T/W':>6}{'mass':>7}" + "".join(f"{x:>{cw}}" for x in labels)
             + f"{'ratio':>8}"]
    for r in rows:
        head = f"{r['vehicle']:<{w}}{r['thrust_to_weight']:>6.2f}{r['mass_kg']:>7.2f}"
        if r["error"]:
            lines.append(head + f"  {r['error']}")
        else:
            lines.append(head + "".join(f"{r['iae'][x]['total']:>{cw}.1f}" for x in labels)
                         + f"{r['ratio']:>8.3f}")
    return "\n".join(lines)


def draw_figure(path: Path, rows: list[dict], labels: list[str], title: str) -> Path:
    """The ratio per vehicle (bars), the paper's 0.512 and 1 (lines)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in rows if r["ratio"] is not None]
    fig, ax = plt.subplots(figsize=(max(6.0, 0.55 * len(rows) + 2.0), 4.2))
    ax.bar(range(len(ok)), [r["ratio"] for r in ok], color="tab:blue")
    ax.axhline(1.0, color="k", lw=0.8)
    ax.axhline(0.512, color="tab:red", ls="--", lw=1.0, label="paper's Table 2 (0.512)")
    ax.set_xticks(range(len(ok)))
    ax.set_xticklabels([r["vehicle"] for r in ok], rotation=35, ha="right", fontsize=7)
    ax.set_ylabel(f"IAE {labels[-1]} / {labels[0]}")
    ax.set_title(f"Table 2 ratio over {len(ok)} vehicles: {title}", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
