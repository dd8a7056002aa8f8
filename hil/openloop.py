"""Open-loop, lockstep replay of a recorded setpoint stream into a fresh plant (issue 8 item 2's
engine; ``companion replay FLIGHT --into-plant`` and ``companion fidelity`` build on it).

Not an equation of the paper. The question it answers: given exactly the SET_ATTITUDE_TARGET
stream a companion sent (times, type_mask, quaternion, thrust, body rates), what does the plant
do? Nothing closes the loop: the setpoints are the recorded ones, whatever the plant does.

How one replay runs (:func:`replay_open_loop`):

1. A fresh :class:`hil.plant.Plant` of the scenario (seeded: the same input gives the same output,
   bit for bit) is put at the recorded initial state (position, velocity, attitude, body rates; the
   rotors at the speed that carries the weight, off the ground) at plant time 0, which stands for
   the stream's first setpoint time ``t_s[0]``.
2. The first setpoint is delivered, the vehicle is armed (forced: the recorded flight was already
   in the air) and switched to the external-setpoint mode (PX4 OFFBOARD, ArduPilot GUIDED) by
   MAVLink commands, the way a companion does it.
3. The plant is stepped in lockstep; setpoint ``i`` is encoded as a SET_ATTITUDE_TARGET and fed at
   plant time ``t_s[i] - t_s[0]`` (rounded to the physics step), so the plant meets the recorded
   timing, gaps included (a gap longer than COM_OF_LOSS_T trips the offboard-loss failsafe, as it
   would on the vehicle).
4. The response is sampled every ``1 / sample_hz`` from ``t_s[0]`` to ``t_s[-1] + tail_s``: the true
   state and the estimate the companion would have been sent (the scenario's estimator).

Times in the result are on the stream's clock (``t_s[0]`` is the first sample).

A command line wraps it for callers that must not import ``hil`` (``companion/``)::

    python -m hil openloop STREAM.json [--scenario S] [--seed N] [--sample-hz F] [--tail S] [--out OUT.json]

STREAM.json is :meth:`SetpointStream.to_json` (or :meth:`PositionStream.to_json`, ``"kind":
"position"``) plus ``"initial": InitialState.to_json()``; the
result (:meth:`PlantResponse.to_json`) goes to ``--out`` or stdout.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import numpy as np

from pymavlink.dialects.v20 import common as mavlink

_FORCE_MAGIC = 21196
_PX4_OFFBOARD_MAIN = 6
_ARDUPILOT_GUIDED = 4


def _arr(value, shape_tail: tuple, name: str, n: int | None = None) -> np.ndarray:
    a = np.array(value, dtype=float)
    if a.ndim != 1 + len(shape_tail) or a.shape[1:] != shape_tail or (n is not None and a.shape[0] != n):
        want = "(N" + "".join(f", {s}" for s in shape_tail) + ")"
        raise ValueError(f"{name}: shape {want}" + (f" with N = {n}" if n is not None else "")
                         + f", got {a.shape}")
    return a


def _times(value) -> np.ndarray:
    t = _arr(value, (), "t_s")
    if t.shape[0] == 0 or not np.isfinite(t).all() or np.any(np.diff(t) < 0):
        raise ValueError("t_s: at least one time, finite and non-decreasing")
    return t


@dataclass(frozen=True)
class SetpointStream:
    """A recorded SET_ATTITUDE_TARGET stream, in sending order.

    ``t_s`` (N,) seconds on any clock, non-decreasing; ``type_mask`` (N,) the MAVLink type_mask;
    ``q`` (N, 4) [w, x, y, z] body -> NED; ``thrust`` (N,) normalised collective thrust [0, 1];
    ``body_rates`` (N, 3) rad/s FRD. Fields the type_mask ignores are sent as recorded.
    """

    t_s: np.ndarray
    type_mask: np.ndarray
    q: np.ndarray
    thrust: np.ndarray
    body_rates: np.ndarray

    def __post_init__(self) -> None:
        s = object.__setattr__
        t = _times(self.t_s)
        n = t.shape[0]
        s(self, "t_s", t)
        s(self, "type_mask", np.array(_arr(self.type_mask, (), "type_mask", n), dtype=int))
        s(self, "q", _arr(self.q, (4,), "q", n))
        s(self, "thrust", _arr(self.thrust, (), "thrust", n))
        s(self, "body_rates", _arr(self.body_rates, (3,), "body_rates", n))

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def to_json(self) -> dict:
        return {"t_s": self.t_s.tolist(), "type_mask": self.type_mask.tolist(), "q": self.q.tolist(),
                "thrust": self.thrust.tolist(), "body_rates": self.body_rates.tolist()}

    @classmethod
    def from_json(cls, d: dict) -> "SetpointStream":
        return cls(d["t_s"], d["type_mask"], d["q"], d["thrust"], d["body_rates"])


@dataclass(frozen=True)
class PositionStream:
    """A recorded SET_POSITION_TARGET_LOCAL_NED stream (LOCAL_NED), in sending order: what a
    companion hands PX4's own position controller.

    ``t_s`` (N,); ``pos`` / ``vel`` / ``acc`` (N, 3) NED, NaN where not given (that field's
    ignore bit is set); ``yaw`` (N,) rad, NaN: not given.
    """

    t_s: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    yaw: np.ndarray

    def __post_init__(self) -> None:
        s = object.__setattr__
        t = _times(self.t_s)
        n = t.shape[0]
        s(self, "t_s", t)
        for name in ("pos", "vel", "acc"):
            s(self, name, _arr(getattr(self, name), (3,), name, n))
        s(self, "yaw", _arr(self.yaw, (), "yaw", n))

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def to_json(self) -> dict:
        def nan_none(a):
            return [[None if not math.isfinite(v) else v for v in row] for row in np.atleast_2d(a).tolist()]
        return {"kind": "position", "t_s": self.t_s.tolist(), "pos": nan_none(self.pos),
                "vel": nan_none(self.vel), "acc": nan_none(self.acc), "yaw": nan_none(self.yaw[None, :])[0]}

    @classmethod
    def from_json(cls, d: dict) -> "PositionStream":
        def arr(v):
            return np.array([[np.nan if x is None else x for x in row] for row in v], dtype=float)
        yaw = np.array([np.nan if x is None else x for x in d["yaw"]], dtype=float)
        return cls(d["t_s"], arr(d["pos"]), arr(d["vel"]), arr(d["acc"]), yaw)


@dataclass(frozen=True)
class InitialState:
    """The recorded state at the first setpoint: NED position (m), velocity (m/s), attitude
    [w, x, y, z] body -> NED, body rates (rad/s FRD)."""

    p_ned_m: np.ndarray
    v_ned_m_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    q: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    omega_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        s = object.__setattr__
        for name, size in (("p_ned_m", 3), ("v_ned_m_s", 3), ("q", 4), ("omega_rad_s", 3)):
            a = np.array(getattr(self, name), dtype=float)
            if a.shape != (size,) or not np.isfinite(a).all():
                raise ValueError(f"{name}: {size} finite numbers, got {getattr(self, name)!r}")
            s(self, name, a)
        n = float(np.linalg.norm(self.q))
        if n < 1e-6:
            raise ValueError("q: not a rotation (zero norm)")
        s(self, "q", self.q / n)

    def to_json(self) -> dict:
        return {k: getattr(self, k).tolist() for k in ("p_ned_m", "v_ned_m_s", "q", "omega_rad_s")}

    @classmethod
    def from_json(cls, d: dict) -> "InitialState":
        return cls(d["p_ned_m"], d.get("v_ned_m_s", [0.0] * 3), d.get("q", [1.0, 0.0, 0.0, 0.0]),
                   d.get("omega_rad_s", [0.0] * 3))


@dataclass(frozen=True)
class PlantResponse:
    """What the plant did, sampled at ``sample_hz`` on the stream's clock.

    Truth: ``p`` (M, 3) NED m, ``v`` (M, 3) m/s, ``q`` (M, 4), ``omega`` (M, 3) rad/s FRD.
    Estimate (what telemetry carries): ``est_p``, ``est_v``, ``est_q``. ``thrust_norm`` (M,) the
    collective the plant's controller applied; ``mode`` (M,) the autopilot's mode name;
    ``setpoints_fed`` how many setpoints were delivered.
    """

    t_s: np.ndarray
    p: np.ndarray
    v: np.ndarray
    q: np.ndarray
    omega: np.ndarray
    est_p: np.ndarray
    est_v: np.ndarray
    est_q: np.ndarray
    thrust_norm: np.ndarray
    mode: tuple
    scenario: str
    seed: int
    physics_hz: int
    setpoints_fed: int

    _ARRAYS = ("t_s", "p", "v", "q", "omega", "est_p", "est_v", "est_q", "thrust_norm")

    def to_json(self) -> dict:
        d = {k: getattr(self, k).tolist() for k in self._ARRAYS}
        d.update(mode=list(self.mode), scenario=self.scenario, seed=self.seed, physics_hz=self.physics_hz,
                 setpoints_fed=self.setpoints_fed)
        return d

    @classmethod
    def from_json(cls, d: dict) -> "PlantResponse":
        kw = {k: np.array(d[k], dtype=float) for k in cls._ARRAYS}
        return cls(**kw, mode=tuple(d["mode"]), scenario=d["scenario"], seed=int(d["seed"]),
                   physics_hz=int(d["physics_hz"]), setpoints_fed=int(d["setpoints_fed"]))


def place(plant, initial: InitialState) -> None:
    """Put a fresh plant at ``initial``, in the air: rotors at the speed that carries the weight,
    the estimator (if any) started there."""
    from companion.core.quadrotor import QuadState, Quadrotor
    w_h = plant.vehicle.hover_rotor_speed_rad_s
    st = QuadState(p=initial.p_ned_m.copy(), v=initial.v_ned_m_s.copy(), q=initial.q.copy(),
                   omega=initial.omega_rad_s.copy(), rotors=np.full(4, w_h), on_ground=False)
    plant.x = Quadrotor.pack(st)
    plant._v_prev = np.array(initial.v_ned_m_s)
    plant.reset_estimate()


def _setpoint_msg(mav, stream: SetpointStream, i: int):
    q = stream.q[i]
    r = stream.body_rates[i]
    return mav.set_attitude_target_encode(0, 1, 1, int(stream.type_mask[i]) & 0xFF,
                                          [float(v) for v in q], float(r[0]), float(r[1]), float(r[2]),
                                          float(stream.thrust[i]))


def _position_msg(mav, stream: PositionStream, i: int):
    mask = 0
    fields = []
    for bits, vec in (((1, 2, 4), stream.pos[i]), ((8, 16, 32), stream.vel[i]), ((64, 128, 256), stream.acc[i])):
        for b, v in zip(bits, vec):
            if not math.isfinite(v):
                mask |= b
            fields.append(float(v) if math.isfinite(v) else 0.0)
    yaw = float(stream.yaw[i])
    if not math.isfinite(yaw):
        mask |= 1024
        yaw = 0.0
    mask |= 2048                                              # yaw rate not given
    return mav.set_position_target_local_ned_encode(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, mask, *fields,
                                                    yaw, 0.0)


def replay_open_loop(stream: SetpointStream | PositionStream, initial: InitialState,
                     scenario: str | dict = "px4-sih", seed: int | None = None, sample_hz: float = 50.0,
                     tail_s: float = 0.0, truth_csv: str | None = None) -> PlantResponse:
    """Feed ``stream`` open loop, in lockstep, with its recorded timing, to a fresh plant of
    ``scenario`` (name, path, or a loaded scenario dict) started at ``initial``; return the
    plant's response (see the module docstring). Deterministic for a given seed.

    A :class:`SetpointStream` goes in as SET_ATTITUDE_TARGET; a :class:`PositionStream` as
    SET_POSITION_TARGET_LOCAL_NED, flown by the plant's own position controller (PX4's, on the
    plant's estimate: the loop closes inside the autopilot, never through the stream)."""
    from hil.plant import Plant
    from hil.scenario import load_scenario

    if not sample_hz > 0 or not math.isfinite(sample_hz):
        raise ValueError(f"sample_hz: a number > 0, got {sample_hz!r}")
    if not tail_s >= 0:
        raise ValueError(f"tail_s: a number >= 0, got {tail_s!r}")
    sc = load_scenario(scenario) if isinstance(scenario, (str, type(None))) else scenario
    plant = Plant(sc, seed=seed, truth_csv=truth_csv)
    try:
        place(plant, initial)
        gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        encode = _position_msg if isinstance(stream, PositionStream) else _setpoint_msg
        t0 = float(stream.t_s[0])
        dt = plant.dt_s
        # the first setpoint, then arm and the external-setpoint mode, all at plant time 0
        plant.feed(encode(gcs, stream, 0).pack(gcs))
        plant.feed(gcs.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                           1, _FORCE_MAGIC, 0, 0, 0, 0, 0).pack(gcs))
        if sc["autopilot"] == "px4":
            mode = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, _PX4_OFFBOARD_MAIN, 0)
        else:
            mode = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, _ARDUPILOT_GUIDED, 0)
        plant.feed(gcs.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                           mode[0], mode[1], mode[2], 0, 0, 0, 0).pack(gcs))
        # nothing here reads the telemetry (the response is sampled from the plant): its streams
        # are stopped, each message built and packed only to be dropped was a tenth of the step
        from hil.telemetry import DEFAULT_RATES_HZ
        for mid in DEFAULT_RATES_HZ:
            plant.feed(gcs.command_long_encode(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                               mid, -1, 0, 0, 0, 0, 0).pack(gcs))
        fed = 1
        steps_at = np.rint((stream.t_s - t0) / dt).astype(np.int64)
        end_step = int(steps_at[-1] + round(tail_s / dt))
        sample_every = max(1, int(round(1.0 / (sample_hz * dt))))
        rows: list = []
        modes: list = []

        def sample():
            x = plant.x
            rows.append((plant.t_s + t0, *x[0:13], *plant.est_p, *plant.est_v, *plant.est_q,
                         plant.cascade.thrust_norm))
            modes.append(plant.autopilot.mode_name())

        sample()
        n = len(stream)
        i = 1
        step = 0
        while step < end_step:
            # next event: a setpoint due or a sample due
            next_sample = (step // sample_every + 1) * sample_every
            next_sp = int(steps_at[i]) if i < n else end_step
            target = min(next_sample, next_sp, end_step)
            if target > step:
                plant.step(target - step)
                plant.take_output()
                step = target
            while i < n and steps_at[i] <= step:
                plant.feed(encode(gcs, stream, i).pack(gcs))
                fed += 1
                i += 1
            if step % sample_every == 0:
                sample()
        a = np.array(rows, dtype=float)
        return PlantResponse(t_s=a[:, 0], p=a[:, 1:4], v=a[:, 4:7], q=a[:, 7:11], omega=a[:, 11:14],
                             est_p=a[:, 14:17], est_v=a[:, 17:20], est_q=a[:, 20:24], thrust_norm=a[:, 24],
                             mode=tuple(modes), scenario=str(sc.get("file", scenario)), seed=plant.seed,
                             physics_hz=plant.physics_hz, setpoints_fed=fed)
    finally:
        plant.close()


def main(argv: list[str]) -> int:
    """``python -m hil openloop``: see the module docstring."""
    import argparse
    import sys

    p = argparse.ArgumentParser(prog="python -m hil openloop",
                                description="replay a setpoint stream open loop into a fresh plant")
    p.add_argument("stream", help="JSON: SetpointStream fields plus 'initial' (InitialState fields)")
    p.add_argument("--scenario", default="px4-sih")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--sample-hz", type=float, default=50.0)
    p.add_argument("--tail", type=float, default=0.0, help="seconds sampled after the last setpoint")
    p.add_argument("--out", default=None, help="write the response JSON here (default: stdout)")
    args = p.parse_args(argv)
    try:
        with open(args.stream, encoding="utf-8") as f:
            d = json.load(f)
    except (OSError, ValueError) as e:
        print(f"{args.stream}: cannot read a JSON stream ({e})", file=sys.stderr)
        return 2
    try:
        stream = PositionStream.from_json(d) if d.get("kind") == "position" else SetpointStream.from_json(d)
        initial = InitialState.from_json(d["initial"])
    except (KeyError, TypeError, ValueError) as e:
        print(f"{args.stream}: not a setpoint stream ({e})", file=sys.stderr)
        return 2
    from companion.config import ConfigError
    try:
        r = replay_open_loop(stream, initial, args.scenario, seed=args.seed, sample_hz=args.sample_hz,
                             tail_s=args.tail)
    except ConfigError as e:
        print(str(e), file=sys.stderr)
        return 2
    except ValueError as e:
        print(f"openloop: {e}", file=sys.stderr)
        return 2
    text = json.dumps(r.to_json())
    if args.out:
        with open(args.out, "w", encoding="utf-8") as f:
            f.write(text)
    else:
        print(text)
    return 0
