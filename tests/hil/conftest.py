"""Fixtures that start the MAVLink plant on free loopback ports (and tear it down).

``plant_factory(scenario="default", overrides=None, speed=1.0, lockstep=False, connect="udp",
in_process=False, truth_csv=True, seed=None) -> PlantHandle`` starts a plant and returns a handle
with:

- ``address``: what the companion passes to MAVSDK (``udpin://127.0.0.1:<port>`` for UDP,
  ``serial:///dev/pts/N:921600`` for ``connect="pty"``),
- ``port``: the companion-side UDP port, ``truth_csv``: the ground-truth CSV path (or None),
- ``stop()``: stop the plant (also done at teardown), ``restart_on_new_port()``: see below.

``overrides`` is merged key by key into the scenario (e.g. ``{"link": {"loss_rate": 0.3}}``) and
written to a temporary YAML file, so the plant's own schema checks it. By default the plant runs
as its own process (``python -m hil``), as in a flight; ``in_process=True`` runs it in a thread.

Free ports: UDP as PX4 SITL does it means the plant sends to the companion's port, and MAVSDK
cannot listen on port 0, so a free port is picked by binding port 0, reading it and closing it.
Another process may take the port in that moment (a small race): ``mavsdk_system`` then sees
MAVSDK's bind fail and calls ``restart_on_new_port()`` (up to 3 tries).
"""
from __future__ import annotations

import contextlib
import copy
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import yaml

from companion.config import resolve_preset
from hil.transport import pick_free_udp_port

REPO = Path(__file__).resolve().parents[2]


def merge(base: dict, over: dict) -> dict:
    """``base`` with ``over`` laid on it, nested mappings merged key by key (both left intact)."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


@dataclass
class PlantHandle:
    scenario_file: Path
    speed: float
    lockstep: bool
    connect: str
    in_process: bool
    truth_csv: Path | None
    seed: int | None
    port: int = 0
    address: str = ""
    ready_line: str = ""
    _proc: subprocess.Popen | None = None
    _runner: object = None
    _plant: object = None
    _transport: object = None
    _lines: list = field(default_factory=list)

    # -- lifecycle -------------------------------------------------------------------------------
    def start(self) -> "PlantHandle":
        if self.connect == "udp":
            self.port = pick_free_udp_port()
            target = f"udpout://127.0.0.1:{self.port}"
            self.address = f"udpin://127.0.0.1:{self.port}"
        elif self.connect == "pty":
            target = "pty"
        else:
            raise ValueError(f"connect: 'udp' or 'pty', got {self.connect!r}")
        if self.in_process:
            self._start_thread(target)
        else:
            self._start_process(target)
        return self

    def _start_process(self, target: str) -> None:
        cmd = [sys.executable, "-m", "hil", "--scenario", str(self.scenario_file), "--connect", target]
        cmd += ["--lockstep"] if self.lockstep else ["--speed", str(self.speed)]
        if self.truth_csv is not None:
            cmd += ["--truth-csv", str(self.truth_csv)]
        if self.seed is not None:
            cmd += ["--seed", str(self.seed)]
        env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        # a real-time plant gets a session of its own: Linux shares the CPU between sessions
        # (autogroups) before nice values count, so the plant, an autopilot's processor of its own
        # in a flight, is not starved by the suite's workers or other sessions' load beside it
        # (a lockstep plant runs flat out: it stays in this session, behind the flights)
        self._proc = subprocess.Popen(cmd, cwd=str(REPO), env=env, stdout=subprocess.PIPE,
                                      stderr=subprocess.PIPE, text=True,
                                      start_new_session=not self.lockstep)
        line = self._proc.stdout.readline()          # "plant ready: ..." (or nothing on failure)
        if not line.startswith("plant ready"):
            self._proc.wait(5)
            raise RuntimeError(f"plant did not start: {line}{self._proc.stderr.read()}")
        self.ready_line = line.strip()
        # keep draining stdout so the child never blocks on a full pipe
        threading.Thread(target=self._drain, daemon=True).start()
        if self.connect == "pty":
            self.address = "serial://" + line.split("serial://", 1)[1].strip()

    def _drain(self) -> None:
        proc = self._proc
        for line in proc.stdout:
            self._lines.append(line)

    def _start_thread(self, target: str) -> None:
        from hil.plant import Plant
        from hil.runner import Runner
        from hil.scenario import load_scenario
        from hil.transport import open_transport, parse_address

        address = parse_address(target)
        self._transport = open_transport(address)
        self._plant = Plant(load_scenario(str(self.scenario_file)), seed=self.seed,
                            truth_csv=None if self.truth_csv is None else str(self.truth_csv))
        self._runner = Runner(self._plant, self._transport, speed=self.speed)
        self._runner.start(fast=self.lockstep)
        if self.connect == "pty":
            self.address = f"serial://{self._transport.slave_path}:921600"
        self.ready_line = f"plant ready (in process) on {target}"

    @property
    def plant(self):
        """The Plant object (in-process only): for white-box checks of the truth state."""
        if self._plant is None:
            raise RuntimeError("plant is in another process; use truth_csv")
        return self._plant

    def stop(self) -> None:
        if self._proc is not None:
            proc, self._proc = self._proc, None
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(5)
            err = proc.stderr.read()
            proc.stdout.close()
            proc.stderr.close()
            if proc.returncode not in (0, -signal.SIGTERM) and err:
                raise RuntimeError(f"plant exited with {proc.returncode}: {err}")
        if self._runner is not None:
            runner, self._runner = self._runner, None
            try:
                runner.stop()
            finally:
                self._plant.close()
                self._transport.close()

    def restart_on_new_port(self) -> None:
        self.stop()
        self.start()

    @property
    def output(self) -> str:
        return "".join(self._lines)


@pytest.fixture
def plant_factory(tmp_path):
    handles: list[PlantHandle] = []

    def start(scenario: str = "default", overrides: dict | None = None, speed: float = 1.0,
              lockstep: bool = False, connect: str = "udp", in_process: bool = False,
              truth_csv: bool = True, seed: int | None = None) -> PlantHandle:
        path = resolve_preset("scenarios", scenario)
        data = yaml.safe_load(path.read_text()) or {}
        if overrides:
            data = merge(data, overrides)
        n = len(handles)
        sc_file = tmp_path / f"scenario_{n}.yaml"
        sc_file.write_text(yaml.safe_dump(data, sort_keys=False))
        h = PlantHandle(scenario_file=sc_file, speed=speed, lockstep=lockstep, connect=connect,
                        in_process=in_process,
                        truth_csv=(tmp_path / f"truth_{n}.csv") if truth_csv else None, seed=seed)
        handles.append(h)
        return h.start()

    yield start
    errors = []
    for h in handles:
        try:
            h.stop()
        except RuntimeError as e:
            errors.append(str(e))
    if errors:
        pytest.fail("; ".join(errors))


FLIGHT_PRIORITY = 10      # how much a flight test lowers its nice value, where it may


@pytest.fixture(autouse=True)
def flight_priority(request):
    """A flight test (tests/hil/test_fly_*), or any test with a plant of ``plant_factory`` (MAVSDK
    against the plant in real time), runs at a higher scheduling priority, and so does everything
    it starts (the plant, ``companion fly``, MAVSDK's threads: they inherit it).

    Why: a flight is real time, and what these tests check is what the service does with the
    vehicle, not how a flight fares when other programs take its CPU. On a loaded 2-core machine
    the plant (which stands in for an autopilot, a processor of its own) and MAVSDK's receiving
    thread were descheduled for 0.2-0.5 s, and the service rightly read that as stale telemetry
    (failsafe.attitude_max_age_s, 0.2 s as shipped). Linux keeps the nice value per thread: only
    this test's thread is raised, and put back afterwards. Where raising it is not allowed (an
    unprivileged user), the test runs at the normal priority, as before."""
    if not (request.node.nodeid.startswith("tests/hil/test_fly_")
            or "plant_factory" in request.fixturenames):
        yield
        return
    try:
        before = os.getpriority(os.PRIO_PROCESS, 0)
        os.setpriority(os.PRIO_PROCESS, 0, max(-20, before - FLIGHT_PRIORITY))
    except OSError:
        yield
        return
    try:
        yield
    finally:
        os.setpriority(os.PRIO_PROCESS, 0, before)      # lowering a priority is always allowed


@contextlib.asynccontextmanager
async def mavsdk_system(handle: PlantHandle, timeout_s: float = 10.0):
    """MAVSDK 4 (the real library) as the companion: ``async with mavsdk_system(h) as (mavsdk, system)``."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.exceptions import MavsdkConnectionError

    cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
    for attempt in range(3):
        mavsdk = Mavsdk(cfg)
        try:
            await mavsdk.add_any_connection(handle.address)
        except MavsdkConnectionError:
            mavsdk.destroy()
            if attempt == 2 or handle.connect != "udp":
                raise
            handle.restart_on_new_port()        # the free port was taken meanwhile: new port
            continue
        break
    try:
        system = await mavsdk.first_autopilot(timeout_s=timeout_s)
        if system is None:
            raise AssertionError(f"MAVSDK found no autopilot on {handle.address} within {timeout_s} s")
        yield mavsdk, system
    finally:
        mavsdk.destroy()


async def wait_for(predicate, timeout_s: float, poll_s: float = 0.05):
    """Await until ``await predicate()`` is truthy; returns its value or raises AssertionError."""
    import asyncio
    t_end = time.monotonic() + timeout_s
    while True:
        value = await predicate()
        if value:
            return value
        if time.monotonic() > t_end:
            raise AssertionError(f"condition not met within {timeout_s} s (last value {value!r})")
        await asyncio.sleep(poll_s)


async def collect(gen, seconds: float) -> list:
    """The values an async generator (a MAVSDK stream) yields in ``seconds``, each with its
    arrival time: ``[(time.monotonic(), value), ...]``. The generator is closed on the way out."""
    import asyncio
    out = []

    async def consume():
        async with contextlib.aclosing(gen) as g:
            async for v in g:
                out.append((time.monotonic(), v))
    task = asyncio.create_task(consume())
    await asyncio.sleep(seconds)
    task.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await task
    return out
