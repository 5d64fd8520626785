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


def foot_com_events(time: np.ndarray, foot_com_ap: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Treadmill gait events from the antero-posterior position of the foot's
    centre of mass (seed 001, after force data too noisy for thresholds): heel
    strike at each local maximum (the foot furthest forward), toe off at each
    local minimum. Times refined by a parabola through the three samples."""
    x = np.asarray(foot_com_ap, float)
    if not np.all(np.isfinite(x)):
        raise InputError("foot centre-of-mass trajectory has NaN values")
    t = np.asarray(time, float)

    def extrema(sign):
        y = sign * x
        k = np.flatnonzero((y[1:-1] > y[:-2]) & (y[1:-1] >= y[2:])) + 1
        a, b, c = y[k - 1], y[k], y[k + 1]
        den = a - 2 * b + c
        off = np.where(np.abs(den) > 1e-15, 0.5 * (a - c) / den, 0.0)
        return t[k] + off * (t[k + 1] - t[k])
    return extrema(1.0), extrema(-1.0)


def normalise_cycle(time: np.ndarray, values: np.ndarray, t0: float, t1: float, n: int = 101) -> np.ndarray:
    """Values resampled at n equally spaced points of the cycle [t0, t1]
    (0-100%, 101 points as seed 001), linear interpolation along axis 0."""
    if not t1 > t0:
        raise InputError(f"gait cycle [{t0}, {t1}] is empty")
    t = np.asarray(time, float)
    if t0 < t[0] - 1e-9 or t1 > t[-1] + 1e-9:
        raise InputError(f"gait cycle [{t0:.3f}, {t1:.3f}] s lies outside the data ({t[0]:.3f}-{t[-1]:.3f} s)")
    tq = np.linspace(t0, t1, n)
    v = np.asarray(values, float)
    flat = v.reshape(len(t), -1)
    out = np.column_stack([np.interp(tq, t, flat[:, j]) for j in range(flat.shape[1])])
    return out.reshape((n,) + v.shape[1:])


def strides(strikes, offs) -> list[tuple[float, float, float]]:
    """Every complete stride of one foot, (strike, foot off, next strike), from
    the event times of :func:`contact_events` or :func:`foot_com_events`. A
    stride without exactly one foot off between its strikes (a missed or
    doubled event) is left out rather than guessed."""
    strikes, offs = np.sort(np.asarray(strikes, float)), np.sort(np.asarray(offs, float))
    out = []
    for a, b in zip(strikes[:-1], strikes[1:]):
        inside = offs[(offs > a) & (offs < b)]
        if len(inside) == 1:
            out.append((float(a), float(inside[0]), float(b)))
    return out


def normalise_strides(time, values, stride_list, n: int = 101) -> np.ndarray:
    """(S, n, ...) values of each stride at 0-100% of its cycle: the array to
    average, band (mean +- SD) and compare across strides and subjects."""
    if not stride_list:
        raise InputError("no complete stride to normalise")
    return np.stack([normalise_cycle(time, values, a, c, n) for a, _, c in stride_list])
