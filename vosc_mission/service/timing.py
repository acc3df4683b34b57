"""Setpoint-grid timing helpers: phase lock of the grid to a periodic track feed. Pure."""

from __future__ import annotations

import math

import numpy as np

PHASE_EVERY = 25  # slots between phase estimates
PHASE_WINDOW_S = 2.0  # s of arrivals considered
PHASE_MIN_SAMPLES = 10
PHASE_BIN_S = 0.0005  # s, histogram bin
PHASE_NOISE = 0.25  # a bin with at most this fraction of the mean bin count counts as empty
PHASE_MARGIN_S = 0.001  # s between the end of an arrival cluster and the slot
PHASE_STEP_S = 0.0002  # s the grid moves per slot at most (adds at most this to jitter)


def phase_shift(rel: np.ndarray, period: float, bin_s: float = PHASE_BIN_S,
                noise: float = PHASE_NOISE, margin: float = PHASE_MARGIN_S) -> float:
    """Shift (s, within +-period/2) of the setpoint grid that minimises the longest wait.

    `rel` are arrival phases (s) after a grid slot, in [0, period). A periodic feed
    arrives at a few fixed phases; histogram them (bins of bin_s), find the longest
    circular stretch of (nearly, <= noise x the mean count) empty bins, put the slots at its
    start plus `margin`: every arrival then waits at most one period minus that stretch.
    0 when there is no usable gap (aperiodic feed) or the grid is already there.
    """
    nb = max(int(round(period / bin_s)), 4)
    hist = np.bincount(np.minimum((np.asarray(rel) / period * nb).astype(int), nb - 1), minlength=nb)
    empty = hist <= noise * len(rel) / nb
    if empty.all() or not empty.any():
        return 0.0
    best_len = best_start = run = 0
    for i, e in enumerate(np.concatenate([empty, empty])):
        run = run + 1 if e else 0
        if best_len < run <= nb:
            best_len, best_start = run, i - run + 1
    shift = math.remainder((best_start % nb) * period / nb + margin, period)
    return shift if abs(shift) > bin_s else 0.0
