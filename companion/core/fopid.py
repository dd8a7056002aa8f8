"""Fractional-order PID (PI^lambda D^mu), the paper's eq. 16 with the integral rebuilt as eq. 17:

``G_c(s) = k_P + k_I s^(1-lambda) / s + k_D s^mu``, i.e.
``u = k_P e + k_I int D^(1-lambda) e dt + k_D D^mu e``, on ``channels`` axes at once.

- Integral (eq. 17): :class:`~companion.core.fractional.RebuiltIntegral`, a fractional derivative
  of order ``1 - lambda`` (GL or Oustaloup) followed by an integer integrator over the actual
  ``dt_s`` capped at ``2 step_s``; clamped so that ``|i| <= integral_limit`` and held by conditional
  integration when the output saturates (anti-windup). Keeping an integer integrator is what lets a
  constant error be integrated for ever although the fractional operator is approximated.
- Derivative, ``derivative`` option:

  - ``"rate"``: ``D^mu e = D^(mu-1) (e_dot)`` from the error rate the caller gives (for
    ``mu = 1`` this is ``e_dot`` itself, the PID's term);
  - ``"error"``: ``D^mu e`` from the error samples.

  With ``prime`` (default), a derivative operator of positive order has its history filled with
  the first sample after a reset, as if the signal had been constant before: no derivative kick
  from the jump at the lower terminal. A non-positive order (``derivative: rate`` with ``mu <= 1``)
  is never primed: that would invent past area.
- The operators run on the fixed grid ``step_s`` (see :mod:`companion.core.fractional`); updates
  off that grid are counted in ``off_grid_steps``.

Terms ``{"p", "i", "d"}``. Gains and limits are per axis (scalar or length-``channels``).
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from companion.core.controller_base import ControllerBase, per_axis, pid_form, pid_form3
from companion.core.errors import ParameterError
from companion.core.fractional import RebuiltIntegral, make_operator
from companion.core.pid import integral_state_limit

DERIVATIVE_MODES = ("error", "rate")


class FOPID(ControllerBase):
    """Eqs. 16-17 with anti-windup; terms ``{"p", "i", "d"}``."""

    def __init__(self, kp, ki, kd, lam: float, mu: float, step_s: float, channels: int = 1, *,
                 operator: str = "gl", memory: int = 200,
                 band_rad_s: Sequence[float] = (0.01, 100.0), n: int = 5,
                 discretization: str = "tustin", derivative: str = "rate", prime: bool = True,
                 integral_limit=math.inf, output_limit=math.inf):
        super().__init__(step_s, channels, output_limit)
        c = self.channels
        self.kp = per_axis(kp, c, "kp", lo=0.0)
        self.ki = per_axis(ki, c, "ki", lo=0.0)
        self.kd = per_axis(kd, c, "kd", lo=0.0)
        lam, mu = float(lam), float(mu)
        if not (math.isfinite(lam) and 0.0 < lam < 2.0):
            raise ParameterError("lam", "the integral order, in (0, 2)", lam)
        if not (math.isfinite(mu) and 0.0 < mu < 2.0):
            raise ParameterError("mu", "the derivative order, in (0, 2)", mu)
        if derivative not in DERIVATIVE_MODES:
            raise ParameterError("derivative", f"one of {DERIVATIVE_MODES}", derivative)
        self.lam, self.mu = lam, mu
        self.derivative = derivative
        self.prime = bool(prime)
        self.integral_limit = per_axis(integral_limit, c, "integral_limit", lo=0.0, allow_inf=True)
        params = dict(memory=memory, band_rad_s=tuple(band_rad_s), n=n, discretization=discretization)
        self._integral = RebuiltIntegral(lam, self.step_s, operator=operator,
                                         limit=integral_state_limit(self.integral_limit, self.ki),
                                         channels=c, **params)
        d_order = mu if derivative == "error" else mu - 1.0
        self._d_op = make_operator(d_order, self.step_s, operator, c, **params)
        self._prime_d = self.prime and d_order > 0.0
        self._fresh = True
        self._gains_f = (self.kp.tolist(), self.ki.tolist(), self.kd.tolist())

    def reset(self) -> None:
        super().reset()
        self._integral.reset()
        self._d_op.reset()
        self._fresh = True

    def _fopid_terms(self, e, r, dt, extra, form=pid_form):
        """Eqs. 16-17 on lists of floats: ``(terms, u)``; ``extra`` (a list, or None) is added to
        the output before the anti-windup sees it (the S-plane term of eq. 18). ``form``:
        :func:`~.controller_base.pid_form`, or its 3-channel twin ``pid_form3`` (update3's)."""
        x = e if self.derivative == "error" else r
        if self._fresh:
            if self._prime_d:
                self._d_op.prime(np.array(x))
            self._fresh = False
        cap = 2.0 * self.step_s                  # the integrator's step is capped at 2 step_s
        p, i, d, u = form(self._integral, self._gains_f, e, self._d_op._push(x), extra,
                          cap if cap < dt else dt, self._bounds_f[1])
        return {"p": p, "i": i, "d": d}, u

    def _law(self, e, r, dt):
        return self._fopid_terms(e, r, dt, None)

    def _law3(self, e, r, dt):
        return self._fopid_terms(e, r, dt, None, pid_form3)
