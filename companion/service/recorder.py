"""The flight's records: the CSV columns, each defined once with how its value is got, and the
writers that a full disk turns off instead of stopping the flight (no equation of the paper).

:func:`columns` is the one list of the flight log's columns: each :class:`Column` has its names
and the function that gets its values from one step's :class:`Row`, so the header and the row
cannot drift apart. :class:`Recorder` writes events and rows; the first failure of either (ENOSPC,
any error) turns that one off with a warning, and the flight goes on. With a log that has a row
writer thread (:class:`companion.service.flightlog.RowWriter`), the control step only hands over
its :class:`Row` with the telemetry it used frozen (:class:`FrozenSnapshot`): the row's values
are made, formatted and written on that thread, off the loop.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from companion.core.link_delay import estimate_behind_s
from companion.service.step import StepInfo

AX = ("x", "y", "z")
#: the first names of the columns the link's measured round trip brought (ea_*: the aligned error)
LINK_COLUMNS = ("ea_x_m", "link_rtt_s", "lag_delay_s")
QX = ("w", "x", "y", "z")
NAN3 = (math.nan,) * 3


@dataclass(slots=True)
class Row:
    """Everything one row of flight.csv is made of (slots: one is made each step)."""

    grid_t_s: float          # control-grid time since the loop started
    phase: int               # companion.service.machine.Phase
    tracking: bool
    snap: Any                # companion.service.telemetry.Snapshot
    setp: Any                # the setpoint sent (Setpoint or PositionTarget)
    info: StepInfo
    hover_norm: float
    now_s: float
    late_s: float
    compute_s: float
    latency_s: float
    rtt_s: float = math.nan  # the link's measured round trip (TIMESYNC), nan: none


class FrozenSnapshot:
    """The telemetry fields a row reads, as they were at the step (the live
    :class:`~companion.service.telemetry.Snapshot` moves on; its arrays are replaced by each
    message, never changed in place, so holding them is enough)."""

    __slots__ = ("p", "v", "q", "omega", "acc_up", "position_rx_s", "attitude_rx_s")

    def __init__(self, s):
        self.p, self.v, self.q, self.omega = s.p, s.v, s.q, s.omega
        self.acc_up, self.position_rx_s, self.attitude_rx_s = s.acc_up, s.position_rx_s, s.attitude_rx_s


@dataclass(frozen=True)
class Column:
    names: tuple[str, ...]
    get: Callable[[Row], Any]            # -> len(names) values


def _per_axis(fmt: str, get) -> Column:
    return Column(tuple(fmt.format(a) for a in AX), get)


def _floats(x):
    """A 3- or 4-vector as plain floats (an array's ``tolist``: faster to extend a row with, and
    the same numbers in the CSV)."""
    return x.tolist() if type(x) is np.ndarray else x


def _age(now_s: float, rx_s: float | None) -> float:
    return now_s - rx_s if rx_s is not None else math.nan


def _ref(name: str):
    def get(r: Row):
        ref = r.info.reference
        return _floats(getattr(ref, name)) if ref is not None else NAN3
    return get


def _cmd(r: Row, name: str, default):
    cmd = r.info.command
    return getattr(cmd, name) if cmd is not None else default


def _error(r: Row):
    ref = r.info.reference
    if ref is None:
        return NAN3
    p, s = ref.p, r.snap.p
    return (p[0] - s[0], p[1] - s[1], p[2] - s[2])


def _aligned(uplink_share: float):
    """The tracking error at the estimate's own time: the reference there
    (:func:`companion.core.link_delay.estimate_behind_s`: its arrival, less the downlink's share,
    ``1 - uplink_share``, of the measured round trip) minus the estimate. The reference
    is the step's, taken back ``b`` by its derivatives (``p - v b + a b^2 / 2 - j b^3 / 6``; ``b``
    is at most the stale-telemetry limit plus a round trip, tenths of a second)."""
    def get(r: Row):
        ref = r.info.reference
        rx = r.snap.position_rx_s
        if ref is None or rx is None:
            return NAN3
        b = estimate_behind_s(r.now_s - rx, r.rtt_s, uplink_share)
        p, v, a, s = ref.p, ref.v, ref.a, r.snap.p
        j = ref.j if ref.j is not None else (0.0, 0.0, 0.0)
        b2, b3 = 0.5 * b * b, b * b * b / 6.0
        return tuple(float(p[i] - b * v[i] + b2 * a[i] - b3 * j[i] - s[i]) for i in range(3))
    return get


def _term(name: str):
    def get(r: Row):
        cmd = r.info.command
        val = cmd.terms_f.get(name) if cmd is not None else None
        return val if val is not None else NAN3
    return get


def columns(term_names: tuple[str, ...], lag: bool = False, force_observer: bool = False,
            schedule: bool = False, uplink_share: float = 0.5) -> "ColumnList":
    """The flight log's columns. ``t_s``: trajectory time while tracking (nan otherwise, so that
    ``companion report`` and the metrics see the tracking part only); ``t_phase_s``: time in the
    phase's own reference (negative during the transition); ``t_loop_s``: control-grid time since
    the loop started; ``q_d_*``: the attitude the setpoint steers to after the tilt gate. With
    ``lag`` (the lag compensation on), its prediction horizon, lag time constant and lead.
    ``force_observer``: the flight has one (``outer_loop.force_observer.enabled``): its estimate
    ``force_obs_*_m_s2`` (the unmodelled specific force; ``-`` it is fed forward) and its
    ``force_obs_state`` (0 reset / not fusing, 1 fusing, 2 frozen: a limit acted). ``schedule``
    (``outer_loop.delay_schedule.enabled``): the identified round trip ``sched_delay_s`` and the
    time scales ``sched_k`` (horizontal) and ``sched_k_z``. A flight without these options has
    the columns it always had. ``e_*_m``: the reference at the step minus the newest estimate
    (held: the estimate is its age and the downlink older); ``ea_*_m``: the reference at the
    estimate's own time minus it (aligned: its arrival less the downlink's share, ``1 -
    uplink_share``, of ``link_rtt_s``, the link's round trip measured with TIMESYNC, nan until
    measured); with ``lag``, ``lag_delay_s``: the round trip its prediction used."""
    cols = [
        Column(("t_s",), lambda r: (r.info.t if r.tracking else math.nan,)),
        Column(("t_phase_s",), lambda r: (r.info.t,)),
        Column(("t_loop_s",), lambda r: (r.grid_t_s,)),
        Column(("phase",), lambda r: (r.phase,)),
        _per_axis("p_ref_{}_m", _ref("p")),
        _per_axis("v_ref_{}_m_s", _ref("v")),
        _per_axis("a_ref_{}_m_s2", _ref("a")),
        Column(("yaw_ref_rad",), lambda r: (r.info.reference.yaw if r.info.reference else math.nan,)),
        _per_axis("p_{}_m", lambda r: _floats(r.snap.p)),
        _per_axis("v_{}_m_s", lambda r: _floats(r.snap.v)),
        Column(tuple(f"q_{c}" for c in QX), lambda r: _floats(r.snap.q)),
        _per_axis("omega_{}_rad_s", lambda r: _floats(r.snap.omega)),
        Column(tuple(f"q_d_{c}" for c in QX), lambda r: _floats(r.info.q_target)),
        Column(("thrust_norm",), lambda r: (r.setp.thrust_norm,)),
        Column(("thrust_n",), lambda r: (_cmd(r, "thrust_n", math.nan),)),
        _per_axis("rate_cmd_{}_rad_s", lambda r: r.setp.body_rates if r.setp.body_rates is not None else NAN3),
        _per_axis("e_{}_m", _error),
        _per_axis("ea_{}_m", _aligned(uplink_share)),
        _per_axis("accel_cmd_{}_m_s2", lambda r: _cmd(r, "accel_f", NAN3)),
    ]
    cols += [_per_axis(f"term_{n}_{{}}_m_s2", _term(n)) for n in term_names]
    cols += [
        Column(("hover_thrust_norm",), lambda r: (r.hover_norm,)),
        Column(("acc_up_m_s2",), lambda r: (r.snap.acc_up,)),
        Column(("position_age_s",), lambda r: (_age(r.now_s, r.snap.position_rx_s),)),
        Column(("attitude_age_s",), lambda r: (_age(r.now_s, r.snap.attitude_rx_s),)),
        Column(("link_rtt_s",), lambda r: (r.rtt_s,)),
        Column(("late_s",), lambda r: (r.late_s,)),
        Column(("compute_s",), lambda r: (r.compute_s,)),
        Column(("send_latency_s",), lambda r: (r.latency_s,)),
        Column(("tilt_limited",), lambda r: (int(r.setp.tilt_limited),)),
        Column(("thrust_limited",), lambda r: (int(r.setp.thrust_limited),)),
        Column(("saturated",), lambda r: (int(bool(_cmd(r, "saturated", False))),)),
    ]
    if lag:
        cols.append(Column(("lag_delay_s",), lambda r: (r.info.lag_delay_s,)))
        cols.append(Column(("lag_horizon_s", "lag_tau_s", "lag_lead_x_m_s2", "lag_lead_y_m_s2",
                            "lag_lead_z_m_s2"), lambda r: r.info.lag))
    if force_observer:
        cols += [_per_axis("force_obs_{}_m_s2", lambda r: r.info.force_f),
                 Column(("force_obs_state",), lambda r: (r.info.observer_state,))]
    if schedule:
        cols.append(Column(("sched_delay_s", "sched_k", "sched_k_z"), lambda r: r.info.schedule))
    return ColumnList(cols)


class ColumnList(list):
    """The columns, with how many values a row of them has (counted once)."""

    def __init__(self, cols):
        super().__init__(cols)
        self.n_values = sum(len(c.names) for c in cols)


def header(cols: list[Column]) -> list[str]:
    return [n for c in cols for n in c.names]


def row_values(cols: list[Column], r: Row) -> list:
    out: list = []
    for c in cols:
        out.extend(c.get(r))
    n = cols.n_values if type(cols) is ColumnList else sum(len(c.names) for c in cols)
    if len(out) != n:                       # which column is wrong: the slow way
        for c in cols:
            vals = c.get(r)
            if len(vals) != len(c.names):
                raise ValueError(f"column {c.names[0]}: {len(vals)} values for {len(c.names)} names")
    return out


class Recorder:
    """Events and rows of one flight into a :class:`companion.service.flightlog.FlightLog`-shaped
    log (``None``: nothing is written). A writer that fails once is turned off, never raised."""

    def __init__(self, log, term_names: tuple[str, ...], say: Callable[[str], None],
                 lag: bool = False, force_observer: bool = False, schedule: bool = False,
                 uplink_share: float = 0.5):
        self.log = log
        self.say = say
        self.columns = columns(term_names, lag, force_observer, schedule, uplink_share)
        self.events_on = log is not None
        self.rows_on = log is not None
        # a real flight log's row writer thread (the fakes and replay's log take rows at once)
        self.writer = getattr(log, "rows", None) if log is not None else None
        if self.writer is not None and not hasattr(self.writer, "put"):
            self.writer = None
        if self.writer is not None:
            self.writer.on_error = self._rows_failed
        self._values = lambda r: row_values(self.columns, r)

    def event(self, kind: str, **fields) -> None:
        if not self.events_on:
            return
        try:
            self.log.events.write(kind, **fields)
        except Exception as exc:
            self.events_on = False
            self.say(f"warning: the event log failed ({exc!r}); events are no longer written, "
                     "the flight goes on")

    def row(self, r: Row) -> None:
        if not self.rows_on:
            return
        if self.writer is not None:       # off the loop: the writer thread makes and writes it
            r.snap = FrozenSnapshot(r.snap)
            self.writer.put(r, self._values)
            return
        try:
            self.log.csv.write_row(row_values(self.columns, r))
        except Exception as exc:          # e.g. ENOSPC: logging never stops the loop
            self._rows_failed(exc)

    def _rows_failed(self, exc: BaseException) -> None:
        self.rows_on = False
        self.event("warning", what="flight.csv failed; no more rows are written", error=repr(exc))
        self.say(f"warning: flight.csv failed ({exc!r}); no more rows, the flight goes on")
