"""Strain and stress recovery: principal values, max shear, von Mises, energy, and
nodal averaging for surface sites."""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp


def voigt_to_tensor(e: np.ndarray) -> np.ndarray:
    """Engineering Voigt strain (..., 6) -> symmetric tensor (..., 3, 3)."""
    T = np.empty(e.shape[:-1] + (3, 3))
    T[..., 0, 0], T[..., 1, 1], T[..., 2, 2] = e[..., 0], e[..., 1], e[..., 2]
    T[..., 1, 2] = T[..., 2, 1] = 0.5 * e[..., 3]
    T[..., 0, 2] = T[..., 2, 0] = 0.5 * e[..., 4]
    T[..., 0, 1] = T[..., 1, 0] = 0.5 * e[..., 5]
    return T


def principal(e: np.ndarray, *, directions: bool = False):
    """Principal strains (..., 3), descending (e1 >= e2 >= e3), of engineering
    Voigt strains (..., 6); with ``directions`` also unit vectors (..., 3, 3) as
    columns."""
    w, v = np.linalg.eigh(voigt_to_tensor(e))
    w, v = w[..., ::-1], v[..., :, ::-1]
    return (w, v) if directions else w


def strain_measures(e: np.ndarray) -> dict[str, np.ndarray]:
    """Max/min principal strain and max shear strain (engineering, e1 - e3),
    as strain gauges and seed 001 (Adams Durability) report them."""
    p = principal(e)
    return {"e_max_principal": p[..., 0], "e_min_principal": p[..., 2],
            "gamma_max": p[..., 0] - p[..., 2]}


def von_mises(s: np.ndarray) -> np.ndarray:
    """Von Mises stress of Voigt stresses (..., 6)."""
    sx, sy, sz, syz, sxz, sxy = np.moveaxis(s, -1, 0)
    return np.sqrt(0.5 * ((sx - sy) ** 2 + (sy - sz) ** 2 + (sz - sx) ** 2)
                   + 3 * (syz ** 2 + sxz ** 2 + sxy ** 2))


def nodal_average_operator(cells: np.ndarray, n_nodes: int, weights: np.ndarray,
                           nodes: np.ndarray | None = None) -> sp.csr_matrix:
    """Sparse (len(nodes), m) operator averaging element values onto nodes,
    weighted by ``weights`` (element volumes) over the elements at each node
    (corner nodes). Strain is linear in displacement, so averaging the strain
    tensor components and then taking principal values is consistent across
    superposed load cases."""
    corners = cells[:, :4]
    m = len(cells)
    rows = corners.ravel()
    cols = np.repeat(np.arange(m), corners.shape[1])
    vals = np.repeat(weights, corners.shape[1])
    A = sp.csr_matrix((vals, (rows, cols)), shape=(n_nodes, m))
    if nodes is not None:
        A = A[nodes]
    s = np.asarray(A.sum(axis=1)).ravel()
    s[s == 0] = 1.0
    return sp.diags(1.0 / s) @ A


def stresses(strain: np.ndarray, D: np.ndarray) -> np.ndarray:
    """Voigt stresses (m, 6[, k]) from engineering Voigt strains (m, 6[, k]) with
    per-element elasticity matrices D (m, 6, 6)."""
    if strain.ndim == 2:
        return np.einsum("eij,ej->ei", D, strain)
    return np.matmul(D, strain)


def strain_energy_density(strain: np.ndarray, stress: np.ndarray) -> np.ndarray:
    """U = 1/2 sigma : eps (J/m^3); engineering shear strains make the Voigt dot
    product exact."""
    return 0.5 * np.einsum("ei...,ei...->e...", stress, strain)


def max_shear_strain(e: np.ndarray) -> np.ndarray:
    """Engineering maximum shear strain e1 - e3."""
    p = principal(e)
    return p[..., 0] - p[..., 2]
