"""Modal transient response of a reduced (Craig-Bampton) body.

Newmark's method with the average-acceleration parameters beta = 1/4,
gamma = 1/2 (Newmark 1959, J Eng Mech Div 85:67): unconditionally stable and
without numerical damping, second-order accurate. Damping is modal (Rayleigh
in reduced coordinates: C = a M + b K, or a ratio zeta on every mode of an
orthonormalised basis). Held interface DOFs (e.g. the held ankle master) are
removed; loads are reduced-coordinate force histories (basis^T f(t)).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla


@dataclass
class TransientResult:
    time: np.ndarray
    q: np.ndarray  # (n_steps, r)
    q_static: np.ndarray  # (n_steps, r) quasi-static answer K q = f
    dynamic_amplification: float  # max |q . s| / max |q_static . s| for the given response


def newmark(K: np.ndarray, M: np.ndarray, forces: np.ndarray, dt: float, *, fixed=(),
            prescribed: tuple | None = None,
            zeta: float = 0.0, rayleigh: tuple[float, float] | None = None,
            beta: float = 0.25, gamma: float = 0.5, response: np.ndarray | None = None) -> TransientResult:
    """Integrate M q'' + C q' + K q = f(t) from rest; ``forces`` (n_steps, r).

    ``fixed`` coordinates are held at zero; ``prescribed`` = (coordinates,
    values (n_steps, p)) moves interface coordinates through a given history
    (e.g. joint-centre motion): their inertia and stiffness coupling enter the
    free equations as f_f - M_fp q''_p - K_fp q_p (accelerations by central
    differences of the given history; damping coupling neglected).
    ``response`` (r,) is a linear output (e.g. the strain at a site per unit
    coordinate) used for the dynamic amplification factor; default: |q|_inf.
    """
    r = K.shape[0]
    pdofs = np.zeros(0, dtype=int) if prescribed is None else np.asarray(prescribed[0], dtype=int)
    held = np.union1d(np.asarray(fixed, dtype=int), pdofs)
    free = np.setdiff1d(np.arange(r), held)
    Kf, Mf = K[np.ix_(free, free)], M[np.ix_(free, free)]
    F = np.asarray(forces, float)[:, free].copy()
    qp = None
    if prescribed is not None:
        qp = np.asarray(prescribed[1], float).reshape(len(F), len(pdofs))
        ap = np.gradient(np.gradient(qp, dt, axis=0), dt, axis=0)
        F -= qp @ K[np.ix_(free, pdofs)].T + ap @ M[np.ix_(free, pdofs)].T
    if rayleigh is not None:
        C = rayleigh[0] * Mf + rayleigh[1] * Kf
    elif zeta > 0:
        # zeta on every mode of the (free) system: C = M Phi diag(2 zeta w) Phi^T M
        lam, Phi = sla.eigh(Kf, Mf)
        w = np.sqrt(np.clip(lam, 0, None))
        C = Mf @ Phi @ np.diag(2 * zeta * w) @ Phi.T @ Mf
    else:
        C = np.zeros_like(Kf)
    n = len(F)
    q = np.zeros((n, len(free)))
    v = np.zeros(len(free))
    a = np.linalg.solve(Mf, F[0] - Kf @ q[0])
    Keff = Kf + gamma / (beta * dt) * C + 1 / (beta * dt ** 2) * Mf
    lu = sla.lu_factor(Keff)
    for k in range(n - 1):
        qk = q[k]
        rhs = (F[k + 1] + Mf @ (qk / (beta * dt ** 2) + v / (beta * dt) + (0.5 / beta - 1) * a)
               + C @ (gamma / (beta * dt) * qk + (gamma / beta - 1) * v + dt * (0.5 * gamma / beta - 1) * a))
        q[k + 1] = sla.lu_solve(lu, rhs)
        a_new = (q[k + 1] - qk) / (beta * dt ** 2) - v / (beta * dt) - (0.5 / beta - 1) * a
        v = v + dt * ((1 - gamma) * a + gamma * a_new)
        a = a_new
    qs = np.linalg.solve(Kf, F.T).T
    full = np.zeros((n, r))
    full[:, free] = q
    fulls = np.zeros((n, r))
    fulls[:, free] = qs
    if qp is not None:
        full[:, pdofs] = qp
        fulls[:, pdofs] = qp
    if response is None:
        daf = np.abs(full).max() / max(np.abs(fulls).max(), 1e-300)
    else:
        daf = np.abs(full @ response).max() / max(np.abs(fulls @ response).max(), 1e-300)
    return TransientResult(np.arange(n) * dt, full, fulls, float(daf))
