"""Checks of the control loop's fixed grid shared by the loop and flight tests; no tests here.

The service's loop runs step ``k`` at ``t0 + k * step_s`` and skips steps it is too late for (by
design, counted in its stats as ``missed_steps``). A test that wants "the whole trajectory was
tracked at the control rate" must therefore not count rows (a loaded machine misses steps): it
checks that the phase covered its grid span, every step of it either ran or was counted missed.
"""
from __future__ import annotations

import numpy as np


def grid_index(t_loop_s, step_s: float) -> np.ndarray:
    """Grid indices from the flight log's ``t_loop_s`` column (``k * step_s``)."""
    return np.rint(np.asarray(t_loop_s, dtype=float) / step_s).astype(np.int64)


def assert_phase_covers_grid(k_ran, k_next, n_steps: int, missed_steps: int) -> int:
    """``k_ran``: grid indices of the steps that ran in one phase (a row or a send each), in order;
    ``k_next``: index of the first step that ran after the phase (None: the flight ended in it).

    Asserts: the steps ran in order, each once; the phase spanned ``n_steps`` grid steps from its
    first (it neither stopped early nor ran past its end); every step of the span that did not run
    is one the loop skipped and counted (``missed_steps``, the loop's own stats). Returns how many
    steps of the span were skipped."""
    k = np.asarray(k_ran, dtype=np.int64)
    assert len(k) > 0, "no step ran in the phase"
    assert np.all(np.diff(k) >= 1), "steps out of order or repeated"
    assert k[-1] - k[0] < n_steps, f"the phase ran {k[-1] - k[0] + 1} steps, past its {n_steps}"
    if k_next is not None:
        assert k_next - k[0] >= n_steps, f"the phase ended after {k_next - k[0]} of {n_steps} steps"
        skipped = int(k_next - k[0]) - len(k)
    else:
        skipped = int(k[-1] - k[0] + 1) - len(k)
    assert skipped <= missed_steps, f"{skipped} steps missing, the loop counted {missed_steps} missed"
    return skipped


def assert_tracking_rows_cover_the_grid(cols, step_s: float, n_steps: int | None,
                                        missed_steps: int) -> int:
    """A flight log (``companion.report.read_csv`` columns) with a row for every tracking step
    that ran, on the control grid from trajectory time 0, the phase spanning ``n_steps`` steps
    (skipped steps counted in ``missed_steps``). ``n_steps`` None: the phase was cut short (its
    span is not checked). Returns how many steps of the phase were skipped."""
    k = grid_index(cols["t_loop_s"], step_s)
    tracking = np.flatnonzero(cols["phase"] == 4)
    assert len(tracking) > 0, "no tracking rows"
    k_trk = k[tracking]
    assert cols["t_s"][tracking][0] == 0.0
    np.testing.assert_allclose(cols["t_s"][tracking], (k_trk - k_trk[0]) * step_s, atol=1e-6)
    if n_steps is None:
        return assert_phase_covers_grid(k_trk, None, int(k_trk[-1] - k_trk[0] + 1), missed_steps)
    after = np.flatnonzero(np.arange(len(k)) > tracking[-1])
    k_next = int(k[after[0]]) if len(after) else None
    return assert_phase_covers_grid(k_trk, k_next, n_steps, missed_steps)
