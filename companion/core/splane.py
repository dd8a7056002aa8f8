"""S-plane control, the paper's eq. 11 (from the sigmoid surfaces of eqs. 9-10):

``u = K (2 / (1 + exp(-k1 e - k2 e_dot)) - 1)`` with ``du = 0`` (as in the paper), on ``channels``
axes at once. ``2 / (1 + exp(-x)) - 1 = tanh(x / 2)`` exactly; the tanh form is used because it is
odd to the last bit and cannot overflow. The output lies in ``(-K, K)``; ``K`` is the spec key
``ks``. There is no state: ``reset`` only clears the terms and the step statistics.
"""
from __future__ import annotations

import math

from companion.core.controller_base import ControllerBase, per_axis


def splane(coeffs, e: list, r: list) -> list:
    """Eq. 11 on lists of floats, per channel: ``ks * tanh(k1/2 e + k2/2 e_dot)``
    (``= ks (2 / (1 + exp(-k1 e - k2 e_dot)) - 1)``); ``coeffs = (k1/2, k2/2, ks)``, each a list of
    floats. The one implementation of the S-plane law (:class:`SPlane` and eq. 18 use it)."""
    a, b, g = coeffs
    return [gi * math.tanh(ai * ei + bi * ri) for ai, bi, gi, ei, ri in zip(a, b, g, e, r)]


def splane3(coeffs, e: list, r: list) -> list:
    """:func:`splane` for 3 channels written out (the same floats, without the loop's iterators)."""
    (a0, a1, a2), (b0, b1, b2), (g0, g1, g2) = coeffs
    e0, e1, e2 = e
    r0, r1, r2 = r
    tanh = math.tanh
    return [g0 * tanh(a0 * e0 + b0 * r0), g1 * tanh(a1 * e1 + b1 * r1), g2 * tanh(a2 * e2 + b2 * r2)]


class SPlane(ControllerBase):
    """Eq. 11 scaled by the output gain ``ks``; terms ``{"s"}``."""

    def __init__(self, k1, k2, ks, step_s: float, channels: int = 1, output_limit=math.inf):
        super().__init__(step_s, channels, output_limit)
        c = self.channels
        self.k1 = per_axis(k1, c, "k1", lo=0.0)
        self.k2 = per_axis(k2, c, "k2", lo=0.0)
        self.ks = per_axis(ks, c, "ks", lo=0.0)
        self._splane_f = ((0.5 * self.k1).tolist(), (0.5 * self.k2).tolist(), self.ks.tolist())

    def _law(self, e, r, dt):
        s = splane(self._splane_f, e, r)
        return {"s": s}, s

    def _law3(self, e, r, dt):
        s = splane3(self._splane_f, e, r)
        return {"s": s}, s
