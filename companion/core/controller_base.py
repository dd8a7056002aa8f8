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
        #: the bounds as two lists of floats (for the float path :meth:`update3`)
        self._bounds_f = ((-lim).tolist(), lim.tolist())
        self._zero = np.zeros(self.channels)
        self._clear_statistics()
        self._terms: dict[str, np.ndarray] = {}
        self._output_unclipped = self._zero.copy()
        # the last float-path result, turned into arrays only when someone reads it
        self._pending: tuple | None = None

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

    def _materialise(self) -> None:
        """Turn the last :meth:`update3` result (plain floats) into the arrays the properties give."""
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

    def _law(self, e: np.ndarray, r: np.ndarray, dt: float) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """The control law: ``(terms, their sum)`` for checked inputs (subclasses)."""
        raise NotImplementedError

    def update(self, error, error_rate, dt_s: float) -> np.ndarray:
        """One control step; returns the output clipped to :attr:`output_limits`, shape (channels,)."""
        e, r, dt = self._check(error, error_rate, dt_s)
        terms, u = self._law(e, r, dt)
        if not all(map(math.isfinite, u.tolist())):
            self.reset()
            raise NonFiniteError.overflow(
                f"{type(self).__name__}: the output overflowed to {u.tolist()} for finite inputs "
                f"(error {e.tolist()}, error_rate {r.tolist()}); the controller has been reset")
        self._pending = None
        self._terms = terms
        self._output_unclipped = u
        if self._limited:
            lo, hi = self.output_bounds
            return np.minimum(np.maximum(u, lo), hi)
        return u.copy()

    def _law3(self, e0: float, e1: float, e2: float, r0: float, r1: float, r2: float, dt: float
              ) -> tuple[dict[str, tuple], float, float, float]:
        """:meth:`_law` on plain floats for 3 channels: ``(terms as 3-tuples, u0, u1, u2)``.

        This generic form runs :meth:`_law` on arrays; the controllers override it with float
        arithmetic doing the same operations in the same order (equal to rounding).
        """
        terms, u = self._law(np.array([e0, e1, e2]), np.array([r0, r1, r2]), dt)
        u0, u1, u2 = u.tolist()
        return {k: tuple(v.tolist()) for k, v in terms.items()}, u0, u1, u2

    def update3(self, e0: float, e1: float, e2: float, r0: float, r1: float, r2: float,
                dt_s: float) -> tuple[float, float, float]:
        """:meth:`update` for a 3-channel controller on plain floats (the loops' fast path).

        Same semantics as ``update([e0, e1, e2], [r0, r1, r2], dt_s)``: non-finite inputs and a bad
        ``dt_s`` are refused with ``ValueError``, the step statistics are recorded, the
        anti-windup and the output limits act alike, and :attr:`terms`, :attr:`output_unclipped`
        and :attr:`saturated` describe this update afterwards. Returns the clipped output.
        """
        if self.channels != 3:
            raise ValueError(f"update3 needs a 3-channel controller, this one has {self.channels}")
        if not math.isfinite(e0 + e1 + e2 + r0 + r1 + r2):   # one test when all is well
            for name, vals in (("error", (e0, e1, e2)), ("error_rate", (r0, r1, r2))):
                if not all(map(math.isfinite, vals)):
                    raise NonFiniteError(name, [float(v) for v in vals])
        dt = self._count_step(dt_s)
        terms, u0, u1, u2 = self._law3(e0, e1, e2, r0, r1, r2, dt)
        if not math.isfinite(u0 + u1 + u2) and not all(map(math.isfinite, (u0, u1, u2))):
            self.reset()
            raise NonFiniteError.overflow(
                f"{type(self).__name__}: the output overflowed to {[u0, u1, u2]} for finite inputs "
                f"(error {[e0, e1, e2]}, error_rate {[r0, r1, r2]}); the controller has been reset")
        self._pending = (terms, (u0, u1, u2))
        if self._limited:
            (l0, l1, l2), (h0, h1, h2) = self._bounds_f      # min(max(u, lo), hi), lo < hi
            return (l0 if u0 < l0 else (h0 if u0 > h0 else u0),
                    l1 if u1 < l1 else (h1 if u1 > h1 else u1),
                    l2 if u2 < l2 else (h2 if u2 > h2 else u2))
        return u0, u1, u2


def conditional_integration(integrator, ki: np.ndarray, known: np.ndarray, e: np.ndarray,
                            dt_int: float, hi: np.ndarray, limited: bool):
    """Anti-windup by conditional integration; returns ``(i, u)``: the integral term ``ki * I`` and
    the unclipped output ``known + i``.

    ``known`` is the sum of the other terms, ``hi`` the symmetric output limit per channel and
    ``limited`` whether any channel has a finite one. The integrator's candidate value is
    committed on a channel unless the output with it would be saturated and the increment pushes
    further into that saturation (then the integral is held on that channel).
    """
    old = integrator.value
    cand = integrator._propose(e, dt_int)
    i = ki * cand
    u = known + i
    if limited:
        over = np.abs(u) > hi                        # saturated channels (the limits are symmetric)
        if np.count_nonzero(over):
            hold = over & (u * (cand - old) > 0.0)   # ki >= 0: the increment has the sign of cand - old
            if np.count_nonzero(hold):
                i = ki * integrator.accept(~hold)
                return i, known + i
    integrator.accept()
    return i, u


def conditional_integration3(integrator, ki, known, e0: float, e1: float, e2: float,
                             dt_int: float, hi, limited: bool):
    """:func:`conditional_integration` on plain floats for 3 channels (same operations, same order).

    ``ki``, ``known`` and ``hi`` are 3-sequences of floats; returns ``(i, u)`` as two 3-tuples.
    """
    k0, k1, k2 = ki
    n0, n1, n2 = known
    o0, o1, o2 = integrator._state3()
    c0, c1, c2 = integrator._propose3(o0, o1, o2, e0, e1, e2, dt_int)
    i0, i1, i2 = k0 * c0, k1 * c1, k2 * c2
    u0, u1, u2 = n0 + i0, n1 + i1, n2 + i2
    if limited:
        h0, h1, h2 = hi
        hold0 = abs(u0) > h0 and u0 * (c0 - o0) > 0.0
        hold1 = abs(u1) > h1 and u1 * (c1 - o1) > 0.0
        hold2 = abs(u2) > h2 and u2 * (c2 - o2) > 0.0
        if hold0 or hold1 or hold2:
            v0, v1, v2 = (o0 if hold0 else c0), (o1 if hold1 else c1), (o2 if hold2 else c2)
            integrator._commit3(v0, v1, v2)
            i0, i1, i2 = k0 * v0, k1 * v1, k2 * v2
            return (i0, i1, i2), (n0 + i0, n1 + i1, n2 + i2)
    integrator._commit3(c0, c1, c2)
    return (i0, i1, i2), (u0, u1, u2)
