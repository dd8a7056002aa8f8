"""Online hover-thrust estimate: normalised thrust from the wanted collective acceleration.

Fig. 2's outer loop gives a collective thrust u1 (N) for the model's mass. PX4 takes a normalised
thrust in [0, 1]; the service maps ``thrust_norm = hover_thrust * |f| / g`` where ``|f|`` is the
wanted specific force (so the mass cancels), and corrects ``hover_thrust`` online from the vertical
response, the way PX4's ``mc_hover_thrust_estimator`` does (a one-state extended Kalman filter,
``ZeroOrderHoverThrustEkf``): the measured upward acceleration is modelled as

    a_up = g * T_up / h - g          (T_up: vertical part of the normalised thrust, h: hover thrust)

so ``H = d a_up / d h = -g T_up / h^2``. Innovations beyond a gate (in standard deviations) are not
fused. As in PX4, the measurement noise is learnt from the residual (after the update, its slow
mean removed), from every sample, the rejected ones too, and kept within 1-20 m/s^2 (std; PX4
starts at sqrt(5)): a noise learnt from fused samples alone shrinks until nothing passes the
gate, and an estimate thrown off by a start-up transient then stays wrong for the whole flight
(seen on the plant's EKF2 estimate: 0.49 -> 0.31 in the first 50 ms, never recovered). When the
rejected innovations keep one sign (their signed test ratio, low-passed over 1 s, beyond 0.2) the
state variance is bumped so that the estimate can move again (PX4's recovery logic). A wrong mass,
a wrong MPC_THR_HOVER or a sagging battery thus leave no steady altitude error. Pure: time comes
in as dt_s.
"""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass
class HoverThrustStatus:
    hover_thrust_norm: float
    std: float
    innovation: float
    test_ratio: float
    fused: bool


#: the measurement-noise learning: "residual" (PX4's, above: every sample, the recovery) or
#: "fused" (the first port's: the innovation of fused samples only, noise within 0.01-2 m/s^2,
#: starting at 0.5, no recovery). "fused" stays so that a flight recorded with it replays as flown
#: (its meta.json has no ``hover_noise`` key); nothing new flies it.
NOISE_LEARNING = ("residual", "fused")


class HoverThrustEstimator:
    def __init__(self, hover_thrust_norm: float, *, g: float = 9.80665, init_std: float = 0.1,
                 process_std_per_s: float = 0.0036, acc_noise_std: float | None = None,
                 gate: float = 3.0, bounds: tuple[float, float] = (0.1, 0.9),
                 noise: str = "residual"):
        if not (bounds[0] <= hover_thrust_norm <= bounds[1]):
            raise ValueError(f"hover thrust {hover_thrust_norm} outside {bounds}")
        if noise not in NOISE_LEARNING:
            raise ValueError(f"noise learning {noise!r}: one of {NOISE_LEARNING}")
        self.noise = noise
        self.g = float(g)
        self.bounds = (float(bounds[0]), float(bounds[1]))
        self.gate = float(gate)
        self._q = float(process_std_per_s) ** 2
        if acc_noise_std is None:
            acc_noise_std = math.sqrt(5.0) if noise == "residual" else 0.5
        self._r = float(acc_noise_std) ** 2
        if noise == "residual":
            self._r_min = 1.0 ** 2        # PX4: acc_var within [1, 400] (m/s^2)^2
            self._r_max = 20.0 ** 2
        else:
            self._r_min = 0.01 ** 2
            self._r_max = 2.0 ** 2
        self._residual_lpf = 0.0          # the residual's slow mean (PX4: 1 s)
        self._ratio_lpf = 0.0             # the signed test ratio, low-passed (PX4: 1 s)
        self.h = float(hover_thrust_norm)
        self.p = float(init_std) ** 2
        self.last = HoverThrustStatus(self.h, math.sqrt(self.p), 0.0, 0.0, False)

    def predicted_acc_up(self, thrust_up_norm: float) -> float:
        return self.g * thrust_up_norm / self.h - self.g

    def update(self, thrust_up_norm: float, acc_up: float, dt_s: float) -> HoverThrustStatus:
        """Fuse one pair (vertical normalised thrust, measured upward acceleration m/s^2)."""
        if not (math.isfinite(thrust_up_norm) and math.isfinite(acc_up) and math.isfinite(dt_s)
                and dt_s > 0.0):
            self.last = HoverThrustStatus(self.h, math.sqrt(self.p), float("nan"), float("inf"), False)
            return self.last
        self.p += self._q * dt_s
        h_jac = -self.g * thrust_up_norm / (self.h * self.h)
        innov = acc_up - self.predicted_acc_up(thrust_up_norm)
        s = h_jac * self.p * h_jac + self._r
        ratio = innov * innov / (self.gate * self.gate * s)
        fused = ratio <= 1.0 and thrust_up_norm > 0.0
        if self.noise == "fused":
            return self._update_fused(h_jac, s, innov, ratio, fused, dt_s)
        residual = innov
        if fused:
            k = self.p * h_jac / s
            self.h = min(max(self.h + k * innov, self.bounds[0]), self.bounds[1])
            self.p = min(max((1.0 - k * h_jac) * self.p, 1e-10), 1.0)
            residual = acc_up - self.predicted_acc_up(thrust_up_norm)
        elif abs(self._ratio_lpf) > 0.2:
            # rejected for a while, all one way: the hover thrust moved or the estimate diverged
            self.p = min(self.p + 1e3 * self._q * dt_s, 1.0)
        a_lpf = dt_s / (1.0 + dt_s)
        self._residual_lpf += a_lpf * (residual - self._residual_lpf)
        self._ratio_lpf += a_lpf * (math.copysign(min(ratio, 1.0), innov) - self._ratio_lpf)
        # measurement noise follows the residual without its mean (PX4: updateMeasurementNoise)
        alpha = dt_s / (2.0 + dt_s)
        unbiased = residual - self._residual_lpf
        target = unbiased * unbiased + h_jac * self.p * h_jac
        self._r = min(max((1.0 - alpha) * self._r + alpha * target, self._r_min), self._r_max)
        self.last = HoverThrustStatus(self.h, math.sqrt(self.p), innov, ratio, fused)
        return self.last

    def _update_fused(self, h_jac: float, s: float, innov: float, ratio: float, fused: bool,
                      dt_s: float) -> HoverThrustStatus:
        """The first port's update (``noise="fused"``), kept for the replay of flights flown with
        it: the noise follows the innovation of fused samples only."""
        if fused:
            k = self.p * h_jac / s
            self.h = min(max(self.h + k * innov, self.bounds[0]), self.bounds[1])
            self.p = max((1.0 - k * h_jac) * self.p, 1e-8)
        alpha = min(dt_s / 2.0, 1.0)
        target = innov * innov - h_jac * self.p * h_jac if fused else self._r
        self._r = min(max((1.0 - alpha) * self._r + alpha * max(target, 0.0), self._r_min), self._r_max)
        self.last = HoverThrustStatus(self.h, math.sqrt(self.p), innov, ratio, fused)
        return self.last

    def thrust_norm(self, specific_force_n_per_kg: float) -> float:
        """Normalised thrust for a wanted collective specific force |f| (m/s^2)."""
        return self.h * specific_force_n_per_kg / self.g


class FirstOrderLowPass:
    """y += a (x - y), a = dt / (tau + dt); scalar; the same filter is put on the thrust and on the
    acceleration fed to the estimator so that their delays match."""

    def __init__(self, tau_s: float):
        self.tau_s = float(tau_s)
        self.y: float | None = None

    def update(self, x: float, dt_s: float) -> float:
        if self.y is None or not math.isfinite(self.y):
            self.y = float(x)
        else:
            a = dt_s / (self.tau_s + dt_s)
            self.y += a * (float(x) - self.y)
        return self.y
