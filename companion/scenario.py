"""A simulation's four inputs, loaded and checked once (:func:`load_scenario`), and its run
(:func:`run_scenario`): what ``companion sim`` / ``compare`` and ``companion bench`` share.

Its own module so that ``companion/cli.py`` and ``companion/bench.py`` both import it and not each
other.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion import config
from companion.config import ConfigError

PHYSICS_HZ_DEFAULT = 1000.0


class UsageError(Exception):
    """A command-line mistake that argparse cannot see (exit status 2)."""


# ------------------------------------------------------------------------------------------------
# Scenario: the four inputs of a simulation, loaded and checked once
# ------------------------------------------------------------------------------------------------

@dataclass
class Scenario:
    """What ``sim`` simulates: names as the user gave them, the files they resolved to, the objects."""

    trajectory_name: str
    trajectory_file: str
    trajectory: Any
    trajectory_spec: dict
    vehicle_name: str
    vehicle_file: str
    vehicle: Any
    controller_name: str
    controller_file: str
    gains: dict
    disturbance_name: str
    disturbance_file: str
    disturbance_spec: dict
    rate_pos_hz: float
    rate_att_hz: float
    physics_hz: float

    @property
    def duration_s(self) -> float:
        return float(self.trajectory.duration_s)

    def inputs(self) -> dict:
        """The inputs as recorded in ``run.json``."""
        return {
            "trajectory": {"name": self.trajectory_name, "file": self.trajectory_file,
                           "spec": self.trajectory_spec},
            "vehicle": {"name": self.vehicle_name, "file": self.vehicle_file,
                        "params": self.vehicle.to_mapping()},
            "controller": {"name": self.controller_name, "file": self.controller_file,
                           "gains": self.gains},
            "disturbance": {"name": self.disturbance_name, "file": self.disturbance_file,
                            "spec": self.disturbance_spec},
            "rates": {"rate_pos_hz": self.rate_pos_hz, "rate_att_hz": self.rate_att_hz,
                      "physics_hz": self.physics_hz},
        }


def _display_name(value: str) -> str:
    s = str(value)
    return Path(s).stem if ("/" in s or s.endswith((".yaml", ".yml"))) else s


def load_scenario(trajectory: str, vehicle: str, controller: str, disturbance: str, *,
                  rate_pos_hz: float | None = None, rate_att_hz: float | None = None,
                  physics_hz: float | None = None) -> Scenario:
    """Load and check the four files (preset names or paths) for the given loop rates (None:
    the gain file's ``rates``, and 1000 Hz physics).

    Raises ConfigError (a file is wrong) or UsageError (a rate option does not fit).
    """
    t_path = config.resolve_preset("trajectories", trajectory)
    v_path = config.resolve_preset("vehicles", vehicle)
    c_path = config.resolve_preset("gains", controller)
    d_path = config.resolve_preset("disturbances", disturbance)
    t_spec = config.load_trajectory_spec(t_path)
    traj = config.build_trajectory(t_spec, t_path)
    veh = config.load_vehicle(v_path)
    gains = config.load_gains(c_path)
    pos_hz = float(rate_pos_hz if rate_pos_hz is not None else gains["rates"]["rate_pos_hz"])
    att_hz = float(rate_att_hz if rate_att_hz is not None else gains["rates"]["rate_att_hz"])
    phys_hz = float(physics_hz if physics_hz is not None else PHYSICS_HZ_DEFAULT)
    try:
        config.check_rates(pos_hz, att_hz, phys_hz, "companion",
                           keys=("--rate-pos-hz", "--rate-att-hz", "--physics-hz"))
    except ConfigError as e:
        raise UsageError(f"{e.key}: {e.allowed}, got {e.got:g} (position loop {pos_hz:g} Hz, "
                         f"attitude loop {att_hz:g} Hz, physics {phys_hz:g} Hz)") from None
    if rate_pos_hz is not None or rate_att_hz is not None:
        # the controllers are built for the step of their loop: check them at the new step
        gains = config.load_gains(c_path, rate_pos_hz=pos_hz, rate_att_hz=att_hz)
        gains["rates"] = {"rate_pos_hz": pos_hz, "rate_att_hz": att_hz}
    config.check_loop_for_vehicle(gains, veh, c_path)
    d_spec = config.load_disturbance_spec(d_path)
    return Scenario(_display_name(trajectory), str(t_path), traj, t_spec,
                    _display_name(vehicle), str(v_path), veh,
                    _display_name(controller), str(c_path), gains,
                    _display_name(disturbance), str(d_path), d_spec, pos_hz, att_hz, phys_hz)


def run_scenario(scenario: Scenario, *, duration_s: float | None = None, seed: int = 0,
                 progress=None, lag_compensation=None, force_observer=None):
    """Run ``companion.core.simulate.simulate`` on a loaded scenario; returns its SimResult.
    ``force_observer``: a ``ForceObserverConfig`` (None: off, the paper's loop).

    Raises ``simulate.SimulationDiverged`` when the simulated vehicle diverges.
    """
    from companion.core import simulate as sim

    return sim.simulate(
        scenario.vehicle, scenario.trajectory, scenario.gains["position"],
        scenario.gains["attitude"], scenario.disturbance_spec,
        scenario.duration_s if duration_s is None else duration_s,
        rate_pos_hz=scenario.rate_pos_hz, rate_att_hz=scenario.rate_att_hz,
        physics_hz=scenario.physics_hz, seed=seed, progress=progress,
        loop=scenario.gains[config.LOOP_SECTION], lag_compensation=lag_compensation,
        force_observer=force_observer)
