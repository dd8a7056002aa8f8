"""Fractional-order S-plane control, the paper's eq. 18 as the notes correct it: the sum of the
FOPID of eqs. 16-17 and the S-plane term of eq. 11 scaled by ``K_s``:

``u = k_P e + k_I D^-lambda e + k_D D^mu e + K_s (2 / (1 + exp(-k1 e - k2 e_dot)) - 1)``

(the printed eq. 18 multiplies ``e`` by the operators' impulse responses and reads ``k_I e`` and
``k_2 e`` in the sigmoid; see paper-notes.md). The FOPID part is exactly :class:`~.fopid.FOPID`
with the same gains and options; the S-plane part is :func:`~.splane.splane`. The
anti-windup of the integral sees the whole output, the S-plane term included.

Terms ``{"p", "i", "d", "s"}``.
"""
from __future__ import annotations

import math
from typing import Sequence

from companion.core.controller_base import per_axis, pid_form3
from companion.core.fopid import FOPID
from companion.core.splane import splane, splane3


class FOPIDSPlane(FOPID):
    """Eq. 18 (corrected): FOPID + ``ks`` * S-plane; terms ``{"p", "i", "d", "s"}``."""

    def __init__(self, kp, ki, kd, lam: float, mu: float, k1, k2, ks, step_s: float,
                 channels: int = 1, *, operator: str = "gl", memory: int = 200,
                 band_rad_s: Sequence[float] = (0.01, 100.0), n: int = 5,
                 discretization: str = "tustin", derivative: str = "rate", prime: bool = True,
                 integral_limit=math.inf, output_limit=math.inf):
        super().__init__(kp, ki, kd, lam, mu, step_s, channels, operator=operator, memory=memory,
                         band_rad_s=band_rad_s, n=n, discretization=discretization,
                         derivative=derivative, prime=prime, integral_limit=integral_limit,
                         output_limit=output_limit)
        c = self.channels
        self.k1 = per_axis(k1, c, "k1", lo=0.0)
        self.k2 = per_axis(k2, c, "k2", lo=0.0)
        self.ks = per_axis(ks, c, "ks", lo=0.0)
        self._splane_f = ((0.5 * self.k1).tolist(), (0.5 * self.k2).tolist(), self.ks.tolist())

    def _law(self, e, r, dt):
        s = splane(self._splane_f, e, r)
        terms, u = self._fopid_terms(e, r, dt, s)
        terms["s"] = s
        return terms, u

    def _law3(self, e, r, dt):
        s = splane3(self._splane_f, e, r)
        terms, u = self._fopid_terms(e, r, dt, s, pid_form3)
        terms["s"] = s
        return terms, u
