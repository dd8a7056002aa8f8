"""Delay schedule: the outer loop's bandwidth time-scaled by the loop's round-trip delay.

Fig. 2's outer loop (eq. 18, :mod:`companion.core.position_loop`) closes around the autopilot's
attitude response and the link: the acceleration the vehicle gets is the commanded one through
the attitude lag and the round trip ``D`` of the link (the uplink's latency, which no message
shows, and the downlink's beyond the telemetry age measured from the arrival),
``a(s) = e^{-D s} a_c / (1 + tau s)`` (:mod:`companion.core.lag_compensation`, 4). Per axis the
plant the law sees is a double integrator behind that lag, ``L(s) = C(s) e^{-D s} / (s^2 (1 +
tau s))``. The Z410 gains shipped before 2026-12-18 left about 20 deg of phase margin at the
delay they fly with (PX4's own response: ``D`` about 0.04-0.05 s identified, ``tau`` 0.16-0.27
s); 0.1 s more (50 ms of radio latency each way) costs ``omega_c D`` = 0.47 rad at their
crossover ``omega_c`` (0.74 Hz) and the loop whirls there, at the tilt limit (the gains shipped
since: crossover 0.66 Hz, :func:`crossover_rad_s` behind a 0.16 s lag).

Time scaling restores the margin: for a double-integrator plant the law ``C_k(s) = k^2 C(s / k)``
(``0 < k <= 1``) gives the same loop shape ``k`` times slower, the crossover at ``k omega_c`` with
the controller's phase there unchanged, so the phase the lag and the delay take at crossover,

    ``phi(k) = atan(k omega_c tau) + k omega_c D``,

is all that changes. The schedule chooses the largest ``k <= 1`` that keeps it at what it is
at the reference delay ``D_ref`` (``delay_ref_s``: the round trip the gains were tuned to fly
with), ``phi(k; D) = phi(1; D_ref)`` (Newton's method: ``phi`` is increasing and concave in
``k``); ``k = 1`` whenever ``D <= D_ref``, so a flight at the reference delay is the unscheduled
flight to the bit. ``k`` is bounded below by ``k_min`` and moves at most ``k_rate`` per second.
The vertical axis, which the collective thrust drives without waiting for the attitude, has its
own ``k_z`` from the same rule with the thrust's lag ``tau_z`` (``vertical``; else ``k_z = 1``).

The scaling is applied to the error the law sees, ``e -> k^2 e``, ``e_dot -> k e_dot`` (the
reference handed to the loop is moved accordingly, the feed-forward left as it is): for the
proportional part, the integer-order derivative and the S-plane term of eq. 11 (``ks tanh(k1/2
e + k2/2 e_dot)`` becomes ``ks tanh(k1/2 k^2 e + k2/2 k e_dot)``: its bound ``ks``, an
acceleration, kept) this is ``k^2 C(s / k)`` exactly; the fractional terms of eqs. 16-17 get
``k`` (``D^mu``, rate form) and ``k^2`` (``D^-lambda``) where the exact scaling has ``k^(2-mu)``
and ``k^(2+lambda)``: a little more derivative and integral than the exact scaling (0.75 against
0.69 and 0.56 against 0.45 at ``k = 0.75`` with the shipped orders), which adds phase lead near
crossover.

``D`` is identified on line from commanded against measured tilt by an output-error bank
(:class:`ValleyIdentifier`, as :class:`companion.core.lag_compensation.DelayIdentifier`: the
delay in front of the lag ``tau`` in use) of its own: the lag compensation's prediction is not
moved by it. Its banks step once per block of :data:`BLOCK` control steps, each model exactly
over the block's commands. Until the bank has seen enough excitation ``D`` is ``delay_ref_s``
(``k = 1``).

Plain floats on the per-step path; time comes in as ``dt_s``. Pure: math only.
"""
from __future__ import annotations

import math

from companion.core.errors import ParameterError
from companion.core.lag_compensation import DelayIdentifier, LagIdentifier, _num, body_z_xy


def phase_lag(k: float, omega_c: float, tau_s: float, delay_s: float) -> float:
    """``phi(k)`` of the module docstring (rad): the lag's and the delay's phase at the time-scaled
    crossover ``k omega_c``."""
    w = k * omega_c
    return math.atan(w * tau_s) + w * delay_s


def scale_for(omega_c: float, tau_s: float, delay_s: float, delay_ref_s: float,
              k_min: float) -> float:
    """The largest ``k`` in ``[k_min, 1]`` with ``phi(k; delay_s) <= phi(1; delay_ref_s)``
    (module docstring): 1 when ``delay_s <= delay_ref_s``."""
    budget = phase_lag(1.0, omega_c, tau_s, delay_ref_s)
    if delay_s <= delay_ref_s or phase_lag(1.0, omega_c, tau_s, delay_s) <= budget:
        return 1.0
    if phase_lag(k_min, omega_c, tau_s, delay_s) >= budget:
        return k_min
    # Newton from k = 1: phi is increasing and concave in k, so after the first step the
    # iterates approach the root from below, monotonically
    wt, wd = omega_c * tau_s, omega_c * delay_s
    k = 1.0
    for _ in range(20):
        x = k * wt
        f = math.atan(x) + k * wd - budget
        step = f / (wt / (1.0 + x * x) + wd)
        k -= step
        if abs(step) < 1e-12:
            break
    return min(1.0, max(k_min, k))


def crossover_rad_s(gains: dict, tau_s: float = 0.0) -> float:
    """The crossover (rad/s, ``|L(j omega)| = 1``) of eq. 18's law linearised about zero error
    (``kp + ki s^-lambda + kd s^mu + ks (k1 s^0 + k2 s) / 2``; the keys of a ``position`` gains
    section: ``kp ki kd lam mu`` and optionally ``k1 k2 ks``) on a double integrator behind a lag
    ``tau_s``: what ``crossover_hz`` is for a gain set (bisection on a log grid)."""
    kp, ki, kd = float(gains["kp"]), float(gains.get("ki", 0.0)), float(gains.get("kd", 0.0))
    lam, mu = float(gains.get("lam", 1.0)), float(gains.get("mu", 1.0))
    ks = float(gains.get("ks", 0.0))
    a, b = 0.5 * ks * float(gains.get("k1", 0.0)), 0.5 * ks * float(gains.get("k2", 0.0))

    def mag(w: float) -> float:
        s = complex(0.0, w)
        c = kp + ki * s ** (-lam) + kd * s ** mu + a + b * s
        return abs(c / (s * s * (1.0 + tau_s * s)))

    lo, hi = 1e-3, 1e3
    if not mag(lo) > 1.0 > mag(hi):
        raise ParameterError("gains", "a law with one crossover in [1e-3, 1e3] rad/s", gains)
    for _ in range(200):
        mid = math.sqrt(lo * hi)
        if mag(mid) > 1.0:
            lo = mid
        else:
            hi = mid
    return math.sqrt(lo * hi)


#: the identification's banks step once per block of this many control steps, each model over
#: the block's commands exactly (its response to each step's held command, the weights of
#: :func:`block_weights`), scored against the measurement at the block's end: a seventh of the
#: scoring, of the estimates and of the coefficients' and the rule's updates. The models' paths
#: are those of a bank stepped every step (to the rounding) and the delays keep the step's
#: grid; the scoring sees every 7th sample (at 14 Hz at 100 Hz, of a tilt below 2 Hz). Odd, and
#: prime: the response has a structure of period 2 (the plant's attitude loop, at 250 Hz, runs
#: 2 and 3 times per control step in turn) that blocks of 2, 4 or 8 score at one phase only,
#: the delay then identified 4-8 ms long (measured on recorded lockstep flights, the mean
#: delay on `default` 0.114 s every step, 0.118 at 4, 0.122 at 8, 0.113 at 3 and 7). Measured and
#: refused too: the last command of a block held over it (a model half a step early) on a
#: history of blocks (delays rounded to 0.02 s at every 2nd step), 0.01 s long; the block's mean
#: command held over it, 7 ms short (the fast models of the valley's far side err 10 % more:
#: the valley is shallow). The block step is written out for 7 commands.
BLOCK = 7
#: the shortest lag a valley model keeps (s)
TAU_FLOOR_S = 0.02


def block_weights(a: float) -> tuple:
    """A first-order model stepping by ``y += a (u - y)`` over the 7 steps of a block (``a = 1 -
    exp(-dt / tau)``): ``y_7 = F y_0 + w_1 u_1 + ... + w_7 u_7`` (``u_i`` the command held over
    step ``i``, oldest first, ``w_i = a (1 - a)^(7 - i)``, ``F = (1 - a)^7``); returns ``(F,
    w_1, ..., w_7)``."""
    f = 1.0 - a
    f2 = f * f
    f3 = f2 * f
    a3 = a * f3
    return f3 * f3 * f, a3 * f3, a3 * f2, a3 * f, a3, a * f2, a * f, a


class BlockLagIdentifier(LagIdentifier):
    """The lag-only fit of :class:`~companion.core.lag_compensation.LagIdentifier` (the valley's
    ``tau_0``) stepped per block of :data:`BLOCK` commands (:meth:`update_block`)."""

    def _coeffs(self, dt_s: float) -> None:
        """Each candidate's block step and the forgetting per block (``dt_s``: a step's time)."""
        self._dt = dt_s
        self._weights = tuple(block_weights(-math.expm1(-dt_s / t)) for t in self.candidates)
        self._starts = (-2 * BLOCK,) * len(self.candidates)   # each model: the last block
        self._forget = math.exp(-BLOCK * dt_s / self.window_s)

    def update_block(self, h, y, dt_s: float) -> float:
        """One block: ``h`` the commanded tilt per step (x, y interleaved, oldest first: its
        last :data:`BLOCK` steps the block's), ``y`` the tilt measured at its end (2 floats; the
        caller checked that all are finite), ``dt_s`` a step's time; returns the estimate
        ``tau_s``. The errors are kept as sums (:func:`_score`)."""
        if dt_s != self._dt:
            self._coeffs(dt_s)
        mx, my = y
        _step_models(self, h, self._starts, mx, my)
        _score(self, h[-2] - mx, h[-1] - my, BLOCK * dt_s)   # the lag-free model: the command now
        return self.tau_s


def _step_models(bank, h, starts, mx: float, my: float) -> None:
    """A bank's models over a block (``bank._weights``: each model's :func:`block_weights`;
    model ``j``'s commands over the block: ``h[len(h) + starts[j]:][:2 BLOCK]``, x and y
    interleaved, oldest first), their errors against the tilt ``(mx, my)`` measured at its end
    into ``bank._err`` (sums, as :func:`_score` keeps them). At the first block the models start
    at the measurement."""
    yx, yy, err = bank._yx, bank._yy, bank._err
    lam = bank._forget
    if yx[0] != yx[0]:
        yx[:] = [mx] * len(yx)
        yy[:] = [my] * len(yy)
    end = len(h)
    i = 0
    for (f, w1, w2, w3, w4, w5, w6, w7), b in zip(bank._weights, starts):
        b += end
        u1, v1, u2, v2, u3, v3, u4, v4, u5, v5, u6, v6, u7, v7 = h[b:b + 14]
        x = f * yx[i] + w1 * u1 + w2 * u2 + w3 * u3 + w4 * u4 + w5 * u5 + w6 * u6 + w7 * u7
        z = f * yy[i] + w1 * v1 + w2 * v2 + w3 * v3 + w4 * v4 + w5 * v5 + w6 * v6 + w7 * v7
        yx[i] = x
        yy[i] = z
        x -= mx
        z -= my
        err[i] = lam * err[i] + x * x + z * z
        i += 1


def _score(bank, dx: float, dy: float, block_dt: float, ready: bool = True) -> None:
    """The block's end for a bank whose models' errors are in: the lag-free (or delay-free)
    model's error ``(dx, dy)``, the forgetting's sum, and the estimate once half a window of
    data is in (and the bank is ``ready``). The errors, the lag-free one and the weight are kept
    as sums (``e <- lam e + |d|^2``, not ``lam e + (1 - lam) |d|^2``): the estimates use their
    ratios only."""
    lam = bank._forget
    bank._e0 = lam * bank._e0 + dx * dx + dy * dy
    bank._weight = w = lam * bank._weight + 1.0
    if w * (1.0 - lam) > 0.5 and ready:
        bank._estimate(block_dt)


class ValleyIdentifier(DelayIdentifier):
    """The round trip ``D`` of ``a(s) = e^{-D s} a_c / (1 + tau s)`` along the valley of the
    output error: a lag-only fit (:class:`~companion.core.lag_compensation.LagIdentifier`, no
    delay) gives ``tau_0``, and a response with a delay ``D`` and a lag ``tau`` is, at the low
    frequencies the command has, the same to first order when ``tau + D = tau_0``; the bank's
    models are ``y_j' = (u(t - D_j) - y_j) / tau_j`` with ``tau_j = max(tau_0 - D_j,``
    :data:`TAU_FLOOR_S` ``)``, ``D_j`` evenly on ``[0, delay_max_s]`` (rounded to the step),
    scored, interpolated and approached as
    :class:`~companion.core.lag_compensation.DelayIdentifier` does. Where the command has content
    near the loop's crossover (the whirl's frequency above all) the split shows: a pure delay
    turns the phase further there than a lag of the same low-frequency delay.

    The bank steps once per block of :data:`BLOCK` steps, on the commands of each step (its
    history ``h``). :meth:`push` takes a step's command (True at a block's end),
    :meth:`identify` is the bank's step then; ``update(u, y, tau_0, dt_s)`` both for one step.
    ``tau_s``: the lag that goes with ``delay_s``."""

    def reset(self) -> None:
        super().reset()
        self.h: list = []                       # the commanded tilt per step: x, y, oldest first
        self._blocks = 0                        # blocks pushed (the history is full at _full)
        self._in_block = 0
        self._step_dt = None

    def _coefficients(self, dt_s: float, tau_s: float) -> None:
        """Model ``j``'s block step with its own lag ``max(tau_0 - D_j, TAU_FLOOR_S)``."""
        self._weights = tuple(block_weights(-math.expm1(-dt_s / max(tau_s - d, TAU_FLOOR_S)))
                              for d in self.candidates)

    def _steps(self, dt_s: float) -> None:
        """The delays in steps of ``dt_s``, the forgetting per block; the history starts
        again (its entries are steps of the old ``dt_s``)."""
        self._step_dt = dt_s
        lag_steps = tuple(int(round(d / dt_s)) for d in self.candidates)
        self._keep = lag_steps[-1] + BLOCK
        self._full = -(-self._keep // BLOCK)
        # model j's block: the history's entries [start, start + 2 BLOCK) from its end
        self._starts = tuple(-2 * (BLOCK + n) for n in lag_steps)
        self._forget = math.exp(-BLOCK * dt_s / self.window_s)
        self.h = []
        self._blocks = self._in_block = 0
        self._key = None

    def push(self, ux: float, uy: float, dt_s: float) -> bool:
        """One step's command (its 2 components; a non-finite one is left out); True at a
        block's end."""
        d = ux + uy
        if d - d != 0.0:                        # nan or inf
            return False
        if dt_s != self._step_dt:
            self._steps(dt_s)
        h = self.h
        if not h:                               # before the first: as if always commanded so
            h.extend([ux, uy] * (self._keep - 1))
        h.append(ux)
        h.append(uy)
        n = self._in_block + 1
        if n < BLOCK:
            self._in_block = n
            return False
        self._in_block = 0
        self._blocks += 1
        if len(h) >= 4 * self._keep:
            del h[:-2 * self._keep]
        return True

    def identify(self, y, tau_s: float) -> float:
        """The bank's step at a block's end: ``y`` the tilt measured now (2 floats), ``tau_s``
        the lag-only fit's ``tau_0``; returns the estimate ``delay_s``."""
        mx, my = y
        s = mx + my
        if not s - s == 0.0:
            return self.delay_s
        if tau_s != self._key:
            self._key = tau_s
            self._coefficients(self._step_dt, tau_s)
        h = self.h
        _step_models(self, h, self._starts, mx, my)
        # the delay-free model: the command now
        _score(self, h[-2] - mx, h[-1] - my, BLOCK * self._step_dt, self._blocks >= self._full)
        self.tau_s = max(tau_s - self.delay_s, TAU_FLOOR_S)
        return self.delay_s

    def update(self, u, y, tau_s: float, dt_s: float) -> float:
        """One step: the command of the last step and the tilt measured now (2 floats each),
        ``tau_s`` the lag-only fit's ``tau_0``; returns the estimate ``delay_s``."""
        if self.push(u[0], u[1], dt_s):
            self.identify(y, tau_s)
        return self.delay_s


class DelaySchedule:
    """The schedule of the module docstring for one flight.

    Per step: :meth:`observe` (the attitude measured now against the one commanded last step: the
    delay's identification), :meth:`update` (``k`` and ``k_z`` for this step), :meth:`apply`
    (the reference the loop is to see), then :meth:`commanded` with the attitude sent.
    ``delay_s`` is the delay in use, ``k`` / ``k_z`` the scales (the flight log's values).
    ``attitude_tau_s`` is where the lag-only fit starts; ``thrust_tau_s`` the vertical's lag."""

    def __init__(self, crossover_hz: float = 0.66, delay_ref_s: float = 0.15, k_min: float = 0.5,
                 k_rate: float = 1.0, vertical: bool = False, attitude_tau_s: float = 0.25,
                 thrust_tau_s: float = 0.05, delay_max_s: float = 0.3,
                 identify_window_s: float = 2.0, delay_rate: float = 0.5,
                 min_excitation_deg: float = 1.0):
        self.crossover_hz = _num("crossover_hz", crossover_hz, 0.0, 20.0, lo_open=True)
        self.omega_c = 2.0 * math.pi * self.crossover_hz
        self.delay_max_s = _num("delay_max_s", delay_max_s, 0.0, 1.0, lo_open=True)
        self.delay_ref_s = _num("delay_ref_s", delay_ref_s, 0.0, self.delay_max_s)
        self.k_min = _num("k_min", k_min, 0.0, 1.0, lo_open=True)
        self.k_rate = _num("k_rate", k_rate, 0.0, 10.0, lo_open=True)
        self.vertical = bool(vertical)
        self.attitude_tau_s = _num("attitude_tau_s", attitude_tau_s, 0.05, 0.6)
        self.thrust_tau_s = _num("thrust_tau_s", thrust_tau_s, 0.0, 2.0)
        self.identifier = ValleyIdentifier(
            self.delay_ref_s, self.delay_max_s,
            _num("identify_window_s", identify_window_s, 0.0, 600.0, lo_open=True),
            _num("delay_rate", delay_rate, 0.0, 10.0),
            _num("min_excitation_deg", min_excitation_deg, 0.0, 45.0))
        # tau_0: the lag-only fit the valley is drawn from
        self.lag_identifier = BlockLagIdentifier(self.attitude_tau_s, 0.05, 0.6, identify_window_s,
                                            0.05, min_excitation_deg)
        self.reset()

    def reset(self) -> None:
        """A fresh flight: the delay back to ``delay_ref_s``, ``k = k_z = 1``."""
        self.identifier.reset()
        self.lag_identifier.reset()
        self.identifier.tau_s = self.attitude_tau_s
        self._q_cmd = None
        self.k = self.k_z = 1.0
        self._d = self._tau = math.nan          # what the targets below are the rule's values for
        self._k_target = self._kz_target = 1.0

    @property
    def delay_s(self) -> float:
        """The round trip in use (identified, or ``delay_ref_s`` until then)."""
        return self.identifier.delay_s

    def observe(self, q_meas, dt_s: float) -> None:
        """The attitude measured now (4 floats, normalised here) against the one commanded last
        step: the delay's identification (once a command was given), its banks once per block
        of :data:`BLOCK` steps."""
        q = self._q_cmd
        if q is None:
            return
        w, x, y, z = q                          # its body z axis (body_z_xy)
        ident = self.identifier
        if ident.push(2.0 * (x * z + w * y), 2.0 * (y * z - w * x), dt_s):
            w, x, y, z = q_meas
            n2 = w * w + x * x + y * y + z * z      # the body z axis of q / |q|: quadratic in q
            if n2 > 0.0:
                mx, my = body_z_xy(q_meas)
                m = (mx / n2, my / n2)
                if math.isfinite(m[0] + m[1]):
                    tau_0 = self.lag_identifier.update_block(ident.h, m, dt_s)
                    ident.identify(m, tau_0)

    def update(self, dt_s: float) -> tuple[float, float]:
        """``(k, k_z)`` for this step: towards the rule's values for the delay in use and the lag
        identified with it, at most ``k_rate * dt_s`` each."""
        ident = self.identifier
        d, tau_s = ident.delay_s, ident.tau_s
        if d != self._d or tau_s != self._tau:  # the rule's values, once per new delay or lag
            self._d, self._tau = d, tau_s
            self._kz_target = (scale_for(self.omega_c, self.thrust_tau_s, d, self.delay_ref_s,
                                         self.k_min) if self.vertical else 1.0)
            self._k_target = scale_for(self.omega_c, tau_s, d, self.delay_ref_s, self.k_min)
        k, th = self.k, self._k_target
        if k != th:
            step = self.k_rate * dt_s
            self.k = k + max(-step, min(step, th - k))
        kz, tz = self.k_z, self._kz_target
        if kz != tz:
            step = self.k_rate * dt_s
            self.k_z = kz + max(-step, min(step, tz - kz))
        return self.k, self.k_z

    def apply(self, p_ref, v_ref, p, v):
        """The reference ``(p, v)`` the loop is to see (3-tuples of floats) so that its error is
        ``k^2 e`` and its error rate ``k e_dot`` (``k_z`` on the down axis); as it is at
        ``k = k_z = 1``, the down axis as it is at ``k_z = 1``."""
        k, kz = self.k, self.k_z
        if kz == 1.0:
            if k == 1.0:
                return p_ref, v_ref
            k2 = k * k
            return ((p[0] + k2 * (p_ref[0] - p[0]), p[1] + k2 * (p_ref[1] - p[1]), p_ref[2]),
                    (v[0] + k * (v_ref[0] - v[0]), v[1] + k * (v_ref[1] - v[1]), v_ref[2]))
        k2, kz2 = k * k, kz * kz
        return ((p[0] + k2 * (p_ref[0] - p[0]), p[1] + k2 * (p_ref[1] - p[1]),
                 p[2] + kz2 * (p_ref[2] - p[2])),
                (v[0] + k * (v_ref[0] - v[0]), v[1] + k * (v_ref[1] - v[1]),
                 v[2] + kz * (v_ref[2] - v[2])))

    def commanded(self, q_cmd) -> None:
        """The attitude sent this step (a unit 4-tuple): the identification's input next step."""
        self._q_cmd = q_cmd
