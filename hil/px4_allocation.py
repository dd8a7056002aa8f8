"""PX4's multirotor control allocation, for the plant's PX4 personality: normalised torque and
thrust -> motor commands -> physical torque, from the vehicle's rotor geometry (scenario
``px4.allocation: geometry``).

Not an equation of the paper. What it follows (PX4 control_allocator, facts from its sources):

- Effectiveness: each rotor's thrust (body -z) at its position gives roll and pitch torque, its
  reaction torque yaw; the matrix is the vehicle's eq. 8 (``companion.core.mixer``) in per-rotor
  motor-command units (command 1 = the rotor's full thrust, thrust linear in the command, as PX4
  assumes with THR_MDL_FAC = 0 on SIH's linear motors, or after its thrust linearisation).
- Mix: the pseudo-inverse, normalised as ``ControlAllocationPseudoInverse`` does it: roll and
  pitch columns by the same scale, ``sqrt(|col|^2 / (nonzero / 2))`` (the larger of the two), the
  yaw column by its largest entry, the thrust column by its mean absolute entry; entries under
  1e-3 set to zero. On a symmetric quad x a unit roll torque thus moves each motor by 0.707, a unit
  yaw torque by 1, a unit thrust by 1.
- Saturation (``ControlAllocationSequentialDesaturation``, MC_AIRMODE 0): roll, pitch and thrust
  mixed; thrust only reduced to unsaturate; then roll, then pitch reduced; then yaw added and
  reduced (with 15 % headroom above the maximum), thrust reduced once more; each desaturation
  moves along its axis by the gain that balances the worst over- and under-shoot, then by half
  the remaining one; motors whose entry is under 0.2 are not used to desaturate.
- Output: motor commands clipped to [idle, 1]; the plant turns a command into the rotor speed
  whose thrust is that fraction of the rotor's maximum (``VehicleParams.rotor_speed_of_effect``).
"""
from __future__ import annotations

import numpy as np

from companion.core.mixer import allocation_matrix


def normalised_mix(vehicle) -> np.ndarray:
    """4 x 4 mix: motor commands = mix @ [roll, pitch, yaw, thrust] (normalised, thrust >= 0)."""
    m = allocation_matrix(vehicle) * vehicle.rotor_effect(vehicle.rotor_max_rad_s)
    # effectiveness rows in PX4's axis order: roll, pitch, yaw torque, thrust (upward, per command)
    eff = np.vstack([m[1], m[2], m[3], m[0]])
    mix = np.linalg.pinv(eff)
    n_roll = int(np.sum(np.abs(mix[:, 0]) > 1e-3))
    n_pitch = int(np.sum(np.abs(mix[:, 1]) > 1e-3))
    s_roll = np.sqrt(np.sum(mix[:, 0] ** 2) / (n_roll / 2.0)) if n_roll else 1.0
    s_pitch = np.sqrt(np.sum(mix[:, 1] ** 2) / (n_pitch / 2.0)) if n_pitch else 1.0
    s_rp = max(s_roll, s_pitch)
    mix[:, 0] /= s_rp
    mix[:, 1] /= s_rp
    s_yaw = float(mix[:, 2].max())
    if s_yaw > 1.19e-7:
        mix[:, 2] /= s_yaw
    nz = np.abs(mix[:, 3]) > 1.19e-7
    mix[:, 3] /= float(np.abs(mix[nz, 3]).sum() / nz.sum())
    mix[np.abs(mix) < 1e-3] = 0.0
    return mix


class ControlAllocation:
    """Normalised (roll, pitch, yaw torque, thrust) -> motor commands in [u_min, 1]."""

    def __init__(self, vehicle):
        self.mix = normalised_mix(vehicle)
        self._cols = tuple(tuple(float(v) for v in self.mix[:, j]) for j in range(4))
        self._neg_t = tuple(-v for v in self._cols[3])
        self.u_min = vehicle.rotor_effect(vehicle.rotor_min_rad_s) / vehicle.rotor_effect(vehicle.rotor_max_rad_s)
        self.u_max = 1.0

    def _gain(self, vec, u, hi) -> float:
        lo = self.u_min
        k_min = k_max = 0.0
        for i in range(4):
            d = vec[i]
            if -0.2 < d < 0.2:
                continue
            if u[i] < lo:
                k = (lo - u[i]) / d
                k_min = min(k_min, k)
                k_max = max(k_max, k)
            if u[i] > hi:
                k = (hi - u[i]) / d
                k_min = min(k_min, k)
                k_max = max(k_max, k)
        return k_min + k_max

    def _desaturate(self, u, vec, increase_only: bool = False, hi: float | None = None) -> None:
        hi = self.u_max if hi is None else hi
        g = self._gain(vec, u, hi)
        if increase_only and g < 0.0:
            return
        for i in range(4):
            u[i] += g * vec[i]
        g = 0.5 * self._gain(vec, u, hi)
        for i in range(4):
            u[i] += g * vec[i]

    def allocate(self, roll: float, pitch: float, yaw: float, thrust: float) -> list:
        """Motor commands (4) for normalised torques and collective thrust (PX4 airmode off)."""
        cr, cp, cy, ct = self._cols
        lo, hi = self.u_min, self.u_max
        u = [cr[0] * roll + cp[0] * pitch + ct[0] * thrust, cr[1] * roll + cp[1] * pitch + ct[1] * thrust,
             cr[2] * roll + cp[2] * pitch + ct[2] * thrust, cr[3] * roll + cp[3] * pitch + ct[3] * thrust]
        # (a desaturation with nothing out of range has gain 0: skipped, the same result)
        if min(u) < lo or max(u) > hi:
            # thrust only reduced (PX4's vector is -thrust_z: a negative gain would add thrust)
            neg_t = self._neg_t
            self._desaturate(u, neg_t, increase_only=True)
            self._desaturate(u, cr)
            self._desaturate(u, cp)
        u = [u[0] + cy[0] * yaw, u[1] + cy[1] * yaw, u[2] + cy[2] * yaw, u[3] + cy[3] * yaw]
        hi_yaw = hi + 0.15 * (hi - lo)
        if min(u) < lo or max(u) > hi_yaw:
            self._desaturate(u, cy, hi=hi_yaw)
        if min(u) < lo or max(u) > hi:
            self._desaturate(u, self._neg_t, increase_only=True)
        return [lo if v < lo else (hi if v > hi else v) for v in u]
