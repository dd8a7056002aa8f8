"""CSV logs and the figures of the paper's section 4 (Figs. 4-16), for simulations and flights.

Everything here takes plain columns (a mapping ``name -> 1-D array``), so a simulation's
``SimResult`` and a flight log written by the service draw the same way.

Column names carry their unit (``p_x_m``); vectors are NED (x north, y east, z down), quaternions
``[w, x, y, z]`` body FRD -> NED. The figures need only these columns:

======================  ====================================================================
``t_s``                 time since the start of the run (s)
``p_ref_x_m`` .. ``_z`` reference position, NED (m)
``p_x_m`` .. ``p_z_m``  measured / simulated position, NED (m)
======================  ====================================================================

Any other column is carried through the CSV untouched. A log directory holds ``log.csv`` (a
simulation) or ``flight.csv`` (a flight), optionally with ``run.json`` / ``meta.json`` beside it. :class:`CsvLog` flushes each row, so a log
written during a flight is complete up to the last control step even if the process dies.

Figures (one PNG each; several runs are overlaid, the reference drawn once from the first run):

- ``fig04_path_3d.png``: the 3-D path, reference vs actual (Fig. 4). Drawn in the paper's z-up
  frame, i.e. NED (x, -y, -z): x north, -y west, -z up, a right-handed set like the paper's.
- ``fig05_track_x.png`` .. ``fig07_track_z.png``: tracking per axis (Figs. 5-7), NED.
- ``fig08_initial_x.png`` .. ``fig10_initial_z.png``: the first ``initial_s`` seconds (Figs. 8-10).
- ``fig11_disturbance_x.png`` .. ``fig13_disturbance_z.png``: the disturbance window (Figs. 11-13);
  drawn only when the run covers part of the window.
- ``fig14_error_x.png`` .. ``fig16_error_z.png``: the tracking error ``p_ref - p`` (Figs. 14-16).

matplotlib runs with the Agg backend (no display needed: a Raspberry Pi over SSH, CI).
"""
from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

AXES = ("x", "y", "z")
TIME = "t_s"
P_REF = tuple(f"p_ref_{a}_m" for a in AXES)
P = tuple(f"p_{a}_m" for a in AXES)
FIGURE_COLUMNS = (TIME, *P_REF, *P)
LOG_NAME = "log.csv"                       # a simulation's log (companion sim / compare)
LOG_NAMES = (LOG_NAME, "flight.csv")       # the flight service writes flight.csv


def find_log(directory) -> Path | None:
    """The log CSV in ``directory`` (``log.csv`` or a flight's ``flight.csv``), or None."""
    for name in LOG_NAMES:
        p = Path(directory) / name
        if p.is_file():
            return p
    return None


def vector_columns(name: str, unit: str, labels: Sequence[str] = AXES) -> list[str]:
    """Column names for a vector: ``vector_columns("v", "m_s")`` -> ``["v_x_m_s", "v_y_m_s", ...]``.

    ``unit=""`` gives unitless names (``q_w``, ``q_x`` ...).
    """
    tail = f"_{unit}" if unit else ""
    return [f"{name}_{lab}{tail}" for lab in labels]


def _format(value) -> str:
    v = float(value)
    if math.isnan(v):
        return "nan"
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return repr(v)


class CsvLog:
    """A CSV file written row by row; every row is flushed (a flight log survives a crash).

    ``CsvLog(path, columns)`` writes the header at once; ``write_row`` takes a sequence in column
    order or a mapping name -> value (a missing name is written as ``nan``).
    """

    def __init__(self, path, columns: Sequence[str]):
        self.path = Path(path)
        self.columns = list(columns)
        if len(set(self.columns)) != len(self.columns):
            raise ValueError("CSV column names must be unique")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "w", newline="", encoding="utf-8")
        self._writer = csv.writer(self._file)
        self._writer.writerow(self.columns)
        self._file.flush()
        self.rows = 0

    def write_row(self, values) -> None:
        if isinstance(values, Mapping):
            unknown = set(values) - set(self.columns)
            if unknown:
                raise KeyError(f"not columns of {self.path.name}: {sorted(unknown)}")
            row = [_format(values.get(c, math.nan)) for c in self.columns]
        else:
            row = [_format(v) for v in values]
            if len(row) != len(self.columns):
                raise ValueError(f"a row has {len(self.columns)} values, got {len(row)}")
        self._writer.writerow(row)
        self._file.flush()
        self.rows += 1

    def write_rows(self, rows, flush: bool = True) -> None:
        """Several rows (sequences in column order), then one flush (``flush=False``: left in the
        file's buffer for :meth:`flush`): the same text as :meth:`write_row` for each (``csv``
        writes a float as its ``repr``, as ``_format`` does)."""
        n = len(self.columns)
        out = []
        for values in rows:
            row = [float(v) for v in values]
            if len(row) != n:
                raise ValueError(f"a row has {n} values, got {len(row)}")
            out.append(row)
        self._writer.writerows(out)
        if flush:
            self._file.flush()
        self.rows += len(out)

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()

    def __enter__(self) -> "CsvLog":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def write_csv(path, columns: Mapping[str, np.ndarray]) -> Path:
    """Write equal-length 1-D columns to ``path`` (one row per sample)."""
    names = list(columns)
    arrays = [np.asarray(columns[n], dtype=float).reshape(-1) for n in names]
    lengths = {len(a) for a in arrays}
    if len(lengths) > 1:
        raise ValueError(f"columns differ in length: {sorted(lengths)}")
    with CsvLog(path, names) as log:
        for row in zip(*arrays):
            log._writer.writerow([_format(v) for v in row])
            log.rows += 1
    return Path(path)


def read_csv(path) -> dict[str, np.ndarray]:
    """Read a CSV written by :class:`CsvLog` / :func:`write_csv` into float columns."""
    path = Path(path)
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.reader(f)
        try:
            header = next(reader)
        except StopIteration:
            raise ValueError(f"{path}: empty file, no header") from None
        rows = [r for r in reader if r]
    data = np.full((len(rows), len(header)), np.nan)
    for i, r in enumerate(rows):
        if len(r) != len(header):
            if i == len(rows) - 1:      # a flight log cut mid-row: drop the partial row
                data = data[:i]
                break
            raise ValueError(f"{path}: row {i + 2} has {len(r)} values, header has {len(header)}")
        try:
            data[i] = [float(x) for x in r]
        except ValueError:
            raise ValueError(f"{path}: row {i + 2} holds a value that is not a number") from None
    return {name: data[:, j].copy() for j, name in enumerate(header)}


# ------------------------------------------------------------------------------------------------
# Figures
# ------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Run:
    """One run to draw: time (n,), reference and actual positions (n, 3), NED."""

    label: str
    t: np.ndarray
    p_ref: np.ndarray
    p: np.ndarray

    @property
    def error(self) -> np.ndarray:
        return self.p_ref - self.p


def run_from_columns(label: str, columns: Mapping[str, np.ndarray]) -> Run:
    """Build a :class:`Run` from log columns (see the module docstring for the names)."""
    missing = [c for c in FIGURE_COLUMNS if c not in columns]
    if missing:
        raise KeyError(f"the figures need the columns {', '.join(missing)}")
    t = np.asarray(columns[TIME], dtype=float)
    p_ref = np.column_stack([np.asarray(columns[c], dtype=float) for c in P_REF])
    p = np.column_stack([np.asarray(columns[c], dtype=float) for c in P])
    return Run(label, t, p_ref, p)


def _pyplot():
    import matplotlib
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    return plt


_STYLES = ("-", "--", "-.", ":")


def _axis_figure(plt, runs: Sequence[Run], axis: int, values: str, window, title: str, ylabel: str):
    fig, ax = plt.subplots(figsize=(7.0, 4.0), dpi=110)
    if values == "track":
        ref = runs[0]
        m = _mask(ref.t, window)
        ax.plot(ref.t[m], ref.p_ref[m, axis], "k-", lw=1.2, label="reference")
    for i, r in enumerate(runs):
        m = _mask(r.t, window)
        y = r.p[m, axis] if values == "track" else r.error[m, axis]
        ax.plot(r.t[m], y, _STYLES[i % len(_STYLES)], lw=1.0, label=r.label)
    if values == "error":
        ax.axhline(0.0, color="0.6", lw=0.6)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    return fig


def _mask(t: np.ndarray, window) -> np.ndarray:
    if window is None:
        return np.ones(t.shape, dtype=bool)
    lo, hi = window
    return (t >= lo) & (t <= hi)


def _covers(runs: Sequence[Run], window) -> bool:
    return any(np.count_nonzero(_mask(r.t, window)) >= 2 for r in runs)


def draw_figures(out_dir, runs: Sequence[Run], *, initial_s: float = 3.0,
                 disturbance_s: tuple[float, float] | None = (15.0, 20.0)) -> list[Path]:
    """Write the Fig. 4-16 analogues for ``runs`` into ``out_dir``; return the files written."""
    if not runs:
        raise ValueError("no runs to draw")
    plt = _pyplot()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []

    def save(fig, name):
        path = out / name
        fig.savefig(path)
        plt.close(fig)
        written.append(path)

    # Fig. 4: 3-D path in the paper's z-up frame: NED (x, -y, -z).
    fig = plt.figure(figsize=(6.5, 5.5), dpi=110)
    ax = fig.add_subplot(projection="3d")
    ref = runs[0]
    ax.plot(ref.p_ref[:, 0], -ref.p_ref[:, 1], -ref.p_ref[:, 2], "k-", lw=1.2, label="reference")
    for i, r in enumerate(runs):
        ax.plot(r.p[:, 0], -r.p[:, 1], -r.p[:, 2], _STYLES[i % len(_STYLES)], lw=1.0, label=r.label)
    ax.set_xlabel("x north (m)")
    ax.set_ylabel("-y west (m)")
    ax.set_zlabel("-z up (m)")
    ax.set_title("Path: reference vs actual")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    save(fig, "fig04_path_3d.png")

    for k, a in enumerate(AXES):
        fig = _axis_figure(plt, runs, k, "track", None, f"Tracking in {a} (NED)", f"{a} (m)")
        save(fig, f"fig{5 + k:02d}_track_{a}.png")
    initial = (0.0, initial_s)
    if _covers(runs, initial):
        for k, a in enumerate(AXES):
            fig = _axis_figure(plt, runs, k, "track", initial,
                               f"Initial tracking in {a}, 0-{initial_s:g} s", f"{a} (m)")
            save(fig, f"fig{8 + k:02d}_initial_{a}.png")
    if disturbance_s is not None and _covers(runs, disturbance_s):
        lo, hi = disturbance_s
        for k, a in enumerate(AXES):
            fig = _axis_figure(plt, runs, k, "track", disturbance_s,
                               f"Disturbance window in {a}, {lo:g}-{hi:g} s", f"{a} (m)")
            save(fig, f"fig{11 + k:02d}_disturbance_{a}.png")
    for k, a in enumerate(AXES):
        fig = _axis_figure(plt, runs, k, "error", None, f"Tracking error in {a}",
                           f"e_{a} = {a}_ref - {a} (m)")
        save(fig, f"fig{14 + k:02d}_error_{a}.png")
    return written


# ------------------------------------------------------------------------------------------------
# A simulation's result as columns
# ------------------------------------------------------------------------------------------------

#: SimResult array -> (column prefix, unit, component labels); None labels: a 1-D array
_SIM_ARRAYS = (
    ("t", "t", "s", None),
    ("p_ref", "p_ref", "m", AXES), ("v_ref", "v_ref", "m_s", AXES),
    ("a_ref", "a_ref", "m_s2", AXES), ("yaw_ref", "yaw_ref", "rad", None),
    ("p", "p", "m", AXES), ("v", "v", "m_s", AXES),
    ("q", "q", "", ("w", "x", "y", "z")), ("omega", "omega", "rad_s", AXES),
    ("q_d", "q_d", "", ("w", "x", "y", "z")), ("thrust_n", "thrust", "n", None),
    ("accel_cmd", "accel_cmd", "m_s2", AXES), ("torque_nm", "torque", "nm", AXES),
    ("rotors_rad_s", "rotor", "rad_s", ("1", "2", "3", "4")), ("wind_n", "wind", "n", AXES),
    ("noise_pos", "noise_pos", "m_s2", AXES), ("noise_att", "noise_att", "rad_s2", AXES),
    ("saturated", "saturated", "", None), ("att_saturated", "att_saturated", "", None),
)


def _name(prefix: str, unit: str) -> str:
    return f"{prefix}_{unit}" if unit else prefix


def sim_columns(result) -> dict[str, np.ndarray]:
    """Every array of a ``companion.core.simulate.SimResult`` as named 1-D columns.

    ``t_s``; ``p_ref_x_m`` ..; ``v_ref_x_m_s`` ..; ``a_ref_x_m_s2`` ..; ``yaw_ref_rad``;
    ``p_x_m`` ..; ``v_x_m_s`` ..; ``q_w`` .. ``q_z``; ``omega_x_rad_s`` ..; ``q_d_w`` ..;
    ``thrust_n``; ``accel_cmd_x_m_s2`` ..; ``torque_x_nm`` ..; ``rotor_1_rad_s`` .. ``_4``;
    ``wind_x_n`` ..; ``noise_pos_x_m_s2`` ..; ``noise_att_x_rad_s2`` ..; ``saturated``,
    ``att_saturated`` (0 / 1); then each controller term: ``pos_<term>_x_m_s2`` .. (position
    controller, m/s^2) and ``att_<term>_x_rad_s2`` .. (attitude controller, rad/s^2), e.g.
    ``pos_s_z_m_s2`` for the S-plane term of the z axis; a term recorded for fewer rows than ``t``
    (a controller that had not run yet at the first rows) is ``nan`` in those first rows. Axes
    x, y, z are NED for positions and FRD (roll, pitch, yaw) for body quantities.
    """
    cols: dict[str, np.ndarray] = {}
    for attr, prefix, unit, labels in _SIM_ARRAYS:
        a = np.asarray(getattr(result, attr), dtype=float)
        if labels is None:
            cols[_name(prefix, unit)] = a.reshape(-1)
        else:
            if a.ndim != 2 or a.shape[1] != len(labels):
                raise ValueError(f"SimResult.{attr}: shape (N, {len(labels)}), got {a.shape}")
            for k, lab in enumerate(labels):
                cols[_name(f"{prefix}_{lab}", unit)] = a[:, k]
    n = len(cols["t_s"])
    for group, prefix, unit in (("pos_terms", "pos", "m_s2"), ("att_terms", "att", "rad_s2")):
        for term, arr in getattr(result, group).items():
            a = np.asarray(arr, dtype=float)
            a = a.reshape(len(a), -1)
            if len(a) > n:
                raise ValueError(f"SimResult.{group}[{term!r}]: at most {n} rows, got {len(a)}")
            if len(a) < n:      # a controller that had not run yet at the first rows: nan there
                a = np.vstack([np.full((n - len(a), a.shape[1]), np.nan), a])
            labels = AXES if a.shape[1] == 3 else tuple(str(i) for i in range(a.shape[1]))
            for k, lab in enumerate(labels):
                cols[_name(f"{prefix}_{term}_{lab}", unit)] = a[:, k]
    return cols
