"""What the four controllers (eqs. 11, 15, 16-17, 18) share: the ``Controller`` protocol, input
checks, per-axis parameters, output limits and the fixed-grid step statistics.

No algorithm lives here; each control law is in its own module (:mod:`.pid`, :mod:`.fopid`,
:mod:`.splane`, :mod:`.fopid_splane`).
"""
from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

import numpy as np

from companion.core.errors import NonFiniteError, ParameterError

#: an update whose ``dt_s`` differs from ``step_s`` by more than this fraction is "off grid"
OFF_GRID_TOLERANCE = 0.10


@runtime_checkable
class Controller(Protocol):
    """The shape every controller has (docs/design.md, "Controllers").

    The controllers here also have ``channels``, ``output_bounds`` (per-channel arrays),
    ``max_step_deviation``, ``updates``, ``saturated`` and ``output_unclipped``.
    """

    step_s: float
    output_limits: tuple  # (lo, hi) floats; arrays of shape (channels,) only for per-axis limits
    off_grid_steps: int

    def reset(self) -> None: ...

    def update(self, error, error_rate, dt_s: float) -> np.ndarray: ...

    @property
    def terms(self) -> dict[str, np.ndarray]: ...


def per_axis(value, channels: int, name: str, *, lo: float = -math.inf, hi: float = math.inf,
             lo_open: bool = False, allow_inf: bool = False) -> np.ndarray:
    """A scalar or a length-``channels`` sequence as a float array of shape (channels,), range-checked.

    Raises :class:`ParameterError` with ``name`` as its key and the allowed range.
    """
    shape = f"a number or a list of {channels} numbers"
    if isinstance(value, bool):
        raise ParameterError(name, shape, value)
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(name, shape, value) from None
    if a.ndim == 0:
        a = np.full(channels, float(a))
    elif a.shape != (channels,):
        raise ParameterError(name, shape, value)
    if np.isnan(a).any() or (not allow_inf and not np.isfinite(a).all()):
        raise ParameterError(name, f"finite{' (or inf)' if allow_inf else ''}", value)
    below = (a <= lo) if lo_open else (a < lo)
    if below.any() or (a > hi).any():
        raise ParameterError(name, f"in {'(' if lo_open else '['}{lo}, {hi}]", value)
    return a


def _vector(x, channels: int, name: str) -> np.ndarray:
    """``x`` as a float array of shape (channels,); ValueError naming ``name`` if not finite."""
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number or {channels} numbers, got {x!r}") from None
    if a.shape != (channels,):
        if a.ndim != 0:
            raise ValueError(f"{name} must be a scalar or have shape ({channels},), got shape {a.shape}")
        a = np.full(channels, float(a))
    if not all(map(math.isfinite, a.tolist())):   # 5x faster than isfinite().all() for 3 channels
        raise NonFiniteError(name, a.tolist())
    return a


class ControllerBase:
    """Shared bookkeeping; subclasses implement ``_law`` and may extend ``reset``.

    ``update`` checks the inputs (``ValueError`` on a non-finite error / error rate, or a ``dt_s``
    that is not a finite number > 0), records the step statistics, asks the law for its terms and
    the saturation-aware output, and clips to :attr:`output_limits`. The operators inside run on
    the fixed grid ``step_s`` whatever ``dt_s`` says; ``off_grid_steps`` counts updates with
    ``|dt_s - step_s| > 10 % step_s`` and ``max_step_deviation`` keeps the largest
    ``|dt_s - step_s| / step_s`` since the last reset.
    """

    def __init__(self, step_s: float, channels: int, output_limit=math.inf):
        h = float(step_s)
        if not math.isfinite(h) or h <= 0.0:
            raise ParameterError("step_s", "a finite number > 0", step_s)
        if isinstance(channels, bool) or int(channels) != channels or channels < 1:
            raise ParameterError("channels", "an integer >= 1", channels)
        self.step_s = h
        self.channels = int(channels)
        lim = per_axis(output_limit, self.channels, "output_limit", lo=0.0, lo_open=True, allow_inf=True)
        #: (lo, hi) per channel, always arrays of shape (channels,)
        self.output_bounds = (-lim, lim)
        #: the contract's (lo, hi): two floats when every channel has the same limit (the usual
        #: case); the arrays of ``output_bounds`` only when the limit was given per axis
        if np.all(lim == lim[0]):
            self.output_limits = (-float(lim[0]), float(lim[0]))
        else:
            self.output_limits = (-lim, lim)
        self._limited = bool(np.isfinite(lim).any())
        #: the bounds as two lists of floats (what the law and the clip use)
        self._bounds_f = ((-lim).tolist(), lim.tolist())
        self._zero = np.zeros(self.channels)
        self._clear_statistics()
        self._terms: dict[str, np.ndarray] = {}
        self._output_unclipped = self._zero.copy()
        # the last update's (terms, unclipped output) as floats, turned into arrays only when
        # someone reads them
        self._pending: tuple | None = None
        #: :attr:`terms` as plain floats (a list of ``channels`` floats per term), no arrays built
        #: (a plain attribute: the loops read it each step). Read only; each update makes a new
        #: dict, so a caller may keep this one.
        self.terms_f: dict[str, list] = {}

    def _clear_statistics(self) -> None:
        self.off_grid_steps = 0
        self.max_step_deviation = 0.0
        self.updates = 0

    def reset(self) -> None:
        """Back to the state just after construction (memories, terms and step statistics)."""
        self._clear_statistics()
        self._terms = {}
        self._output_unclipped = self._zero.copy()
        self._pending = None
        self.terms_f = {}

    def _materialise(self) -> None:
        """Turn the last update's result (plain floats) into the arrays the properties give."""
        terms, u = self._pending
        self._pending = None
        self._terms = {k: np.array(v) for k, v in terms.items()}
        self._output_unclipped = np.array(u)

    @property
    def terms(self) -> dict[str, np.ndarray]:
        """The individual terms of the last update (before clipping; they sum to the unclipped output)."""
        if self._pending is not None:
            self._materialise()
        return dict(self._terms)

    @property
    def output_unclipped(self) -> np.ndarray:
        """The sum of the last terms, before the output limits."""
        if self._pending is not None:
            self._materialise()
        return self._output_unclipped.copy()

    @property
    def saturated(self) -> np.ndarray:
        """Per channel: was the last output clipped by the limits?"""
        if self._pending is not None:
            self._materialise()
        lo, hi = self.output_bounds
        u = self._output_unclipped
        return (u > hi) | (u < lo)

    def _check(self, error, error_rate, dt_s):
        e = _vector(error, self.channels, "error")
        r = _vector(error_rate, self.channels, "error_rate")
        return e, r, self._count_step(dt_s)

    def _count_step(self, dt_s) -> float:
        """Check ``dt_s`` and record the step statistics; returns ``dt_s`` as a float."""
        if dt_s == self.step_s and type(dt_s) is float:   # on the grid: no deviation to record
            self.updates += 1
            return dt_s
        if isinstance(dt_s, bool):
            raise ValueError(f"dt_s must be a finite number > 0, got {dt_s!r}")
        dt = float(dt_s)
        if not math.isfinite(dt) or dt <= 0.0:
            raise ValueError(f"dt_s must be a finite number > 0, got {dt_s!r}")
        dev = abs(dt - self.step_s) / self.step_s
        if dev > OFF_GRID_TOLERANCE:
            self.off_grid_steps += 1
        if dev > self.max_step_deviation:
            self.max_step_deviation = dev
        self.updates += 1
        return dt

    def _law(self, e: list, r: list, dt: float) -> tuple[dict[str, list], list]:
        """The control law: ``(terms, their sum)`` for checked inputs, each a list of ``channels``
        floats (subclasses). The one implementation: :meth:`update` (arrays) and :meth:`update3`
        (floats) are its edges."""
        raise NotImplementedError

    def _law3(self, e: list, r: list, dt: float) -> tuple[dict[str, list], list]:
        """:meth:`_law` as :meth:`update3` runs it (3 channels): a law may have a twin written out
        for 3 channels (:func:`pid_form3`), the same floats; by default :meth:`_law` itself."""
        return self._law(e, r, dt)

    def _finish(self, terms: dict[str, list], u: list) -> list:
        """Keep the law's result for the properties; return ``u`` clipped to the output limits."""
        self._pending = (terms, u)
        self.terms_f = terms
        if not self._limited:
            return u
        out = []
        for x, lo, hi in zip(u, *self._bounds_f):
            out.append(lo if x < lo else (hi if x > hi else x))    # min(max(u, lo), hi), lo < hi
        return out

    def update(self, error, error_rate, dt_s: float) -> np.ndarray:
        """One control step; returns the output clipped to :attr:`output_limits`, shape (channels,)."""
        e, r, dt = self._check(error, error_rate, dt_s)
        terms, u_f = self._law(e.tolist(), r.tolist(), dt)
        u = np.array(u_f)
        if not all(map(math.isfinite, u.tolist())):
            self.reset()
            raise NonFiniteError.overflow(
                f"{type(self).__name__}: the output overflowed to {u.tolist()} for finite inputs "
                f"(error {e.tolist()}, error_rate {r.tolist()}); the controller has been reset")
        return np.array(self._finish(terms, u_f))

    def update3(self, e0: float, e1: float, e2: float, r0: float, r1: float, r2: float,
                dt_s: float) -> tuple[float, float, float]:
        """:meth:`update` for a 3-channel controller on plain floats (the loops' path: no arrays).

        Same law and semantics as ``update([e0, e1, e2], [r0, r1, r2], dt_s)``: non-finite inputs
        and a bad ``dt_s`` are refused with ``ValueError``, the step statistics are recorded, the
        anti-windup and the output limits act alike, and :attr:`terms`, :attr:`output_unclipped`
        and :attr:`saturated` describe this update afterwards. Returns the clipped output.
        """
        if self.channels != 3:
            raise ValueError(f"update3 needs a 3-channel controller, this one has {self.channels}")
        if not math.isfinite(e0 + e1 + e2 + r0 + r1 + r2):   # one test when all is well
            for name, vals in (("error", (e0, e1, e2)), ("error_rate", (r0, r1, r2))):
                if not all(map(math.isfinite, vals)):
                    raise NonFiniteError(name, [float(v) for v in vals])
        if dt_s == self.step_s and type(dt_s) is float:   # _count_step's on-grid case
            self.updates += 1
            dt = dt_s
        else:
            dt = self._count_step(dt_s)
        terms, u = self._law3([e0, e1, e2], [r0, r1, r2], dt)
        u0, u1, u2 = u
        if not math.isfinite(u0 + u1 + u2) and not all(map(math.isfinite, (u0, u1, u2))):
            self.reset()
            raise NonFiniteError.overflow(
                f"{type(self).__name__}: the output overflowed to {[u0, u1, u2]} for finite inputs "
                f"(error {[e0, e1, e2]}, error_rate {[r0, r1, r2]}); the controller has been reset")
        # _finish on 3 floats
        self._pending = (terms, u)
        self.terms_f = terms
        if not self._limited:
            return u0, u1, u2
        (l0, l1, l2), (h0, h1, h2) = self._bounds_f
        return (l0 if u0 < l0 else (h0 if u0 > h0 else u0), l1 if u1 < l1 else (h1 if u1 > h1 else u1),
                l2 if u2 < l2 else (h2 if u2 > h2 else u2))


def pid_form(integrator, gains: tuple, e: list, y: list, extra, dt_int: float, hi: list):
    """The PID form of eqs. 15-18 on lists of floats, per channel: ``u = kp e + kd y + extra + i``
    with the integral term ``i = ki I`` under anti-windup; returns ``(p, i, d, u)``, each a list
    of ``channels`` floats (``u`` unclipped).

    ``gains = (kp, ki, kd)`` (lists of floats); ``y`` is what the derivative gain multiplies (the
    error rate for eq. 15, ``D^mu`` for eq. 16); ``extra`` a list of floats added to the output
    before the anti-windup sees it (the S-plane term of eq. 18), or None for none. ``integrator`` is a :class:`~companion.core.fractional.RebuiltIntegral`: its
    fractional part advances with ``e`` (``v = D^(1-lambda) e``), ``I + v dt_int`` is clamped to
    its limit, and the candidate is committed on a channel unless the output with it would be
    saturated (``|u| > hi``, the limits are symmetric) and the increment pushes further into that
    saturation: conditional integration (then the integral is held on that channel).
    """
    kp, ki, kd = gains
    lim_hi, lim_lo = integrator._limits_f
    if extra is None:
        extra = (None,) * len(e)
    p_out, i_out, d_out, u_out, kept = [], [], [], [], []
    for kp_c, ki_c, kd_c, e_c, y_c, x_c, o, v, h, c_hi, c_lo in zip(
            kp, ki, kd, e, y, extra, integrator._state, integrator.derivative._push(e), hi,
            lim_hi, lim_lo):
        p = kp_c * e_c
        d = kd_c * y_c
        n = p + d if x_c is None else p + d + x_c
        c = o + v * dt_int
        c = c_lo if c < c_lo else (c_hi if c > c_hi else c)      # the clamp of RebuiltIntegral
        i = ki_c * c
        u = n + i
        if abs(u) > h and u * (c - o) > 0.0:     # ki >= 0: the increment has the sign of c - o
            c = o
            i = ki_c * o
            u = n + i
        p_out.append(p)
        i_out.append(i)
        d_out.append(d)
        u_out.append(u)
        kept.append(c)
    integrator._commit(kept)
    return p_out, i_out, d_out, u_out


def pid_form3(integrator, gains: tuple, e: list, y, extra, dt_int: float, hi) -> tuple:
    """:func:`pid_form` for 3 channels, written out on floats (:meth:`ControllerBase.update3`'s
    path): per channel the same operations in the same order, without the loop's iterators and
    list appends; ``extra`` is 3 floats or None (none). Returns ``(p, i, d, u)``, each a list of 3
    floats, and commits the integral as :func:`pid_form` does."""
    (kp0, kp1, kp2), (ki0, ki1, ki2), (kd0, kd1, kd2) = gains
    (c_hi0, c_hi1, c_hi2), (c_lo0, c_lo1, c_lo2) = integrator._limits_f
    o0, o1, o2 = integrator._state
    v0, v1, v2 = integrator.derivative._push(e)
    e0, e1, e2 = e
    y0, y1, y2 = y
    h0, h1, h2 = hi
    p0, p1, p2 = kp0 * e0, kp1 * e1, kp2 * e2
    d0, d1, d2 = kd0 * y0, kd1 * y1, kd2 * y2
    if extra is None:
        n0, n1, n2 = p0 + d0, p1 + d1, p2 + d2
    else:
        x0, x1, x2 = extra
        n0, n1, n2 = p0 + d0 + x0, p1 + d1 + x1, p2 + d2 + x2
    # the candidate integral, clamped (RebuiltIntegral's clamp), and the output with it
    c0, c1, c2 = o0 + v0 * dt_int, o1 + v1 * dt_int, o2 + v2 * dt_int
    c0 = c_lo0 if c0 < c_lo0 else (c_hi0 if c0 > c_hi0 else c0)
    c1 = c_lo1 if c1 < c_lo1 else (c_hi1 if c1 > c_hi1 else c1)
    c2 = c_lo2 if c2 < c_lo2 else (c_hi2 if c2 > c_hi2 else c2)
    i0, i1, i2 = ki0 * c0, ki1 * c1, ki2 * c2
    u0, u1, u2 = n0 + i0, n1 + i1, n2 + i2
    # conditional integration: held where the increment pushes further into saturation
    if abs(u0) > h0 and u0 * (c0 - o0) > 0.0:
        c0, i0 = o0, ki0 * o0
        u0 = n0 + i0
    if abs(u1) > h1 and u1 * (c1 - o1) > 0.0:
        c1, i1 = o1, ki1 * o1
        u1 = n1 + i1
    if abs(u2) > h2 and u2 * (c2 - o2) > 0.0:
        c2, i2 = o2, ki2 * o2
        u2 = n2 + i2
    integrator._state = [c0, c1, c2]                 # RebuiltIntegral._commit's, without the call
    return [p0, p1, p2], [i0, i1, i2], [d0, d1, d2], [u0, u1, u2]
