"""Seeded disturbances: the paper's white noise on the control inputs (section 4.3: "white noise
into the system attitude control input and position control input from 15-20 s") and the random
square wave of section 2, plus constant wind, 1-cos gusts and Dryden-like turbulence.

Every component draws from its own ``numpy.random.Generator`` seeded with an integer it records
(``.seed``); ``reset()`` replays it from that seed. Each sample takes ``(t_s, dt_s)``; wind models
give a force (3,) N in NED (the model's ``F_wind``), control noise a value (3,) in the units of the
loop output it is added to.

- :class:`ControlNoise`: in ``[t_start_s, t_end_s)``, ``N(0, sigma^2)`` per axis, one draw per call
  (the caller calls once per control step, so the noise is held for that step); zero outside the
  window, and no random number is used there. Position and attitude streams are independent, so
  their rates do not change each other's values.
- :class:`SquareWaveWind`: a random square wave along ``direction``: the level alternates in sign,
  each half-period's amplitude is uniform in ``amplitude_n`` and its length uniform in
  ``period_s``; it depends on t only (not on dt or on how often it is sampled).
- :class:`ConstantWind`: ``force_n`` inside its window.
- :class:`Gusts`: "1-cos" gusts ``A/2 (1 - cos(2 pi (t - t0) / T))`` along a random horizontal
  direction, arrivals a Poisson process of mean interval ``mean_interval_s``, A and T uniform in
  their ranges; depends on t only.
- :class:`Turbulence`: Dryden-like first-order coloured noise per axis (Ornstein-Uhlenbeck, exact
  discretisation: ``F <- F e^(-dt/tau) + sigma sqrt(1 - e^(-2 dt/tau)) N(0, 1)``), stationary
  standard deviation ``sigma_n``, correlation time ``tau_s``; call it with increasing t.

Disturbance-file keys (``build(spec, seed)``): every section is optional (absent: off); inside a
present section every key is required unless a default is given; unknown keys raise ParameterError.

``notes``                 string (optional, ignored)
``control_noise``         the paper's window of white noise on the control inputs
    ``t_start_s``             number >= 0, s
    ``t_end_s``               number > t_start_s, s
    ``sigma_pos_m_s2``        number or list of 3 numbers, each >= 0: added to the position loop's
                              wanted acceleration, m/s^2 (NED)
    ``sigma_att_rad_s2``      number or list of 3 numbers, each >= 0: added to the attitude
                              controller's output (angular acceleration before the inertia
                              scaling), rad/s^2 (FRD)
``square_wind``           random square-wave wind force
    ``amplitude_n``           list of 2 numbers [lo, hi], 0 <= lo <= hi, N
    ``period_s``              list of 2 numbers [lo, hi], 0 < lo <= hi, s (half-period lengths)
    ``direction_ned``         list of 3 numbers (not all 0; normalised), or null for a random
                              horizontal direction drawn from the seed (default null)
    ``t_start_s``             number >= 0 (default 0), s
    ``t_end_s``               number > t_start_s, or null for no end (default null), s
``constant_wind``         steady wind force
    ``force_n``               list of 3 numbers, N, NED
    ``t_start_s``, ``t_end_s``   as for square_wind
``gusts``                 discrete 1-cos gusts
    ``amplitude_n``           list of 2 numbers [lo, hi], 0 <= lo <= hi, N (peak force)
    ``duration_s``            list of 2 numbers [lo, hi], 0 < lo <= hi, s
    ``mean_interval_s``       number > 0, s (mean time between gust starts)
    ``vertical_fraction``     number in [0, 1] (default 0): the vertical share of the direction
    ``t_start_s``, ``t_end_s``   as for square_wind
``turbulence``            Dryden-like coloured noise
    ``sigma_n``               number or list of 3 numbers, each >= 0, N (per NED axis)
    ``tau_s``                 number > 0, s (correlation time)
    ``t_start_s``, ``t_end_s``   as for square_wind
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from companion.core.errors import ParameterError

SECTIONS = ("control_noise", "square_wind", "constant_wind", "gusts", "turbulence")

_ZERO3 = (0.0, 0.0, 0.0)


def component_seed(seed: int, index: int) -> int:
    """The integer seed of the ``index``-th section of a disturbance built with ``seed``
    (numpy SeedSequence, so sections are independent streams)."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1, dtype=np.uint64)[0])


def _check_seed(seed: Any) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ParameterError("seed", "a non-negative integer", seed)
    return int(seed)


def _bisect_right(a: list[float], x: float) -> int:
    """The index where x would be inserted after equal items of the sorted list a."""
    lo, hi = 0, len(a)
    while lo < hi:
        mid = (lo + hi) // 2
        if x < a[mid]:
            hi = mid
        else:
            lo = mid + 1
    return lo


def _in_window(t: float, t0: float, t1: float | None) -> bool:
    return t >= t0 and (t1 is None or t < t1)


class ControlNoise:
    """White noise on the position and attitude control inputs in ``[t_start_s, t_end_s)``."""

    def __init__(self, seed: int, t_start_s: float, t_end_s: float, sigma_pos, sigma_att):
        self.seed = _check_seed(seed)
        if not 0.0 <= t_start_s:
            raise ParameterError("t_start_s", "a number >= 0", t_start_s)
        if not t_start_s < t_end_s:
            raise ParameterError("t_end_s", f"a number > t_start_s ({t_start_s})", t_end_s)
        self.t_start_s = float(t_start_s)
        self.t_end_s = float(t_end_s)
        self.sigma_pos = np.broadcast_to(np.asarray(sigma_pos, dtype=float), (3,)).copy()
        self.sigma_att = np.broadcast_to(np.asarray(sigma_att, dtype=float), (3,)).copy()
        for key, sigma, given in (("sigma_pos_m_s2", self.sigma_pos, sigma_pos),
                                  ("sigma_att_rad_s2", self.sigma_att, sigma_att)):
            if (sigma < 0).any():
                raise ParameterError(key, "each >= 0", given)
        self.reset()

    def reset(self) -> None:
        pos_ss, att_ss = np.random.SeedSequence(self.seed).spawn(2)
        self._rng_pos = np.random.default_rng(pos_ss)
        self._rng_att = np.random.default_rng(att_ss)

    def active(self, t_s: float) -> bool:
        return _in_window(t_s, self.t_start_s, self.t_end_s)

    def sample_position(self, t_s: float, dt_s: float) -> np.ndarray:
        """Noise (3,) for the position loop's output at this control step (m/s^2)."""
        if not self.active(t_s):
            return np.zeros(3)
        return self.sigma_pos * self._rng_pos.standard_normal(3)

    def sample_attitude(self, t_s: float, dt_s: float) -> np.ndarray:
        """Noise (3,) for the attitude loop's output at this control step (rad/s^2)."""
        if not self.active(t_s):
            return np.zeros(3)
        return self.sigma_att * self._rng_att.standard_normal(3)

    sample = sample_position


class SquareWaveWind:
    """Random square-wave wind force (N, NED) along ``direction`` (None: random horizontal)."""

    def __init__(self, seed: int, amplitude_n, period_s, direction=None, t_start_s: float = 0.0,
                 t_end_s: float | None = None):
        self.seed = _check_seed(seed)
        self.amplitude_n = _range("amplitude_n", amplitude_n, strictly_positive=False)
        self.period_s = _range("period_s", period_s, strictly_positive=True)
        self.t_start_s, self.t_end_s = _window(t_start_s, t_end_s)
        self._fixed_direction = None if direction is None else _unit("direction_ned", direction)
        self.reset()

    def reset(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        if self._fixed_direction is None:
            az = self._rng.uniform(0.0, 2.0 * math.pi)
            self.direction = (math.cos(az), math.sin(az), 0.0)
        else:
            self.direction = self._fixed_direction
        self._times = [self.t_start_s]   # start of each half-period
        self._levels: list[float] = []   # signed amplitude of each half-period
        self._extend()

    def _extend(self) -> None:
        lo, hi = self.period_s
        alo, ahi = self.amplitude_n
        sign = 1.0 if len(self._levels) % 2 == 0 else -1.0
        self._levels.append(sign * self._rng.uniform(alo, ahi))
        self._times.append(self._times[-1] + self._rng.uniform(lo, hi))

    def level_n(self, t_s: float) -> float:
        """The signed force magnitude along ``direction`` at t_s."""
        if not _in_window(t_s, self.t_start_s, self.t_end_s):
            return 0.0
        while self._times[-1] <= t_s:
            self._extend()
        return self._levels[_bisect_right(self._times, t_s) - 1]

    def sample(self, t_s: float, dt_s: float) -> np.ndarray:
        a = self.level_n(t_s)
        d = self.direction
        return np.array([a * d[0], a * d[1], a * d[2]])


class ConstantWind:
    """A steady force (N, NED) inside ``[t_start_s, t_end_s)``. ``seed`` is recorded only."""

    def __init__(self, force_n, t_start_s: float = 0.0, t_end_s: float | None = None, seed: int = 0):
        self.seed = _check_seed(seed)
        f = _array("force_n", force_n, "a list of 3 finite numbers")
        if f.shape != (3,) or not np.isfinite(f).all():
            raise ParameterError("force_n", "a list of 3 finite numbers", force_n)
        self.force_n = f
        self.t_start_s, self.t_end_s = _window(t_start_s, t_end_s)

    def reset(self) -> None:
        pass

    def sample(self, t_s: float, dt_s: float) -> np.ndarray:
        return self.force_n.copy() if _in_window(t_s, self.t_start_s, self.t_end_s) else np.zeros(3)


class Gusts:
    """Discrete 1-cos gusts at Poisson-distributed times (force, N, NED)."""

    def __init__(self, seed: int, amplitude_n, duration_s, mean_interval_s: float,
                 vertical_fraction: float = 0.0, t_start_s: float = 0.0,
                 t_end_s: float | None = None):
        self.seed = _check_seed(seed)
        self.amplitude_n = _range("amplitude_n", amplitude_n, strictly_positive=False)
        self.duration_s = _range("duration_s", duration_s, strictly_positive=True)
        if not (math.isfinite(mean_interval_s) and mean_interval_s > 0.0):
            raise ParameterError("mean_interval_s", "a number > 0", mean_interval_s)
        if not (0.0 <= vertical_fraction <= 1.0):
            raise ParameterError("vertical_fraction", "a number in [0, 1]", vertical_fraction)
        self.mean_interval_s = float(mean_interval_s)
        self.vertical_fraction = float(vertical_fraction)
        self.t_start_s, self.t_end_s = _window(t_start_s, t_end_s)
        self.reset()

    def reset(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._gusts: list[tuple[float, float, float, tuple[float, float, float]]] = []
        self._next_start = self.t_start_s + self._rng.exponential(self.mean_interval_s)
        self._longest = self.duration_s[1]

    def _extend_to(self, t_s: float) -> None:
        rng = self._rng
        while self._next_start <= t_s:
            amp = rng.uniform(*self.amplitude_n)
            dur = rng.uniform(*self.duration_s)
            az = rng.uniform(0.0, 2.0 * math.pi)
            vz = self.vertical_fraction * rng.uniform(-1.0, 1.0)
            h = math.sqrt(max(0.0, 1.0 - vz * vz))
            self._gusts.append((self._next_start, dur, amp, (h * math.cos(az), h * math.sin(az), vz)))
            self._next_start += rng.exponential(self.mean_interval_s)

    @property
    def gusts(self) -> list[tuple[float, float, float, tuple[float, float, float]]]:
        """(start_s, duration_s, peak_n, unit direction) of the gusts drawn so far."""
        return list(self._gusts)

    def sample(self, t_s: float, dt_s: float) -> np.ndarray:
        if not _in_window(t_s, self.t_start_s, self.t_end_s):
            return np.zeros(3)
        self._extend_to(t_s)
        f = [0.0, 0.0, 0.0]
        for t0, dur, amp, d in reversed(self._gusts):
            if t0 + dur + self._longest < t_s:
                break   # starts are increasing: nothing older can still be active
            if t0 <= t_s < t0 + dur:
                a = 0.5 * amp * (1.0 - math.cos(2.0 * math.pi * (t_s - t0) / dur))
                f[0] += a * d[0]
                f[1] += a * d[1]
                f[2] += a * d[2]
        return np.array(f)


class Turbulence:
    """Dryden-like first-order coloured noise (force, N, NED); sample with increasing t."""

    def __init__(self, seed: int, sigma_n, tau_s: float, t_start_s: float = 0.0,
                 t_end_s: float | None = None):
        self.seed = _check_seed(seed)
        self.sigma_n = np.broadcast_to(np.asarray(sigma_n, dtype=float), (3,)).copy()
        if (self.sigma_n < 0).any() or not np.isfinite(self.sigma_n).all():
            raise ParameterError("sigma_n", "each >= 0", sigma_n)
        if not (math.isfinite(tau_s) and tau_s > 0.0):
            raise ParameterError("tau_s", "a number > 0", tau_s)
        self.tau_s = float(tau_s)
        self.t_start_s, self.t_end_s = _window(t_start_s, t_end_s)
        self.reset()

    def reset(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._f = self.sigma_n * self._rng.standard_normal(3)   # start in the stationary law

    def sample(self, t_s: float, dt_s: float) -> np.ndarray:
        if not _in_window(t_s, self.t_start_s, self.t_end_s):
            return np.zeros(3)
        if dt_s > 0.0:
            e = math.exp(-dt_s / self.tau_s)
            self._f = self._f * e + self.sigma_n * math.sqrt(1.0 - e * e) * self._rng.standard_normal(3)
        return self._f.copy()


class Disturbance:
    """All the disturbances of one file: summed wind force and the control noise."""

    def __init__(self, seed: int, components: Mapping[str, Any], spec: Mapping[str, Any] | None = None):
        self.seed = _check_seed(seed)
        self.components = dict(components)
        self.spec = dict(spec or {})
        self.control_noise: ControlNoise | None = self.components.get("control_noise")
        self._winds = [c for k, c in self.components.items() if k != "control_noise"]

    def reset(self) -> None:
        for c in self.components.values():
            c.reset()

    def wind_force(self, t_s: float, dt_s: float) -> np.ndarray:
        """Sum of the wind forces (3,) N NED."""
        f = np.zeros(3)
        for c in self._winds:
            f += c.sample(t_s, dt_s)
        return f

    sample = wind_force

    def position_noise(self, t_s: float, dt_s: float) -> np.ndarray:
        cn = self.control_noise
        return np.zeros(3) if cn is None else cn.sample_position(t_s, dt_s)

    def attitude_noise(self, t_s: float, dt_s: float) -> np.ndarray:
        cn = self.control_noise
        return np.zeros(3) if cn is None else cn.sample_attitude(t_s, dt_s)

    def describe(self) -> dict[str, Any]:
        """Seed, per-section seeds and the spec: what a log records to replay the run."""
        return {"seed": self.seed,
                "component_seeds": {k: c.seed for k, c in self.components.items()},
                "spec": self.spec}


# -- build from a disturbance-file mapping ---------------------------------------------------------
_SECTION_KEYS = {
    "control_noise": ({"t_start_s", "t_end_s", "sigma_pos_m_s2", "sigma_att_rad_s2"}, set()),
    "square_wind": ({"amplitude_n", "period_s"}, {"direction_ned", "t_start_s", "t_end_s"}),
    "constant_wind": ({"force_n"}, {"t_start_s", "t_end_s"}),
    "gusts": ({"amplitude_n", "duration_s", "mean_interval_s"},
              {"vertical_fraction", "t_start_s", "t_end_s"}),
    "turbulence": ({"sigma_n", "tau_s"}, {"t_start_s", "t_end_s"}),
}


def build(spec: Mapping[str, Any] | None, seed: int) -> Disturbance:
    """A :class:`Disturbance` from a disturbance-file mapping (keys in the module docstring) and
    a seed; section ``i`` of :data:`SECTIONS` is seeded with ``component_seed(seed, i)``.

    Raises ``ParameterError`` naming the (dotted) key on a missing, unknown or bad key.
    """
    seed = _check_seed(seed)
    spec = dict(spec or {})
    for k in spec:
        if k not in SECTIONS and k != "notes":
            raise ParameterError(str(k), f"not a known key; allowed: notes, {', '.join(SECTIONS)}", spec[k])
    comps: dict[str, Any] = {}
    for index, name in enumerate(SECTIONS):
        if name not in spec or spec[name] is None:
            continue
        sec = spec[name]
        if not isinstance(sec, Mapping):
            raise ParameterError(name, "a mapping", sec)
        required, optional = _SECTION_KEYS[name]
        for k in sec:
            if k not in required | optional:
                raise ParameterError(f"{name}.{k}", "not a known key; allowed: "
                                     + ", ".join(sorted(required | optional)), sec[k])
        for k in sorted(required):
            if k not in sec:
                raise ParameterError(f"{name}.{k}", "required key is missing", None)
        s = component_seed(seed, index)
        try:
            comps[name] = _make(name, sec, s)
        except ParameterError as e:
            raise ParameterError(f"{name}.{e.key}", e.allowed, e.got) from None
    return Disturbance(seed, comps, spec)


def _make(name: str, sec: Mapping[str, Any], seed: int):
    win = dict(t_start_s=sec.get("t_start_s", 0.0), t_end_s=sec.get("t_end_s"))
    if name == "control_noise":
        return ControlNoise(seed, _float("t_start_s", sec["t_start_s"]), _float("t_end_s", sec["t_end_s"]),
                            _num_or3("sigma_pos_m_s2", sec["sigma_pos_m_s2"]),
                            _num_or3("sigma_att_rad_s2", sec["sigma_att_rad_s2"]))
    if name == "square_wind":
        return SquareWaveWind(seed, sec["amplitude_n"], sec["period_s"], sec.get("direction_ned"), **win)
    if name == "constant_wind":
        return ConstantWind(sec["force_n"], seed=seed, **win)
    if name == "gusts":
        return Gusts(seed, sec["amplitude_n"], sec["duration_s"],
                     _float("mean_interval_s", sec["mean_interval_s"]),
                     _float("vertical_fraction", sec.get("vertical_fraction", 0.0)), **win)
    return Turbulence(seed, _num_or3("sigma_n", sec["sigma_n"]), _float("tau_s", sec["tau_s"]), **win)


# -- argument checks -----------------------------------------------------------------------------
def _float(name: str, v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise ParameterError(name, "a number", v)
    return float(v)


def _array(name: str, v, allowed: str) -> np.ndarray:
    """``v`` as a float array, or ParameterError(name, allowed, v) when it is not numbers."""
    if isinstance(v, bool):
        raise ParameterError(name, allowed, v)
    try:
        return np.asarray(v, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise ParameterError(name, allowed, v) from None


def _range(name: str, v, strictly_positive: bool) -> tuple[float, float]:
    try:
        lo, hi = (float(x) for x in v)
    except (TypeError, ValueError):
        raise ParameterError(name, "a list of 2 numbers [lo, hi]", v) from None
    ok = math.isfinite(lo) and math.isfinite(hi) and lo <= hi and (lo > 0.0 if strictly_positive else lo >= 0.0)
    if not ok:
        rel = "0 < lo <= hi" if strictly_positive else "0 <= lo <= hi"
        raise ParameterError(name, f"a list of 2 numbers [lo, hi] with {rel}", v)
    return lo, hi


def _window(t_start_s, t_end_s) -> tuple[float, float | None]:
    if isinstance(t_start_s, bool) or not isinstance(t_start_s, (int, float)) \
            or not math.isfinite(t_start_s) or t_start_s < 0:
        raise ParameterError("t_start_s", "a number >= 0", t_start_s)
    if t_end_s is not None and (isinstance(t_end_s, bool) or not isinstance(t_end_s, (int, float))
                                or not t_end_s > t_start_s):
        raise ParameterError("t_end_s", f"a number > t_start_s ({t_start_s}) or null", t_end_s)
    return float(t_start_s), (None if t_end_s is None else float(t_end_s))


def _unit(name: str, v) -> tuple[float, float, float]:
    allowed = "a list of 3 numbers, not all 0"
    a = _array(name, v, allowed)
    n = float(np.linalg.norm(a)) if a.shape == (3,) else 0.0
    if a.shape != (3,) or not math.isfinite(n) or n == 0.0:
        raise ParameterError(name, allowed, v)
    return float(a[0] / n), float(a[1] / n), float(a[2] / n)


def _num_or3(name: str, v):
    allowed = "a number or a list of 3 numbers, each >= 0"
    a = _array(name, v, allowed)
    if a.shape not in ((), (3,)) or not np.isfinite(a).all() or (a < 0).any():
        raise ParameterError(name, allowed, v)
    return a
