"""PID, the paper's eq. 15: ``u = k_P e + k_I int e dt + k_D e_dot``, on ``channels`` axes at once.

- ``e`` is ``reference - measured``; ``e_dot`` is the error rate the caller gives (for a position
  loop, ``v_ref - v`` from the velocity estimate), so there is no differencing of a noisy error and
  no derivative kick.
- The integral is the integer case of :class:`~companion.core.fractional.RebuiltIntegral`
  (``lambda = 1``: rectangle rule, current sample included), over the actual ``dt_s`` capped at
  ``2 step_s`` (so a stalled loop cannot dump a long step into the integrator).
- Anti-windup: conditional integration (the integral is held on a channel whose output would be
  saturated by the increment) and a clamp ``|k_I int e| <= integral_limit`` on the term.
- Gains and limits are per axis: a scalar or a length-``channels`` sequence.
"""
from __future__ import annotations

import math

import numpy as np

from companion.core.controller_base import ControllerBase, per_axis, pid_form, pid_form3
from companion.core.fractional import RebuiltIntegral


def integral_state_limit(integral_limit: np.ndarray, ki: np.ndarray) -> np.ndarray:
    """The clamp on the integral state that keeps ``|ki * I| <= integral_limit`` (inf where ki = 0)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        lim = np.where(ki > 0.0, integral_limit / np.where(ki > 0.0, ki, 1.0), math.inf)
    return lim


class PID(ControllerBase):
    """Eq. 15 with anti-windup; terms ``{"p", "i", "d"}``."""

    def __init__(self, kp, ki, kd, step_s: float, channels: int = 1, integral_limit=math.inf,
                 output_limit=math.inf):
        super().__init__(step_s, channels, output_limit)
        c = self.channels
        self.kp = per_axis(kp, c, "kp", lo=0.0)
        self.ki = per_axis(ki, c, "ki", lo=0.0)
        self.kd = per_axis(kd, c, "kd", lo=0.0)
        self.integral_limit = per_axis(integral_limit, c, "integral_limit", lo=0.0, allow_inf=True)
        self._integral = RebuiltIntegral(1.0, self.step_s, operator="gl", memory=1,
                                         limit=integral_state_limit(self.integral_limit, self.ki),
                                         channels=c)
        self._gains_f = (self.kp.tolist(), self.ki.tolist(), self.kd.tolist())

    def reset(self) -> None:
        super().reset()
        self._integral.reset()

    def _law(self, e, r, dt, form=pid_form):
        p, i, d, u = form(self._integral, self._gains_f, e, r, None, min(dt, 2.0 * self.step_s),
                          self._bounds_f[1])
        return {"p": p, "i": i, "d": d}, u

    def _law3(self, e, r, dt):
        return self._law(e, r, dt, pid_form3)
