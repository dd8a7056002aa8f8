"""Streaming fractional-order operators: the paper's eq. 14 (Grunwald-Letnikov), an Oustaloup
band-limited filter, and the rebuilt integral of eq. 17.

Every operator takes one sample per call and returns one sample (``update``), vectorised over
``channels`` (e.g. the three axes). A positive ``order`` is a fractional derivative ``D^order``, a
negative one a fractional integral, ``0`` the identity (eq. 13).

- eq. 14, Grunwald-Letnikov: ``D^a f(t_n) ~ h^-a sum_{j=0}^{M-1} w_j f(t_n - j h)``,
  ``w_0 = 1, w_j = w_{j-1} (1 - (a + 1) / j)``, with the sum cut to the last ``M = memory`` samples
  (the short-memory principle; :class:`GrunwaldLetnikov`). Samples before the first one are zero
  (lower terminal ``t_0`` = the first sample), as in eq. 14. :func:`gl_full_history` is the slow,
  obviously right reference over the whole history.
- Oustaloup's recursive approximation of ``s^a`` on a band ``[w_b, w_h]`` with ``2 n + 1``
  zero/pole pairs, discretised section by section (Tustin with each corner prewarped, or the
  matched-z transform) and run as a cascade of first-order sections (:class:`Oustaloup`). Orders
  with ``|a| >= 1`` are split into an integer part (backward difference / trapezoidal integrator)
  and a fractional part in ``(-1, 1)``.
- eq. 17, the rebuilt integral ``k_I s^(1-lambda) / s``: a fractional derivative of order
  ``1 - lambda`` followed by an integer integrator, clamped for anti-windup
  (:class:`RebuiltIntegral`). Its integer integrator keeps the whole history, so a constant error
  is integrated for ever (zero steady-state error) even when the fractional part is approximated.

Fixed grid: every operator is built for one step ``step_s`` and assumes its samples arrive exactly
``step_s`` apart. It does not read a clock and cannot see jitter: a caller fed from a jittering
loop must keep a fixed-rate grid (or resample onto one) and measure the jitter (the controllers
count off-grid steps). An operator fed uneven samples is silently wrong.

Pure: numpy and math only.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from companion.core.errors import ParameterError

__all__ = [
    "gl_weights",
    "gl_full_history",
    "GrunwaldLetnikov",
    "Oustaloup",
    "Identity",
    "RebuiltIntegral",
    "make_operator",
    "oustaloup_zpk",
    "OPERATOR_METHODS",
    "DISCRETIZATIONS",
]

OPERATOR_METHODS = ("gl", "oustaloup")
DISCRETIZATIONS = ("tustin", "matched")


def _check_step(step_s: float) -> float:
    h = float(step_s)
    if not math.isfinite(h) or h <= 0.0:
        raise ParameterError("step_s", "a finite number > 0", step_s)
    return h


def _check_order(order: float) -> float:
    a = float(order)
    if not math.isfinite(a):
        raise ParameterError("order", "a finite number", order)
    return a


def _check_channels(channels: int) -> int:
    if isinstance(channels, bool) or int(channels) != channels or channels < 1:
        raise ParameterError("channels", "an integer >= 1", channels)
    return int(channels)


def _sample(x, channels: int) -> np.ndarray:
    """One input sample as a float array of shape (channels,); refuses non-finite values."""
    a = np.asarray(x, dtype=float)
    if a.shape != (channels,):
        if a.ndim == 0:
            a = np.full(channels, float(a))
        else:
            raise ValueError(f"expected a scalar or shape ({channels},), got shape {a.shape}")
    if not all(map(math.isfinite, a.tolist())):   # 5x faster than isfinite().all() for 3 channels
        raise ValueError(f"non-finite input sample {a.tolist()}")
    return a


def gl_weights(order: float, n: int) -> np.ndarray:
    """The first ``n`` Grunwald-Letnikov weights of eq. 14, ``w_j = (-1)^j binom(order, j)``.

    ``w_0 = 1, w_j = w_{j-1} (1 - (order + 1) / j)``. For a negative order they are the weights of a
    fractional integral; for a non-negative integer order they end in zeros.
    """
    a = _check_order(order)
    if int(n) != n or n < 1:
        raise ParameterError("n", "an integer >= 1", n)
    n = int(n)
    w = np.empty(n)
    w[0] = 1.0
    if n > 1:
        j = np.arange(1, n, dtype=float)
        w[1:] = np.cumprod(1.0 - (a + 1.0) / j)
    return w


def gl_full_history(order: float, step_s: float, samples) -> np.ndarray:
    """Reference: eq. 14 over the whole history, sample by sample, the obvious way (slow).

    ``samples`` has shape (N,) or (N, channels); returns the same shape:
    ``y_n = h^-a sum_{j=0}^{n} w_j x_{n-j}``. Meant for tests and for checking the streaming forms.
    """
    a = _check_order(order)
    h = _check_step(step_s)
    x = np.asarray(samples, dtype=float)
    w = gl_weights(a, max(1, x.shape[0]))
    y = np.zeros_like(x)
    for n in range(x.shape[0]):
        acc = np.zeros_like(x[0])
        for j in range(n + 1):
            acc = acc + w[j] * x[n - j]
        y[n] = acc * h ** (-a)
    return y


class GrunwaldLetnikov:
    """Eq. 14 with bounded memory: ``D^order x`` from the last ``memory`` samples (current included).

    The history is a ring buffer written twice (positions ``p`` and ``p + memory``), so the last
    ``memory`` samples are always one contiguous slice, oldest first; one dot product with the
    reversed, pre-scaled weights gives the output. ``memory * step_s`` seconds of history are kept
    (the short-memory principle: the error from the cut is of order ``|x| L^-order / |Gamma(1-order)|``
    for ``L = memory * step_s``; for a fractional integral the cut loses the old area, so prefer
    :class:`RebuiltIntegral` for integral action).
    """

    def __init__(self, order: float, step_s: float, memory: int, channels: int = 1):
        self.order = _check_order(order)
        self.step_s = _check_step(step_s)
        self.channels = _check_channels(channels)
        if isinstance(memory, bool) or int(memory) != memory or memory < 1:
            raise ParameterError("memory", "an integer >= 1 (samples)", memory)
        self.memory = int(memory)
        w = gl_weights(self.order, self.memory) * self.step_s ** (-self.order)
        self.weights = w                                   # w_j h^-a, j = 0..memory-1
        self._w_rev = np.ascontiguousarray(w[::-1])        # oldest sample first
        self._buf = np.zeros((2 * self.memory, self.channels))
        self._pos = 0
        self._out = np.zeros(self.channels)                # output buffer of _push
        self._out_floats = memoryview(self._out).tolist    # its floats (cheaper than ndarray's)
        self._flat = self._buf.reshape(-1)                 # a view (reset/prime write in place)
        # scalar stores through a memoryview of the same memory: a third of numpy's item
        # assignment, the same doubles stored
        self._store = memoryview(self._flat)
        # the window of the last memory samples after a write at p, made once (no view per step)
        self._windows = [self._buf[p + 1:p + 1 + self.memory] for p in range(self.memory)]

    def reset(self) -> None:
        """Forget the history (the input is zero before the next sample)."""
        self._buf.fill(0.0)
        self._pos = 0

    def prime(self, x0) -> None:
        """Fill the history with ``x0``: the input is taken as constant ``x0`` before the next sample."""
        self._buf[:] = _sample(x0, self.channels)
        self._pos = 0

    def update(self, x) -> np.ndarray:
        """Push one sample (scalar or shape (channels,)); return ``D^order x`` at it, shape (channels,)."""
        return np.array(self._push(_sample(x, self.channels).tolist()))

    def _push(self, x: list) -> list:
        """The operator itself: push one checked sample (``channels`` floats), return ``D^order x``
        at it as ``channels`` floats. :meth:`update` is this on arrays."""
        p = self._pos
        m = self.memory
        f = self._store         # scalar stores into the buffer: no array made from the list
        c = self.channels
        k = c * p
        j = k + c * m
        if c == 3:              # the position and attitude loops' 3 axes, written out
            x0, x1, x2 = x
            f[k] = f[j] = x0
            f[k + 1] = f[j + 1] = x1
            f[k + 2] = f[j + 2] = x2
        else:
            for v in x:
                f[k] = f[j] = v
                k += 1
                j += 1
        # eq. 14's sum: the method form of np.dot (the same product, without the dispatch)
        self._w_rev.dot(self._windows[p], out=self._out)
        self._pos = p + 1 if p + 1 < m else 0
        return self._out_floats()


class Identity:
    """Order 0 (eq. 13): the signal itself. Same interface as the other operators."""

    def __init__(self, step_s: float, channels: int = 1):
        self.order = 0.0
        self.step_s = _check_step(step_s)
        self.channels = _check_channels(channels)

    def reset(self) -> None:
        pass

    def prime(self, x0) -> None:
        _sample(x0, self.channels)

    def update(self, x) -> np.ndarray:
        return _sample(x, self.channels).copy()

    def _push(self, x: list) -> list:
        return x


def oustaloup_zpk(order: float, band_rad_s: tuple[float, float], n: int):
    """Continuous Oustaloup approximation of ``s^order`` for ``-1 < order < 1`` on ``[w_b, w_h]``.

    Returns ``(zeros_rad_s, poles_rad_s, gain)`` of ``G(s) = gain prod_k (s + z_k) / (s + p_k)``,
    ``k = -n..n`` (``2 n + 1`` sections): ``z_k = w_b (w_h/w_b)^((k + n + (1 - a)/2) / (2 n + 1))``,
    ``p_k = w_b (w_h/w_b)^((k + n + (1 + a)/2) / (2 n + 1))``, ``gain = w_h^a``.
    """
    a = _check_order(order)
    if not -1.0 < a < 1.0:
        raise ParameterError("order", "in (-1, 1) (the orders the Oustaloup filter approximates)", a)
    lo, hi = (float(v) for v in band_rad_s)
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo < hi):
        raise ParameterError("band_rad_s", "[lo, hi] with 0 < lo < hi", list(band_rad_s))
    if int(n) != n or n < 1:
        raise ParameterError("n", "an integer >= 1 (the Oustaloup order)", n)
    n = int(n)
    k = np.arange(-n, n + 1, dtype=float)
    ratio = hi / lo
    zeros = lo * ratio ** ((k + n + 0.5 * (1.0 - a)) / (2 * n + 1))
    poles = lo * ratio ** ((k + n + 0.5 * (1.0 + a)) / (2 * n + 1))
    return zeros, poles, hi ** a


def _series(sys1, sys2):
    """State-space of sys1 followed by sys2 (both discrete, single input single output)."""
    a1, b1, c1, d1 = sys1
    a2, b2, c2, d2 = sys2
    n1, n2 = a1.shape[0], a2.shape[0]
    a = np.zeros((n1 + n2, n1 + n2))
    a[:n1, :n1] = a1
    a[n1:, :n1] = np.outer(b2, c1)
    a[n1:, n1:] = a2
    b = np.concatenate([b1, b2 * d1])
    c = np.concatenate([d2 * c1, c2])
    return a, b, c, d2 * d1


class Oustaloup:
    """Oustaloup's band-limited ``s^order``, discretised, streamed as a cascade of first-order sections.

    Each section ``(s + z) / (s + p)`` is discretised on its own, with ``discretization``:

    - ``"tustin"``: bilinear transform prewarped at the band's geometric centre
      ``w0 = sqrt(lo hi)``: ``s = (w0 / tan(w0 h / 2)) (1 - z^-1) / (1 + z^-1)``, so the digital
      response equals the continuous one at ``w0`` and stays close to it below Nyquist (every
      stable corner maps inside the unit circle, so the band may reach past Nyquist); needs
      ``w0 < pi / step_s``. Prewarping each corner on its own was tried and rejected: it moves
      the corner ratios near Nyquist and with them the gain in the band (0.4 dB at 100 Hz).
    - ``"matched"``: matched-z (``z = exp(-w h)`` for each corner), each section's DC gain kept.

    Section ``k`` is ``y = b0 u + b1 u[-1] - a1 y[-1]`` (:attr:`sections` holds ``(b0, b1, a1)``).
    An order with ``|order| >= 1`` is split as ``trunc(order) + f``: the integer part is a backward
    difference ``(1 - z^-1) / h`` per unit of derivative or a trapezoidal integrator
    ``(h/2)(1 + z^-1)/(1 - z^-1)`` per unit of integral, and ``f`` in (-1, 1) goes to the filter.
    For speed the cascade is run as one state-space system built by series connection of the
    sections (a lower-triangular ``A``): one matrix product per update for all channels.
    :meth:`frequency_response` and :meth:`filter_batch` evaluate the same sections directly.
    """

    def __init__(self, order: float, step_s: float, band_rad_s: tuple[float, float] = (0.01, 100.0),
                 n: int = 5, channels: int = 1, discretization: str = "tustin"):
        self.order = _check_order(order)
        self.step_s = h = _check_step(step_s)
        self.channels = _check_channels(channels)
        if discretization not in DISCRETIZATIONS:
            raise ParameterError("discretization", f"one of {DISCRETIZATIONS}", discretization)
        self.discretization = discretization
        self.band_rad_s = (float(band_rad_s[0]), float(band_rad_s[1]))
        self.n = int(n)
        integer = math.trunc(self.order)
        frac = self.order - integer
        sections: list[tuple[float, float, float]] = []
        if frac != 0.0:
            zeros, poles, gain = oustaloup_zpk(frac, self.band_rad_s, self.n)
            w0 = math.sqrt(self.band_rad_s[0] * self.band_rad_s[1])
            if discretization == "tustin" and w0 >= math.pi / h:
                raise ParameterError(
                    "band_rad_s", f"a band whose centre sqrt(lo hi) (here {w0:.6g} rad/s) is below "
                    f"the Nyquist frequency pi/step_s = {math.pi / h:.6g} rad/s (Tustin)",
                    list(self.band_rad_s))
            self._k_tustin = w0 / math.tan(w0 * h / 2.0)
            for i, (z, p) in enumerate(zip(zeros, poles)):
                sections.append(self._section(float(z), float(p), gain if i == 0 else 1.0))
        else:
            oustaloup_zpk(0.5, self.band_rad_s, self.n)   # validate band and n all the same
        for _ in range(abs(integer)):
            if integer > 0:
                sections.append((1.0 / h, -1.0 / h, 0.0))        # backward difference
            else:
                sections.append((0.5 * h, 0.5 * h, -1.0))        # trapezoidal integrator
        self.sections = sections
        if not sections:                                        # order 0: identity
            sections_ss = (np.zeros((0, 0)), np.zeros(0), np.zeros(0), 1.0)
        else:
            sections_ss = None
            for b0, b1, a1 in sections:
                ss = (np.array([[-a1]]), np.array([b1 - a1 * b0]), np.array([1.0]), b0)
                sections_ss = ss if sections_ss is None else _series(sections_ss, ss)
        a, b, c, d = sections_ss
        self._a = np.ascontiguousarray(a)
        self._b = b.reshape(-1, 1)
        self._n_states = ns = a.shape[0]
        # one product per update: [y; x_next] = [[c, d], [a, b]] @ [x; u]
        m = np.zeros((ns + 1, ns + 1))
        m[0, :ns], m[0, ns] = c, d
        m[1:, :ns], m[1:, ns] = a, b
        self._m = m
        self._z = np.zeros((ns + 1, self.channels))      # [x; u], u in the last row
        self._out = np.zeros((ns + 1, self.channels))    # output buffer of _push
        self._z_flat = self._z.reshape(-1)                # a view (reset/prime write in place)
        # views made once (no view per step): the state rows, the next state, the output row
        self._z_state, self._out_next, self._out_y = self._z[:ns], self._out[1:], self._out[0]

    def _section(self, z: float, p: float, gain: float) -> tuple[float, float, float]:
        """(b0, b1, a1) of ``gain (s + z) / (s + p)`` discretised."""
        h = self.step_s
        if self.discretization == "tustin":
            k = self._k_tustin
            # s = k (1 - z^-1) / (1 + z^-1):
            # gain (k (1 - z^-1) + z (1 + z^-1)) / (k (1 - z^-1) + p (1 + z^-1))
            den = k + p
            return gain * (k + z) / den, gain * (z - k) / den, (p - k) / den
        # matched-z: gain' (1 - e^{-z h} z^-1) / (1 - e^{-p h} z^-1), DC gain = gain z / p
        ez, ep = math.exp(-z * h), math.exp(-p * h)
        g = gain * (z / p) * (1.0 - ep) / (1.0 - ez)
        return g, -g * ez, -ep

    def reset(self) -> None:
        """Zero the filter state (input zero before the next sample)."""
        self._z.fill(0.0)

    def prime(self, x0) -> None:
        """Set the steady state for a constant input ``x0`` (not defined with an integer integral part)."""
        x0 = _sample(x0, self.channels)
        n = self._a.shape[0]
        if n == 0:
            return
        m = np.eye(n) - self._a
        if abs(np.linalg.det(m)) < 1e-300 or np.linalg.cond(m) > 1e14:
            raise ValueError("an operator with an integer integral part has no steady state to prime")
        self._z[:n] = np.linalg.solve(m, self._b) * x0

    def update(self, x) -> np.ndarray:
        """Push one sample; return the filter output, shape (channels,)."""
        return np.array(self._push(_sample(x, self.channels).tolist()))

    def _push(self, x: list) -> list:
        """The filter itself: push one checked sample (``channels`` floats), return the output as
        ``channels`` floats. :meth:`update` is this on arrays."""
        z = self._z
        n = self._n_states
        f = self._z_flat        # scalar stores into a flat view: no array made from the list
        k = self.channels * n
        for v in x:
            f[k] = v
            k += 1
        np.matmul(self._m, z, out=self._out)
        np.copyto(self._z_state, self._out_next)
        return self._out_y.tolist()

    def frequency_response(self, w_rad_s) -> np.ndarray:
        """Complex response of the discrete cascade at ``z = exp(j w h)`` (array of frequencies)."""
        zi = np.exp(-1j * np.asarray(w_rad_s, dtype=float) * self.step_s)   # z^-1
        resp = np.ones_like(zi)
        for b0, b1, a1 in self.sections:
            resp = resp * (b0 + b1 * zi) / (1.0 + a1 * zi)
        return resp

    def filter_batch(self, samples) -> np.ndarray:
        """Reference: the sections applied one after another to a whole record (zero initial state).

        ``samples`` shape (N,) or (N, channels). Slow; for tests of the streaming form.
        """
        y = np.array(samples, dtype=float)
        for b0, b1, a1 in self.sections:
            out = np.empty_like(y)
            u_prev = np.zeros_like(y[0])
            y_prev = np.zeros_like(y[0])
            for i in range(y.shape[0]):
                out[i] = b0 * y[i] + b1 * u_prev - a1 * y_prev
                u_prev, y_prev = y[i], out[i]
            y = out
        return y


def make_operator(order: float, step_s: float, method: str = "gl", channels: int = 1, *,
                  memory: int = 200, band_rad_s: Sequence[float] = (0.01, 100.0), n: int = 5,
                  discretization: str = "tustin"):
    """Build ``D^order`` (negative order: fractional integral) for a fixed step.

    ``method = "gl"`` uses ``memory``; ``"oustaloup"`` uses ``band_rad_s``, ``n`` and
    ``discretization``. Order 0 gives :class:`Identity` whatever the method.
    """
    a = _check_order(order)
    if method not in OPERATOR_METHODS:
        raise ParameterError("operator", f"one of {OPERATOR_METHODS}", method)
    if a == 0.0:
        return Identity(step_s, channels)
    if method == "gl":
        return GrunwaldLetnikov(a, step_s, memory, channels)
    return Oustaloup(a, step_s, tuple(band_rad_s), n, channels, discretization)


class RebuiltIntegral:
    """Eq. 17: ``s^-lambda`` rebuilt as ``(1/s) s^(1-lambda)``, clamped to ``+-limit``.

    Each update runs the fractional derivative ``v = D^(1-lambda) e`` (its memory always advances)
    and then the integer integrator ``I += v dt`` (rectangle rule, current sample included: with
    ``dt = step_s`` and full GL memory this is exactly the GL fractional integral of order
    ``-lambda``). The integrator keeps the whole history, so a constant error keeps being integrated:
    with GL memory ``L = memory * step_s`` the fractional part of a constant ``e`` settles at about
    ``e L^(lambda-1) / Gamma(lambda)``, so beyond the memory the action grows like an ordinary
    integral with that gain (a bounded-memory GL of order ``-lambda`` would stall instead).

    Anti-windup: :meth:`propose` computes the candidate value without committing it and
    :meth:`accept` commits it on the channels where integration is allowed (conditional
    integration); :meth:`update` does both for all channels. ``limit`` (scalar or per channel,
    ``>= 0``, may be ``inf``) clamps the integral state.
    """

    def __init__(self, lam: float, step_s: float, operator: str = "gl", memory: int = 200,
                 band_rad_s: Sequence[float] = (0.01, 100.0), n: int = 5, limit=math.inf,
                 channels: int = 1, discretization: str = "tustin"):
        lam = _check_order(lam)
        if not 0.0 < lam < 2.0:
            raise ParameterError("lam", "the integral order, in (0, 2)", lam)
        self.lam = lam
        self.step_s = _check_step(step_s)
        self.channels = _check_channels(channels)
        lim = np.broadcast_to(np.asarray(limit, dtype=float), (self.channels,)).copy()
        if np.isnan(lim).any() or (lim < 0.0).any():
            raise ParameterError("integral_limit", ">= 0 (inf allowed)", limit)
        self.limit = lim
        self._limits_f = (lim.tolist(), (-lim).tolist())     # (hi, lo) as floats
        self.derivative = make_operator(1.0 - lam, self.step_s, operator, self.channels,
                                        memory=memory, band_rad_s=band_rad_s, n=n,
                                        discretization=discretization)
        self._state = [0.0] * self.channels        # the integral I, one float per channel
        self._candidate = list(self._state)

    def reset(self) -> None:
        self.derivative.reset()
        self._state = [0.0] * self.channels
        self._candidate = list(self._state)

    def propose(self, e, dt_s: float | None = None) -> np.ndarray:
        """Advance the fractional part with ``e`` and return the candidate (clamped) integral.

        ``dt_s`` (default ``step_s``) is the step of the integer integrator only; the fractional
        part always assumes ``step_s``.
        """
        return np.array(self._propose(_sample(e, self.channels).tolist(),
                                      self.step_s if dt_s is None else float(dt_s)))

    def _propose(self, e: list, dt: float) -> list:
        """The integral itself on floats: push the checked sample ``e`` (``channels`` floats)
        through ``D^(1-lambda)``, return the candidate ``clamp(I + v dt, -limit, limit)`` per
        channel (not committed: :meth:`_commit` does that)."""
        hi, lo = self._limits_f
        cand = []
        for o, v, h, m in zip(self._state, self.derivative._push(e), hi, lo):
            c = o + v * dt
            cand.append(m if c < m else (h if c > h else c))     # as np.clip(c, lo, hi)
        self._candidate = cand
        return cand

    def _commit(self, values: list) -> None:
        """Set the integral state (``channels`` floats)."""
        self._state = values

    @property
    def value(self) -> np.ndarray:
        """The integral state, shape (channels,)."""
        return np.array(self._state)

    @value.setter
    def value(self, v) -> None:
        self._state = np.broadcast_to(np.asarray(v, dtype=float), (self.channels,)).tolist()

    def accept(self, allow=None) -> np.ndarray:
        """Commit the candidate where ``allow`` (bool per channel; None = all); return the value."""
        if allow is None:
            self._state = self._candidate
        else:
            allow = np.broadcast_to(np.asarray(allow, dtype=bool), (self.channels,)).tolist()
            self._state = [c if a else o for a, c, o in zip(allow, self._candidate, self._state)]
        return self.value

    def update(self, e, dt_s: float | None = None) -> np.ndarray:
        """Integrate one sample on every channel; returns ``D^-lambda e`` (clamped), shape (channels,)."""
        self.propose(e, dt_s)
        return self.accept()
