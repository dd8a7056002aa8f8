"""The flight's control step: from the snapshot and the phase's reference to the setpoint to send.

This is what ``companion fly`` computes each tick (the send left out): the one unit that the
service calls and that ``companion bench step`` and ``companion replay`` are to call (with
:class:`companion.service.reference.FlightReference` for the phase's reference). It runs, in order:

1. the telemetry gate: a non-finite position, velocity, attitude or body rate is refused
   (:class:`companion.service.setpoint.NonFiniteSetpoint`; the service then levels and holds);
2. Fig. 2's outer loop (:mod:`companion.core.position_loop`: one controller per axis, eq. 18 by
   default, any of eqs. 15-18), with its thrust clip in newtons set from the gate's normalised
   limits at the live hover estimate (``thrust_{min,max}_norm * m g / hover``); with a force
   observer (:mod:`companion.core.force_observer`, ``outer_loop.force_observer``) its estimate of
   eq. 7's unmodelled force is fed forward (``accel_offset = -d``), learnt from the measured
   velocity and the thrust last sent, and only while ``observe`` says the autopilot flies that
   thrust (else it is reset and nothing is fed);
3. the hover-thrust scaling ``thrust_norm = hover * T / (m g)`` (the mass cancels);
4. with ``inner_loop="companion"``, the paper's quaternion-error attitude loop
   (:mod:`companion.core.attitude_loop`) on the tilt-gated wanted attitude, giving body rates;
5. the setpoint gates (:mod:`companion.service.setpoint`): finite, tilt and thrust (and rate)
   limits, always on.

With ``velocity_blend`` (a :class:`companion.core.velocity_blend.VelocityBlend`,
``outer_loop.velocity_blend``), 2's error rate is made of the telemetry velocity plus the low-passed
residual of the position's own rate over it (the force observer keeps the telemetry velocity).

With ``lag`` (a :class:`companion.core.lag_compensation.LagCompensation`), 2 sees the state
predicted to when the setpoint takes effect and the feed-forward led by ``tau`` times the
reference's jerk, and the lag model is told what was commanded (without it, the step is the same
to the last bit as before the option existed).

``--setpoints position`` skips 2-5: the reference goes to the autopilot's own position loop.
No asyncio and no clock: time comes in as ``dt_s``. Raises on what must not be sent.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.core.force_observer import thrust_accel
from companion.service import setpoint as sp
from companion.service.failsafe import Failsafe, Verdict, check_finite
from companion.service.fastinit import fast_frozen


@fast_frozen
@dataclass(frozen=True)
class Reference:
    """The phase's reference: NED position, velocity, acceleration (3 floats each: tuples on the
    flight's path, or arrays) and yaw, and its time ``t`` (trajectory time while tracking,
    negative during the transition, nan while holding); ``j``: its jerk (3 floats) where the
    lag compensation's lead asks for it, else None."""

    p: tuple | np.ndarray
    v: tuple | np.ndarray
    a: tuple | np.ndarray
    yaw: float
    t: float
    j: tuple | None = None


@fast_frozen
@dataclass(frozen=True)
class StepInfo:
    """What one step computed besides the setpoint (the flight log's values).

    ``q_d``: the outer loop's wanted attitude before the hard tilt gate; ``q_target``: the
    attitude the setpoint steers to after the gate (the attitude sent, or the one the body rates
    steer to with ``--inner-loop companion``); ``command``: the position loop's output."""

    reference: Reference | None = None
    command: object | None = None            # companion.core.position_loop.PositionCommand
    q_target: tuple | np.ndarray = (math.nan,) * 4
    thrust_norm_raw: float = math.nan
    lag: tuple = (math.nan,) * 5             # horizon_s, tau_s, lead x, y, z (m/s^2)
    force_f: tuple = (math.nan,) * 3         # the force observer's estimate fed (m/s^2 NED), or nan
    observer_state: int = 0                  # OBSERVER_OFF / _ACTIVE / _FROZEN
    blend_r: tuple = (math.nan,) * 3         # the velocity blend's residual added (m/s NED), or nan
    schedule: tuple = (math.nan,) * 3        # the delay schedule's delay_s, k, k_z, or nan
    lag_delay_s: float = math.nan            # the lag compensation's round trip D used, or nan

    @property
    def q_d(self) -> np.ndarray | None:
        """The outer loop's wanted attitude (an array made when read: the step makes none)."""
        return self.command.q_d if self.command is not None else None

    @property
    def t(self) -> float:
        return self.reference.t if self.reference is not None else math.nan


_NAN3, _NAN5 = (math.nan,) * 3, (math.nan,) * 5     # StepInfo's defaults, for the fields unset

#: the flight log's ``force_obs_state``: reset or not fusing / fusing / holding its value (saturated)
OBSERVER_OFF, OBSERVER_ACTIVE, OBSERVER_FROZEN = 0, 1, 2


def _finite(*arrays) -> bool:
    """Every component of these 1-D arrays (or sequences) is finite (floats, no temporaries)."""
    isfinite = math.isfinite
    try:
        for a in arrays:
            if not all(map(isfinite, a.tolist() if type(a) is np.ndarray else a)):
                return False
    except TypeError:                 # not a flat sequence of numbers: the full check says why
        return False
    return True


def _floats(a):
    """An array's components as a list of floats (a sequence as it is)."""
    return a.tolist() if type(a) is np.ndarray else a


class ControlStep:
    """One control step (see the module's docstring); ``position_loop`` and ``attitude_loop`` are
    the core's loops, stepped here and nowhere else during a flight."""

    def __init__(self, position_loop, mass_kg: float, g: float, limits: sp.Limits, *,
                 setpoints: str = "attitude", inner_loop: str = "autopilot", attitude_loop=None,
                 lag=None, force_observer=None, velocity_blend=None, delay_schedule=None):
        self.position_loop = position_loop
        self.attitude_loop = attitude_loop
        self.mass_kg = float(mass_kg)
        self.g = float(g)
        self.limits = limits
        self.setpoints = setpoints
        self.rates = inner_loop == "companion" and attitude_loop is not None
        self.lag = lag                     # LagCompensation or None
        self.observer = force_observer          # companion.core.force_observer.ForceObserver or None
        self._sent = (math.nan, False)          # (thrust_norm, a limit acted) of the last step
        self._position_count = -1               # the telemetry sample the observer last saw
        self.blend = velocity_blend             # companion.core.velocity_blend.VelocityBlend or None
        self._blend_count = -1                  # the telemetry sample the blend last saw
        self.schedule = delay_schedule          # companion.core.delay_schedule.DelaySchedule or None

    @classmethod
    def from_settings(cls, settings, position_loop, mass_kg: float, g: float, attitude_loop=None, *,
                      outer_loop: bool = True, delay_schedule: bool = True) -> "ControlStep":
        """The step as ``settings`` (:class:`companion.service.settings.FlightSettings`) fly it:
        the service, ``bench.flight_step_callable`` and ``hil.lockstep`` build it here, so that an
        outer-loop option is wired once. ``outer_loop=False``: none of the options (the bench's
        ``outer_loop="off"``); ``delay_schedule=False``: the options without the schedule (the
        fixtures that predate it)."""
        from companion.core.delay_schedule import DelaySchedule
        lag = settings.lag_compensation if outer_loop else None
        observer = settings.force_observer if outer_loop else None
        blend = settings.velocity_blend if outer_loop else None
        schedule = settings.delay_schedule if outer_loop and delay_schedule else None
        return cls(position_loop, mass_kg, g, settings.limits, setpoints=settings.setpoints,
                   inner_loop=settings.inner_loop, attitude_loop=attitude_loop, lag=lag,
                   force_observer=observer.build(g) if observer else None,
                   velocity_blend=blend.build() if blend else None,
                   delay_schedule=DelaySchedule(**schedule) if schedule else None)

    def reset(self) -> None:
        """Fresh controller memories (the stream starts)."""
        self.position_loop.reset()
        if self.lag is not None:
            self.lag.reset()
        if self.schedule is not None:
            self.schedule.reset()
        if self.attitude_loop is not None:
            self.attitude_loop.reset()
        self._reset_observer()
        self._reset_blend()

    def _reset_blend(self) -> None:
        if self.blend is not None:
            self.blend.reset()
            self._blend_count = -1

    def _reset_observer(self) -> None:
        if self.observer is not None:
            self.observer.reset()
            self._sent = (math.nan, False)

    def level(self, yaw: float, hover_norm: float) -> tuple[sp.Setpoint, StepInfo]:
        """Level attitude at ``yaw`` and the hover thrust: what goes out when the vehicle cannot be
        steered (stale telemetry, a failed step). The force observer starts again afterwards."""
        self._reset_observer()
        self._reset_blend()
        setp = sp.make_attitude_setpoint(sp.level(yaw), hover_norm, self.limits)
        return setp, StepInfo(q_target=setp.q)

    def compute(self, snap, ref: Reference, hover_norm: float, dt_s: float, age_s: float = math.nan,
                observe: bool = False, rtt_s: float = math.nan):
        """The setpoint for ``ref`` from the telemetry in ``snap`` (``p``, ``v``, ``q``, ``omega``),
        and its :class:`StepInfo`. Raises :class:`~companion.service.setpoint.UnsafeSetpoint`
        (a :class:`~companion.core.errors.NonFiniteError` for NaN/inf) for what must not be sent.
        ``age_s``: the position message's age (the lag compensation's prediction); ``observe``:
        the autopilot flies the thrust this step sends (the force observer learns and feeds only
        then); ``rtt_s``: the link's measured round trip (nan: none; the lag compensation's ``D``
        with ``link_rtt: measured``)."""
        # the telemetry as plain floats, once (the snapshot's arrays are read once per step)
        p, v, q, w = snap.p, snap.v, snap.q, snap.omega
        ndarray = np.ndarray
        if type(p) is ndarray:
            p = p.tolist()
        if type(v) is ndarray:
            v = v.tolist()
        if type(q) is ndarray:
            q = q.tolist()
        if type(w) is ndarray:
            w = w.tolist()
        # the sum of every component a finite float: then each is finite (the one test on the
        # flight's path); a nan or inf, an overflow or a non-number: _finite looks at each
        try:
            p0, p1, p2 = p
            v0, v1, v2 = v
            q0, q1, q2, q3 = q
            w0, w1, w2 = w
            s = p0 + p1 + p2 + v0 + v1 + v2 + q0 + q1 + q2 + q3 + w0 + w1 + w2
        except (TypeError, ValueError):
            s = None
        if (not (type(s) is float and math.isfinite(s) or _finite(p, v, q, w))
                or not 0.5 < math.hypot(*q) < 2.0):
            bad = check_finite(position=snap.p, velocity=snap.v, attitude=snap.q,
                               angular_velocity=snap.omega)
            if bad is None:                    # finite, but zero, denormal or huge: no rotation
                bad = Verdict(Failsafe.NON_FINITE,
                              f"non-finite attitude: |q| = {math.hypot(*q):.3g}")
            raise sp.NonFiniteSetpoint(bad.detail)
        if self.setpoints == "position":
            self._reset_observer()
            self._reset_blend()
            setp = sp.make_position_target(ref.p, ref.v, ref.a, ref.yaw)
            return setp, StepInfo(reference=ref, q_target=setp.q)
        lim = self.limits
        weight = self.mass_kg * self.g
        # the loop's thrust limits in newtons follow the live hover estimate, so that its clip (and
        # its vertical priority at the top) is the same as the normalised gate's
        scale_n = weight / hover_norm                      # newtons per unit of thrust_norm
        loop = self.position_loop
        lo_n, hi_n = lim.thrust_min_norm * scale_n, lim.thrust_max_norm * scale_n
        if lo_n != loop.thrust_min_n or hi_n != loop.thrust_max_n:   # (set already: nothing new)
            loop.set_thrust_limits(lo_n, hi_n)
        obs = self.observer
        offset = force = None
        if obs is not None:
            # the observer's step on the thrust last sent (its estimate, m/s^2 NED); frozen if a
            # limit acted on that step; reset (zero) while the autopilot does not fly our thrust
            thrust, limited = self._sent
            if not observe or not math.isfinite(thrust):
                obs.reset()
                force = obs.estimate
            else:
                count = snap.position_count
                fresh = count != self._position_count
                self._position_count = count
                ax, ay, az = thrust_accel(thrust, hover_norm, self.g, q[0], q[1], q[2], q[3])
                force = obs.update(v[0], v[1], v[2], ax, ay, az, dt_s, limited, fresh)
            offset = (-force[0], -force[1], -force[2])
        blend = self.blend
        blend_r = None
        if blend is not None:
            count = snap.position_count
            blend.update(p, v, dt_s, count != self._blend_count)
            self._blend_count = count
            blend_r = (blend.rx, blend.ry, blend.rz)   # the residual, added to the loop's velocity
        lag = self.lag
        sched = self.schedule
        if lag is None:
            if blend_r is not None:
                v = (v[0] + blend_r[0], v[1] + blend_r[1], v[2] + blend_r[2])
            rp, rv = ref.p, ref.v
            if sched is not None:
                rp, rv = self._scheduled(rp, rv, p, v, q, ref.t, observe, dt_s)
            cmd = loop.update(rp, rv, ref.a, ref.yaw, p, v, dt_s, accel_offset=offset)
        else:
            if (lag.identify or lag.identify_delay) and math.isfinite(ref.t):   # identify
                lag.observe(sp.unit4(q), dt_s)
            # the prediction on the telemetry as it is (its measured acceleration is the
            # velocity's derivative); the blend's residual added to the predicted velocity
            p, v = lag.predict(p, v, age_s, dt_s, rtt_s)
            if blend_r is not None:
                v = (v[0] + blend_r[0], v[1] + blend_r[1], v[2] + blend_r[2])
            rp, rv, ra = ref.p, ref.v, ref.a
            if type(rp) is not tuple or type(rv) is not tuple or type(ra) is not tuple:
                rp, rv, ra = tuple(_floats(rp)), tuple(_floats(rv)), tuple(_floats(ra))
            rp, rv, ra = lag.reference(rp, rv, ra, ref.j)
            if sched is not None:
                rp, rv = self._scheduled(rp, rv, p, v, q, ref.t, observe, dt_s)
            cmd = loop.update(rp, rv, ra, ref.yaw, p, v, dt_s, accel_offset=offset)
        # |f| = thrust / m: the mass cancels in the normalised thrust
        thrust_norm = hover_norm * cmd.thrust_n / weight
        if self.rates:
            # the rates steer to the wanted attitude after the same hard tilt gate as the
            # attitude form, so that this path cannot command past the limit either
            q_gate, tilted = sp.gate_attitude_f(cmd.q_d_f, lim)
            rates = self.attitude_loop.update_rates_f(q_gate, sp.unit4(q), dt_s)
            setp = sp.make_rate_setpoint(rates, thrust_norm, lim, tilt_limited=tilted)
            q_target = q_gate
        else:
            setp = sp.make_attitude_setpoint(cmd.q_d_f, thrust_norm, lim)
            q_target = setp.q
        if lag is None and obs is None and blend is None and sched is None:
            return setp, StepInfo(reference=ref, command=cmd, q_target=q_target,
                                  thrust_norm_raw=thrust_norm)
        lag_v, force_v, state = _NAN5, _NAN3, OBSERVER_OFF
        if lag is not None:
            lag.commanded(cmd.accel_f, q_target, dt_s)
            lead = lag.lead_f
            lag_v = (lag.horizon_s, lag.identifier.tau_s, lead[0], lead[1], lead[2])
        if obs is not None:
            self._sent = (setp.thrust_norm if observe else math.nan,
                          cmd.saturated or setp.tilt_limited or setp.thrust_limited)
            force_v = force
            if obs.active:
                state = OBSERVER_FROZEN if obs.frozen else OBSERVER_ACTIVE
        if blend_r is None:
            blend_r = _NAN3
        sched_v = _NAN3
        if sched is not None:
            sched.commanded(q_target)
            sched_v = (sched.delay_s, sched.k, sched.k_z)
        return setp, StepInfo(ref, cmd, q_target, thrust_norm, lag_v, force_v, state, blend_r,
                              sched_v, lag.delay_used_s if lag is not None else math.nan)

    def _scheduled(self, rp, rv, p, v, q, t: float, observe: bool, dt_s: float):
        """The delay schedule's step: the identification while the autopilot flies the setpoints
        (``observe``) on a reference with a time (the transition, the trajectory), ``k``, the
        reference moved so that the loop sees ``k^2 e`` and ``k e_dot``."""
        sched = self.schedule
        if observe and math.isfinite(t):
            sched.observe(q, dt_s)
        sched.update(dt_s)
        return sched.apply(rp, rv, p, v)
