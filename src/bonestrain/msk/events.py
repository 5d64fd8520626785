"""Gait events from ground reaction forces."""
from __future__ import annotations

import numpy as np

from ..errors import InputError

# 20 N: above force-plate noise, below any loading response (a common choice;
# e.g. Zeni et al. 2008 Gait Posture 27:710 use 20 N for force-plate events).
CONTACT_THRESHOLD_N = 20.0


def contact_events(time: np.ndarray, vertical_force: np.ndarray, *,
                   threshold: float = CONTACT_THRESHOLD_N, source: str = "GRF") -> tuple[np.ndarray, np.ndarray]:
    """Times of foot strike (force rises through ``threshold``) and foot off (falls
    through it), linearly interpolated between samples."""
    f = np.asarray(vertical_force, float)
    if not np.all(np.isfinite(f)):
        raise InputError(f"{source}: vertical force has NaN values")
    up = np.flatnonzero((f[1:] > threshold) & (f[:-1] <= threshold))
    dn = np.flatnonzero((f[1:] <= threshold) & (f[:-1] > threshold))

    def interp(idx):
        t0, t1, f0, f1 = time[idx], time[idx + 1], f[idx], f[idx + 1]
        return t0 + (threshold - f0) * (t1 - t0) / (f1 - f0)
    return interp(up), interp(dn)


def gait_cycle(time, vertical_force, *, source="GRF", threshold=CONTACT_THRESHOLD_N):
    """(strike, foot_off, next_strike) of the first complete cycle of one foot."""
    on, off = contact_events(time, vertical_force, threshold=threshold, source=source)
    if len(on) < 2:
        raise InputError(f"{source}: fewer than two foot strikes; no complete gait cycle")
    t0, t1 = on[0], on[1]
    offs = off[(off > t0) & (off < t1)]
    if len(offs) == 0:
        raise InputError(f"{source}: no foot off between strikes at {t0:.3f} and {t1:.3f} s")
    return float(t0), float(offs[0]), float(t1)
