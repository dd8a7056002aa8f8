"""Lag compensation for Fig. 2's outer loop when the inner (attitude) loop is the autopilot's.

The paper's dual loop (Fig. 2) assumes the wanted attitude ``q_d`` of the outer loop is realised
at once, so that the thrust vector of eq. 7, ``m a = R(q) [0, 0, -u1] + m g e_z - K v``, is the one
the outer loop asked for. A real autopilot follows ``q_d`` with a lag (PX4 SITL SIH: roll / pitch
steps rise in about 0.3 s; on the spiral the measured tilt is the commanded one through a first-
order lag of about 0.25 s), and the telemetry the loop reads is some milliseconds old. This module
extends eq. 7 with that lag on the commanded acceleration ``a_c`` (what ``q_d`` and ``u1`` ask
for):

``a(s) = a_c / (1 + tau s)``  (per NED axis; ``a`` the acceleration the vehicle gets)

with ``tau`` the attitude lag on the horizontal axes (the thrust vector turns with the attitude)
and ``tau_z`` (``thrust_tau_s``, the motors') on the vertical one, which the collective thrust
drives without waiting for the attitude. Below, ``tau`` stands for the axis' own.

and gives the outer loop three corrections, each switchable:

1. **Identification** of ``tau`` from commanded against measured attitude (output error): a bank
   of first-order models ``y_i' = (u - y_i) / tau_i`` on the commanded body z axis ``u`` (its NED
   x and y components: the tilt vector), each scored by the exponentially weighted mean square of
   ``y_i - y`` against the measured body z axis ``y`` (window ``identify_window_s``); the best
   candidate (parabolic interpolation in ``log tau``) is the estimate. It is used only while the
   command moves enough to tell (``E_0``, the error of the lag-free model, above
   ``min_excitation_deg`` squared, and the best candidate explaining at least a fifth of it); the
   estimate moves towards it at most ``tau_rate`` seconds per second, within ``[tau_min_s,
   tau_max_s]``. Until then (and without ``identify``) ``tau`` is the configured value.
2. **Prediction** of the state (p, v) to when the setpoint takes effect, ``h = age + D +
   horizon_tau * tau`` ahead (``age``: the measured age of the position message; ``D``: the link's
   round trip, 4). Over the horizon
   the acceleration is the one now, ``a_0``, plus what the commands already sent still have to
   bring, ``(a_c - a_m)(1 - exp(-s / tau))`` (``a_m``: the lag model's response to the commands):

   ``v(h) = v + a_0 h + (a_c - a_m) G_1(h)``,  ``G_1(h) = h - tau (1 - exp(-h / tau))``
   ``p(h) = p + v h + a_0 h^2 / 2 + (a_c - a_m) G_2(h)``,
   ``G_2(h) = h^2 / 2 - tau h + tau^2 (1 - exp(-h / tau))``

   exact for a constant acceleration (``a_c = a_m``). The reference is taken to the same
   instant, ``h_r = d_up + horizon_tau * tau`` after the step's time: the state is ``age +
   d_down`` older than the step (``d_down`` the downlink's share of ``D``, which no arrival time
   shows), the setpoint takes effect ``d_up`` after it (the uplink's share), so ``h - h_r = age +
   d_down`` (4): ``p_r + v_r h_r + a_r h_r^2 / 2 + j_r h_r^3 / 6``, ``v_r + a_r h_r + j_r h_r^2
   / 2`` (the error is the one the setpoint will meet, not the present one plus the distance
   flown meanwhile). Taking the reference ``h`` ahead as well, as this module first did, counted
   the age twice (the vehicle ran ``v age`` ahead of the reference); taking it ``D`` ahead, as it
   next did, counted the downlink twice (the vehicle ran ``v d_down`` ahead).
   ``a_0`` is a complementary estimate: the
   lag model's acceleration at high frequency, the measured one (the derivative of the telemetry
   velocity) at low frequency, ``a_0 = (1 - F) a_m + s F v`` with ``F = 1 / (1 + T_b s)``
   (``accel_blend_s``): no differentiated noise passes, and a force the model does not know (drag,
   wind) still shows in ``a_0`` after ``T_b``.
3. **Lead** on the feed-forward: ``a_ref + tau j_ref`` (``j_ref`` the trajectory's jerk), the
   inverse of the lag to first order, so that the acceleration realised is ``a_ref``; with a link,
   ``a_ref + (d_up + tau) j_ref``, predicted or not: the command sent now is flown from ``d_up``
   on and realised ``tau`` after that (with ``horizon_tau`` 1 it is the reference's acceleration
   at its horizon ``h_r``; the downlink's share is the state's age, not the command's); ``lead``
   off keeps ``a_ref``.

4. **The delay** in front of the lag (a link's latency: the uplink's, which no message shows,
   and the downlink's beyond the age measured from the arrival): ``a(s) = e^{-D s} a_c / (1 + tau
   s)``, ``D = d_up + d_down`` the round trip. The state is ``age + d_down`` old and the setpoint
   takes effect ``d_up`` after it is sent, so the state's horizon is ``age + D`` and the
   reference's ``d_up``; the measured tilt, received now, is the response to the commands of
   ``D`` ago. ``D = delay_s + r`` with ``r`` the link's round trip measured per step (``rtt_s``
   of :meth:`LagCompensation.predict` with ``measured_rtt``, e.g. MAVLink TIMESYNC's,
   :mod:`companion.core.link_delay`; at most ``MAX_RTT_S``; the value in use approaches it at
   most ``RTT_RATE`` s per s and holds while there is none, so that ``D`` never jumps) and
   ``delay_s`` what the link's does not show (the
   autopilot's own latency). Which share of ``D`` is the uplink's no round trip tells:
   ``uplink_share`` (``d_up = uplink_share D``, ``d_down = D - d_up``; 0.5 by default, an
   assumption: a symmetric link). With
   ``identify_delay``, ``D`` is identified (a measured round trip is then unused) as ``tau`` is, by an output-
   error bank (:class:`DelayIdentifier`): ``y_j' = (u(t - D_j) - y_j) / tau`` on the commanded
   tilt of ``D_j`` ago (``D_j`` evenly on ``[0, delay_max_s]``, ``tau`` the lag in use), the best
   (parabolic interpolation) approached at most ``delay_rate`` s per s from ``delay_s``. With
   ``delay_predict`` the prediction of 2 rolls the lag model's accelerations to the commands
   already sent (the last ``n = floor((age + D) / dt)``, which the vehicle flies over the
   horizon: a Smith predictor) instead of holding the latest command:

   ``v(h) = v + d T + dt sum_i a_m,i``,  ``p(h) = p + v T + d T^2 / 2 + dt^2 sum_i a_m,i (n - i - 1/2)``

   with ``T = n dt``, ``d = a_0 - a_m,0`` the force the model does not know (``a_0`` as in 2, its
   high-frequency part the model's acceleration at the state's time, ``a_m,0``); the rest of the
   horizon (``h - T``) as in 2.

Optionally (``rate_filter_s > 0``) the velocity the error rate is made of is low-passed (first
order), for the jitter the S-plane term and the derivative make of a noisy velocity.

Plain floats on the per-step path (no arrays); time comes in as ``dt_s``. Pure: math only.
"""
from __future__ import annotations

import math

from companion.core.errors import ParameterError

#: candidates of the identification bank (geometric between tau_min_s and tau_max_s)
N_CANDIDATES = 9
#: the telemetry age beyond which the prediction reaches no further (s)
MAX_AGE_S = 0.5
#: the measured round trip beyond which the prediction reaches no further (s)
MAX_RTT_S = 0.5
#: the fastest the measured round trip in use moves (s per s): a new estimate, a link that got
#: slower or faster, is approached over time, never jumped to (a jump of D moves the predicted
#: state by v d_down in one step: 0.45 m at 3 m/s for a 0.3 s round trip)
RTT_RATE = 0.1


def _num(name: str, v, lo: float, hi: float, lo_open: bool = False) -> float:
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    ok = ok and (v > lo if lo_open else v >= lo) and v <= hi
    if not ok:
        raise ParameterError(name, f"a number in {'(' if lo_open else '['}{lo:g}, {hi:g}]", v)
    return float(v)


def horizon_gains(h: float, tau: float) -> tuple[float, float]:
    """``(G_1(h), G_2(h))`` of the prediction (module docstring) for a lag ``tau`` (s)."""
    if tau <= 0.0:
        return h, 0.5 * h * h
    x = h / tau
    # 1 - exp(-x) without cancellation for small x
    one_minus = -math.expm1(-x)
    g1 = h - tau * one_minus
    g2 = 0.5 * h * h - tau * h + tau * tau * one_minus
    if x < 1e-3:                     # the series: G_1 = h^2 / (2 tau), G_2 = h^3 / (6 tau)
        g1, g2 = h * x * 0.5, h * h * x / 6.0
    return g1, g2


def predict_state(p, v, a0, a_gap, h: float, tau: float):
    """State ``h`` seconds ahead (module docstring): ``p``, ``v``, ``a0`` (the acceleration now)
    and ``a_gap = a_c - a_m`` are 3-tuples of floats; returns ``(p_h, v_h)`` as 3-tuples."""
    g1, g2 = horizon_gains(h, tau)
    hh = 0.5 * h * h
    return ((p[0] + v[0] * h + a0[0] * hh + a_gap[0] * g2,
             p[1] + v[1] * h + a0[1] * hh + a_gap[1] * g2,
             p[2] + v[2] * h + a0[2] * hh + a_gap[2] * g2),
            (v[0] + a0[0] * h + a_gap[0] * g1,
             v[1] + a0[1] * h + a_gap[1] * g1,
             v[2] + a0[2] * h + a_gap[2] * g1))


def body_z_xy(q) -> tuple[float, float]:
    """NED x and y components of the body z axis of the attitude ``q`` (w, x, y, z; body -> NED):
    the tilt vector the identification compares (unit quaternion assumed)."""
    w, x, y, z = q
    return 2.0 * (x * z + w * y), 2.0 * (y * z - w * x)


def _bank_step(bank, models, ux: float, uy: float, mx: float, my: float) -> None:
    """One step of an output-error bank (``bank``: a :class:`LagIdentifier` or
    :class:`DelayIdentifier`): model ``i`` follows its input ``(cx, cy)`` by ``alpha`` (``models``:
    ``(alpha, cx, cy)`` per model), its error against the measurement ``(mx, my)`` weighted into
    ``bank._err``; the lag-free model's (``(ux, uy)`` itself) into ``bank._e0``."""
    yx, yy, err = bank._yx, bank._yy, bank._err
    lam = bank._forget
    keep = 1.0 - lam
    if yx[0] != yx[0]:                          # first sample: the models start at the measurement
        for i in range(N_CANDIDATES):
            yx[i], yy[i] = mx, my
    for i, (a, cx, cy) in enumerate(models):
        xi = yx[i] + a * (cx - yx[i])
        yi = yy[i] + a * (cy - yy[i])
        yx[i], yy[i] = xi, yi
        dx, dy = xi - mx, yi - my
        err[i] = lam * err[i] + keep * (dx * dx + dy * dy)
    dx, dy = ux - mx, uy - my
    bank._e0 = lam * bank._e0 + keep * (dx * dx + dy * dy)
    bank._weight = lam * bank._weight + keep


class LagIdentifier:
    """Output-error identification of a first-order lag from commanded against measured tilt
    (module docstring, 1). ``update(u, y, dt_s)`` takes the commanded and measured tilt vectors
    (2-tuples); ``tau_s`` is the estimate (``tau0_s`` until identified)."""

    def __init__(self, tau0_s: float, tau_min_s: float, tau_max_s: float, window_s: float,
                 tau_rate: float, min_excitation_deg: float):
        self.tau0_s = float(tau0_s)
        self.tau_min_s, self.tau_max_s = float(tau_min_s), float(tau_max_s)
        self.window_s = float(window_s)
        self.tau_rate = float(tau_rate)
        self.e0_min = math.radians(min_excitation_deg) ** 2
        r = (self.tau_max_s / self.tau_min_s) ** (1.0 / (N_CANDIDATES - 1))
        self.candidates = tuple(self.tau_min_s * r ** i for i in range(N_CANDIDATES - 1)) + (self.tau_max_s,)
        self._dt = None
        self.reset()

    def reset(self) -> None:
        self.tau_s = self.tau0_s
        self.identified = False
        self.target_s = math.nan
        self._yx = [math.nan] * N_CANDIDATES
        self._yy = [math.nan] * N_CANDIDATES
        self._err = [0.0] * N_CANDIDATES
        self._e0 = 0.0
        self._weight = 0.0          # the sum of the forgetting weights so far (warm-up)

    def _coeffs(self, dt_s: float) -> None:
        self._dt = dt_s
        self._alpha = tuple(-math.expm1(-dt_s / t) for t in self.candidates)
        self._forget = math.exp(-dt_s / self.window_s)

    def update(self, u, y, dt_s: float) -> float:
        """One step; returns the estimate ``tau_s``."""
        if dt_s != self._dt:
            self._coeffs(dt_s)
        ux, uy = u
        mx, my = y
        if not (math.isfinite(ux) and math.isfinite(uy) and math.isfinite(mx) and math.isfinite(my)):
            return self.tau_s
        _bank_step(self, [(a, ux, uy) for a in self._alpha], ux, uy, mx, my)
        if self._weight > 0.5:                  # half a window of data at least
            self._estimate(dt_s)
        return self.tau_s

    def _estimate(self, dt_s: float) -> None:
        err = self._err
        i = min(range(N_CANDIDATES), key=err.__getitem__)
        e0 = self._e0 / self._weight
        best = err[i] / self._weight
        if not (e0 > self.e0_min and best < 0.8 * e0):
            return                                  # the command does not move enough to tell
        c = self.candidates
        if 0 < i < N_CANDIDATES - 1:                # parabola through three points in log tau
            l0, l1, l2 = math.log(c[i - 1]), math.log(c[i]), math.log(c[i + 1])
            e_a, e_b, e_c = err[i - 1], err[i], err[i + 1]
            den = e_a - 2.0 * e_b + e_c
            shift = 0.5 * (e_a - e_c) / den if den > 0.0 else 0.0
            target = math.exp(l1 + max(-1.0, min(1.0, shift)) * 0.5 * (l2 - l0))
        else:
            target = c[i]
        self.target_s = target
        if not self.identified:
            self.identified = True
        step = self.tau_rate * dt_s
        t = self.tau_s + max(-step, min(step, target - self.tau_s))
        self.tau_s = max(self.tau_min_s, min(self.tau_max_s, t))


class DelayIdentifier:
    """Output-error identification of the pure delay ``D`` in front of the attitude lag (module
    docstring, 4): a bank of models ``y_j' = (u(t - D_j) - y_j) / tau`` (``tau`` the lag in use),
    ``D_j`` evenly spaced on ``[0, delay_max_s]``, each scored as :class:`LagIdentifier` scores
    its candidates (the same window, excitation gate and parabolic interpolation); the estimate
    ``delay_s`` moves towards the best at most ``delay_rate`` seconds per second, within
    ``[0, delay_max_s]``. ``update(u, y, tau_s, dt_s)``: the tilt commanded last step and the one
    measured now (2-tuples)."""

    def __init__(self, delay0_s: float, delay_max_s: float, window_s: float, delay_rate: float,
                 min_excitation_deg: float):
        self.delay0_s = float(delay0_s)
        self.delay_max_s = float(delay_max_s)
        self.window_s = float(window_s)
        self.delay_rate = float(delay_rate)
        self.e0_min = math.radians(min_excitation_deg) ** 2
        self.candidates = tuple(self.delay_max_s * i / (N_CANDIDATES - 1) for i in range(N_CANDIDATES))
        self._dt = self._key = None
        self.reset()

    def reset(self) -> None:
        self.delay_s = self.delay0_s
        self.identified = False
        self.target_s = math.nan
        self._u: list = []                      # the commanded tilts, newest last
        self._yx = [math.nan] * N_CANDIDATES
        self._yy = [math.nan] * N_CANDIDATES
        self._err = [0.0] * N_CANDIDATES
        self._e0 = 0.0
        self._weight = 0.0

    def update(self, u, y, tau_s: float, dt_s: float) -> float:
        """One step; returns the estimate ``delay_s``."""
        ux, uy = u
        mx, my = y
        if not (math.isfinite(ux) and math.isfinite(uy) and math.isfinite(mx) and math.isfinite(my)):
            return self.delay_s
        key = (dt_s, tau_s)
        if key != self._key:
            self._key = key
            self._coefficients(dt_s, tau_s)
        buf = self._u
        buf.append((ux, uy))
        n = len(buf)
        keep_n = self._lag_steps[-1] + 1
        if n > keep_n:
            del buf[:n - keep_n]
            n = keep_n
        _bank_step(self, [(a, *(buf[-1 - k] if k < n else buf[0]))
                          for a, k in zip(self._alphas, self._lag_steps)], ux, uy, mx, my)
        if self._weight > 0.5 and n == keep_n:
            self._estimate(dt_s)
        return self.delay_s

    def _coefficients(self, dt_s: float, tau_s: float) -> None:
        """Each model's step (all the lag ``tau_s``), its delay in steps, the forgetting."""
        a = -math.expm1(-dt_s / tau_s) if tau_s > 0.0 else 1.0
        self._alphas = (a,) * N_CANDIDATES
        self._lag_steps = tuple(int(round(d / dt_s)) for d in self.candidates)
        self._forget = math.exp(-dt_s / self.window_s)

    def _estimate(self, dt_s: float) -> None:
        err = self._err
        i = min(range(N_CANDIDATES), key=err.__getitem__)
        if not (self._e0 / self._weight > self.e0_min and err[i] < 0.8 * self._e0):
            return                                  # the command does not move enough to tell
        c = self.candidates
        if 0 < i < N_CANDIDATES - 1:                # parabola through three evenly spaced points
            den = err[i - 1] - 2.0 * err[i] + err[i + 1]
            shift = 0.5 * (err[i - 1] - err[i + 1]) / den if den > 0.0 else 0.0
            target = c[i] + max(-1.0, min(1.0, shift)) * (c[1] - c[0])
        else:
            target = c[i]
        self.target_s = target
        self.identified = True
        step = self.delay_rate * dt_s
        d = self.delay_s + max(-step, min(step, target - self.delay_s))
        self.delay_s = max(0.0, min(self.delay_max_s, d))


class LagCompensation:
    """The three corrections of the module docstring for one flight (or one simulated run).

    Per step, in order: :meth:`observe` (the commanded and measured attitude: identification),
    :meth:`predict` (the state the controller is to see), :meth:`reference` (the reference at
    the same instant, and the lead), then
    :meth:`commanded` with the acceleration asked for and the attitude sent.
    ``horizon_s`` (the state's), ``horizon_ref_s`` (the reference's: ``horizon_s`` less the
    telemetry age), ``tau_s`` and ``lead_f`` are the last step's values (the flight log's)."""

    def __init__(self, tau_s: float, *, identify: bool = False, predict: bool = True,
                 lead: bool = True, tau_min_s: float = 0.05, tau_max_s: float = 0.6,
                 identify_window_s: float = 10.0, tau_rate: float = 0.05,
                 min_excitation_deg: float = 1.0, delay_s: float = 0.0, horizon_tau: float = 1.0,
                 accel_blend_s: float = 0.2, rate_filter_s: float = 0.0,
                 thrust_tau_s: float = 0.05, delay_predict: bool = False,
                 identify_delay: bool = False, delay_max_s: float = 0.3, delay_rate: float = 0.05,
                 uplink_share: float = 0.5, measured_rtt: bool = False):
        self.tau_min_s = _num("tau_min_s", tau_min_s, 0.0, 5.0, lo_open=True)
        self.tau_max_s = _num("tau_max_s", tau_max_s, self.tau_min_s, 5.0, lo_open=True)
        self.tau0_s = _num("attitude_tau_s", tau_s, self.tau_min_s, self.tau_max_s)
        self.identify = bool(identify)
        self.predict_on = bool(predict)
        self.lead_on = bool(lead)
        self.delay_s = _num("delay_s", delay_s, 0.0, 1.0)
        self.uplink_share = _num("uplink_share", uplink_share, 0.0, 1.0)
        self.measured_rtt = bool(measured_rtt)
        # the measured round trip in use: the link's, so kept across a reset (a new stream on
        # the same link); it starts at 0 and moves at most RTT_RATE s per s (round_trip)
        self.rtt_used_s = 0.0
        self.horizon_tau = _num("horizon_tau", horizon_tau, 0.0, 3.0)
        self.accel_blend_s = _num("accel_blend_s", accel_blend_s, 0.0, 60.0, lo_open=True)
        self.rate_filter_s = _num("rate_filter_s", rate_filter_s, 0.0, 1.0)
        self.thrust_tau_s = _num("thrust_tau_s", thrust_tau_s, 0.0, 2.0)
        self.delay_predict = bool(delay_predict)
        self.identify_delay = bool(identify_delay)
        self.delay_max_s = _num("delay_max_s", delay_max_s, 0.0, 1.0, lo_open=True)
        if self.identify_delay and self.delay_s > self.delay_max_s:
            raise ParameterError("delay_s", f"at most delay_max_s ({self.delay_max_s:g})", delay_s)
        self.delay_identifier = DelayIdentifier(
            self.delay_s, self.delay_max_s, _num("identify_window_s", identify_window_s, 0.0, 600.0, lo_open=True),
            _num("delay_rate", delay_rate, 0.0, 10.0), min_excitation_deg)
        self.identifier = LagIdentifier(
            self.tau0_s, self.tau_min_s, self.tau_max_s,
            _num("identify_window_s", identify_window_s, 0.0, 600.0, lo_open=True),
            _num("tau_rate", tau_rate, 0.0, 10.0), _num("min_excitation_deg", min_excitation_deg, 0.0, 45.0))
        self.reset()

    def reset(self) -> None:
        """A fresh flight: the lag model at rest, tau back to the configured value."""
        self.identifier.reset()
        self.delay_identifier.reset()
        self._hist: list = []               # delay_predict: the lag model's accelerations, newest last
        self._am = (0.0, 0.0, 0.0)          # the lag model's acceleration
        self._am_lp = (0.0, 0.0, 0.0)       # F a_m
        self._v_lp: tuple | None = None     # F v
        self._v_f: list | None = None       # the rate filter's velocity
        self._ac = (0.0, 0.0, 0.0)          # the last commanded acceleration
        self._q_cmd = None                  # the last commanded attitude
        self.horizon_s = 0.0              # horizontal axes' horizon (the vertical: horizon_z_s)
        self.horizon_z_s = 0.0
        self.horizon_ref_s = self.horizon_ref_z_s = 0.0   # the reference's (less the age)
        self.delay_used_s = self.round_trip()    # D of the last predict (s)
        self.downlink_s = (1.0 - self.uplink_share) * self.delay_used_s   # its d_down (s)
        self.lead_f = (0.0, 0.0, 0.0)
        # coefficients computed once per dt_s (and tau): the same floats as computed each step
        self._pred_dt = self._cmd_key = self._gains_key = None
        self._ref_powers = (math.nan,) * 6

    @property
    def tau_s(self) -> float:
        """The lag in use: identified (``identify``) or configured."""
        return self.identifier.tau_s

    @property
    def delay_now_s(self) -> float:
        """The round trip in use beyond the telemetry age without a measured one: identified
        (``identify_delay``) or ``delay_s``."""
        return self.delay_identifier.delay_s if self.identify_delay else self.delay_s

    def round_trip(self, rtt_s: float = math.nan, dt_s: float = 0.0) -> float:
        """``D`` (module docstring, 4): identified (``identify_delay``), else ``delay_s`` plus, with
        ``measured_rtt``, the measured link round trip in use, ``rtt_used_s``: it moves towards
        ``rtt_s`` (at most ``MAX_RTT_S``) by at most ``RTT_RATE * dt_s``, and holds where it is
        when there is none (``rtt_s`` nan or not positive: no answer yet, or answers stopped; a
        link whose answers stop has not got faster). ``dt_s`` 0: read it, no move."""
        if self.identify_delay:
            return self.delay_identifier.delay_s
        if not self.measured_rtt:
            return self.delay_s
        used = self.rtt_used_s
        if rtt_s > 0.0 and dt_s > 0.0:              # nan compares False
            target = rtt_s if rtt_s < MAX_RTT_S else MAX_RTT_S
            step = RTT_RATE * dt_s
            d = target - used
            used += step if d > step else (-step if d < -step else d)
            self.rtt_used_s = used
        return self.delay_s + used

    def observe(self, q_meas, dt_s: float) -> None:
        """The attitude measured now (a unit 4-tuple) against the one commanded last step:
        identification (only with ``identify``, once a command was given)."""
        if self._q_cmd is None:
            return
        u, y = body_z_xy(self._q_cmd), body_z_xy(q_meas)
        if self.identify:
            self.identifier.update(u, y, dt_s)
        if self.identify_delay:
            self.delay_identifier.update(u, y, self.identifier.tau_s, dt_s)

    def predict(self, p, v, age_s: float, dt_s: float, rtt_s: float = math.nan):
        """``(p, v)`` as the controller is to see them (3-tuples): predicted ``h`` ahead with
        ``predict``, the velocity low-passed with ``rate_filter_s``. ``age_s``: the position
        message's age (nan or negative: 0); ``rtt_s``: the link's measured round trip (nan: none;
        module docstring, 4)."""
        if dt_s != self._pred_dt:                   # the blend's coefficients, once per dt_s
            x = dt_s / self.accel_blend_s
            self._pred_dt = dt_s
            # s F v on the grid: (v - F v) (e^x - 1) / dt_s, exact for a velocity ramp
            self._pred_k = (-math.expm1(-x), math.expm1(x) / dt_s,
                            -math.expm1(-dt_s / self.rate_filter_s) if self.rate_filter_s > 0.0
                            else math.nan)
        k, d_gain, kf = self._pred_k
        v0, v1, v2 = v[0], v[1], v[2]
        vlp = self._v_lp
        if vlp is None:
            vlp = (v0, v1, v2)
        m0, m1, m2 = self._am
        delay = self.round_trip(rtt_s, dt_s)        # D, and its shares
        up = self.uplink_share * delay
        self.delay_used_s, self.downlink_s = delay, delay - up
        roll = 0
        if self.delay_predict and self.predict_on:
            # the commands in flight: the state is age + delay older than the setpoint's effect
            age_r = min(age_s, MAX_AGE_S) if age_s > 0.0 else 0.0
            roll = min(int((age_r + delay) / dt_s + 1e-9), len(self._hist))
            if roll > 0:                            # the model's acceleration at the state's time
                m0, m1, m2 = self._hist[-roll]
        f0, f1, f2 = vlp                     # F v
        n0, n1, n2 = self._am_lp              # F a_m
        # (1 - F) a_m + s F v, with s F v = (v - F v) / T_b (its discrete form)
        f0, f1, f2 = f0 + k * (v0 - f0), f1 + k * (v1 - f1), f2 + k * (v2 - f2)
        n0, n1, n2 = n0 + k * (m0 - n0), n1 + k * (m1 - n1), n2 + k * (m2 - n2)
        self._v_lp, self._am_lp = (f0, f1, f2), (n0, n1, n2)
        a00 = m0 - n0 + (v0 - f0) * d_gain
        a01 = m1 - n1 + (v1 - f1) * d_gain
        a02 = m2 - n2 + (v2 - f2) * d_gain
        if self.rate_filter_s > 0.0:
            vf = self._v_f
            if vf is None:
                vf = self._v_f = list(v)
            for i in range(3):
                vf[i] += kf * (v[i] - vf[i])
            v = (vf[0], vf[1], vf[2])
            v0, v1, v2 = v
        if not self.predict_on:
            self.horizon_s = self.horizon_z_s = self.horizon_ref_s = self.horizon_ref_z_s = 0.0
            return p, v
        # nan compares False: 0; beyond MAX_AGE_S (stale: the failsafe's business) no further
        age = (MAX_AGE_S if MAX_AGE_S < age_s else age_s) if age_s > 0.0 else 0.0   # min()'s
        tau, tau_z = self.identifier.tau_s, self.thrust_tau_s
        # the reference to when the setpoint takes effect (d_up after the step), the state
        # (age + d_down older than the step) to the same instant
        hr = up + self.horizon_tau * tau
        hrz = up + self.horizon_tau * tau_z
        back = age + self.downlink_s
        h, hz = back + hr, back + hrz
        self.horizon_s, self.horizon_z_s = h, hz
        self.horizon_ref_s, self.horizon_ref_z_s = hr, hrz
        ac = self._ac
        if roll > 0:
            return self._rollout(p, (v0, v1, v2), (a00, a01, a02), (m0, m1, m2), roll, h, hz, dt_s)
        # predict_state's sums, the horizontal axes over h (tau), the vertical over hz (tau_z)
        key = (h, tau, hz, tau_z)
        if key != self._gains_key:                  # the horizons' gains, once per horizon
            self._gains_key = key
            self._gains = horizon_gains(h, tau) + horizon_gains(hz, tau_z) + (0.5 * h * h,
                                                                               0.5 * hz * hz)
        g1, g2, g1z, g2z, hh, hhz = self._gains
        p0, p1, p2 = p[0], p[1], p[2]
        gx, gy, gz = ac[0] - m0, ac[1] - m1, ac[2] - m2
        return ((p0 + v0 * h + a00 * hh + gx * g2, p1 + v1 * h + a01 * hh + gy * g2,
                 p2 + v2 * hz + a02 * hhz + gz * g2z),
                (v0 + a00 * h + gx * g1, v1 + a01 * h + gy * g1, v2 + a02 * hz + gz * g1z))

    def _rollout(self, p, v, a0, base, n: int, h: float, hz: float, dt_s: float):
        """The prediction with ``delay_predict`` (module docstring, 4): over ``T = n dt_s`` the
        lag model's accelerations to the commands already sent (the last ``n``) plus the force the
        model does not know (``a0 - base``, ``base`` the model's at the state's time), then the
        rest of the horizon (``h - T``, ``hz - T``) as without it."""
        hist = self._hist
        t_roll = n * dt_s
        tt = 0.5 * t_roll * t_roll
        dd = dt_s * dt_s
        out_p, out_v = [], []
        ac, last = self._ac, hist[-1]
        for ax in range(3):
            d = a0[ax] - base[ax]
            s1 = s2 = 0.0
            w = n - 0.5
            for i in range(len(hist) - n, len(hist)):
                a = hist[i][ax]
                s1 += a
                s2 += a * w
                w -= 1.0
            pp = p[ax] + v[ax] * t_roll + d * tt + dd * s2
            vv = v[ax] + d * t_roll + dt_s * s1
            e = (h if ax < 2 else hz) - t_roll
            if e > 0.0:
                g1, g2 = horizon_gains(e, self.identifier.tau_s if ax < 2 else self.thrust_tau_s)
                a_end, gap = last[ax] + d, ac[ax] - last[ax]
                pp += vv * e + 0.5 * a_end * e * e + gap * g2
                vv += a_end * e + gap * g1
            out_p.append(pp)
            out_v.append(vv)
        return (out_p[0], out_p[1], out_p[2]), (out_v[0], out_v[1], out_v[2])

    def reference(self, p_ref, v_ref, a_ref, jerk):
        """The reference the controller is to track, ``(p, v, a)`` (3-tuples; ``jerk`` None:
        taken as 0): with ``predict``, p and v at the horizon of the last :meth:`predict` less
        the state's own age (``age + d_down``: the reference is the step's own); with ``lead``,
        the acceleration ``a_ref + (d_up + tau) j`` (``d_up`` the last :meth:`predict`'s)."""
        j0, j1, j2 = jerk if jerk is not None else (0.0, 0.0, 0.0)
        f0, f1, f2 = a_ref
        if self.predict_on:
            h, hz = self.horizon_ref_s, self.horizon_ref_z_s
            powers = self._ref_powers
            if powers[0] != h or powers[1] != hz:      # the horizons' powers, once per horizon
                powers = self._ref_powers = (h, hz, 0.5 * h * h, h * h * h / 6.0, 0.5 * hz * hz,
                                             hz * hz * hz / 6.0)
            h2, h3, hz2, hz3 = powers[2:]
            u0, u1, u2 = v_ref
            p_ref = (p_ref[0] + u0 * h + f0 * h2 + j0 * h3,
                     p_ref[1] + u1 * h + f1 * h2 + j1 * h3,
                     p_ref[2] + u2 * hz + f2 * hz2 + j2 * hz3)
            v_ref = (u0 + f0 * h + j0 * h2, u1 + f1 * h + j1 * h2, u2 + f2 * hz + j2 * hz2)
        if not self.lead_on:
            self.lead_f = (0.0, 0.0, 0.0)
            return p_ref, v_ref, a_ref
        # d_up + tau: the share of it the reference was taken ahead by is the acceleration's
        # there, the rest is the lag's inverse (predict or not, the same lead)
        d = self.delay_used_s - self.downlink_s
        h, hz = d + self.identifier.tau_s, d + self.thrust_tau_s
        lx, ly, lz = h * j0, h * j1, hz * j2
        self.lead_f = (lx, ly, lz)
        return p_ref, v_ref, (f0 + lx, f1 + ly, f2 + lz)

    def commanded(self, accel, q_cmd, dt_s: float) -> None:
        """The acceleration the loop asked for this step (3 floats; the lag model follows it) and
        the attitude sent for it (a unit 4-tuple; the identification's input next step)."""
        self._q_cmd = q_cmd
        c0, c1, c2 = accel[0], accel[1], accel[2]
        if not (type(c0) is float and type(c1) is float and type(c2) is float):
            c0, c1, c2 = float(c0), float(c1), float(c2)
        if not math.isfinite(c0 + c1 + c2) and not (math.isfinite(c0) and math.isfinite(c1)
                                                    and math.isfinite(c2)):
            return
        self._ac = (c0, c1, c2)
        key = (dt_s, self.identifier.tau_s)
        if key != self._cmd_key:                # the lag model's coefficients, once per dt and tau
            self._cmd_key = key
            self._cmd_a = (-math.expm1(-dt_s / key[1]),
                           -math.expm1(-dt_s / self.thrust_tau_s) if self.thrust_tau_s > 0.0 else 1.0)
        a, az = self._cmd_a
        m0, m1, m2 = self._am
        am = self._am = (m0 + a * (c0 - m0), m1 + a * (c1 - m1), m2 + az * (c2 - m2))
        if self.delay_predict:
            hist = self._hist
            hist.append(am)
            if len(hist) > self._hist_n(dt_s):
                del hist[0]

    def _hist_n(self, dt_s: float) -> int:
        """The commands a prediction can reach back to: the oldest telemetry and the longest
        delay."""
        longest = max(self.delay_max_s, self.delay_s + (MAX_RTT_S if self.measured_rtt else 0.0))
        return int((MAX_AGE_S + longest) / dt_s) + 2
