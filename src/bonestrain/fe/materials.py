"""Linear elastic constitutive matrices, per element (Voigt order xx yy zz yz xz xy,
engineering shear strains)."""
from __future__ import annotations

import numpy as np


def isotropic_D(E, nu) -> np.ndarray:
    """(m, 6, 6) isotropic elasticity matrices for per-element E (Pa) and nu."""
    E = np.atleast_1d(np.asarray(E, float))
    nu = np.broadcast_to(np.asarray(nu, float), E.shape)
    lam = E * nu / ((1 + nu) * (1 - 2 * nu))
    mu = E / (2 * (1 + nu))
    D = np.zeros((len(E), 6, 6))
    D[:, :3, :3] = lam[:, None, None]
    for i in range(3):
        D[:, i, i] += 2 * mu
        D[:, 3 + i, 3 + i] = mu
    return D


def orthotropic_D(E1, E2, E3, G12, G13, G23, nu12, nu13, nu23, rotation=None) -> np.ndarray:
    """(m, 6, 6) orthotropic elasticity in global axes; ``rotation`` (m, 3, 3) holds
    each element's material axes as columns (material frame -> global)."""
    args = np.broadcast_arrays(*[np.atleast_1d(np.asarray(a, float)) for a in
                                 (E1, E2, E3, G12, G13, G23, nu12, nu13, nu23)])
    E1, E2, E3, G12, G13, G23, nu12, nu13, nu23 = args
    m = len(E1)
    S = np.zeros((m, 6, 6))
    S[:, 0, 0], S[:, 1, 1], S[:, 2, 2] = 1 / E1, 1 / E2, 1 / E3
    S[:, 0, 1] = S[:, 1, 0] = -nu12 / E1
    S[:, 0, 2] = S[:, 2, 0] = -nu13 / E1
    S[:, 1, 2] = S[:, 2, 1] = -nu23 / E2
    S[:, 3, 3], S[:, 4, 4], S[:, 5, 5] = 1 / G23, 1 / G13, 1 / G12
    D = np.linalg.inv(S)
    if rotation is None:
        return D
    T = strain_rotation(np.broadcast_to(rotation, (m, 3, 3)))
    # eps_g = T eps_m and energy invariance (sigma_m = T^T sigma_g) give
    # D_g = T^-T D_m T^-1.
    Ti = np.linalg.inv(T)
    return np.einsum("eji,ejk,ekl->eil", Ti, D, Ti)


def strain_rotation(R: np.ndarray) -> np.ndarray:
    """(m, 6, 6) matrix T with eps_global = T eps_local in engineering Voigt form,
    for x_global = R x_local (eps_g = R eps_l R^T as tensors)."""
    idx = [(0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1)]
    T = np.zeros((len(R), 6, 6))
    for I, (i, j) in enumerate(idx):
        row = 1.0 if I < 3 else 2.0  # gamma = 2 eps for shear rows
        for J, (k, l) in enumerate(idx):
            if J < 3:
                T[:, I, J] = row * R[:, i, k] * R[:, j, k]
            else:  # a column for gamma_kl carries half of the symmetric pair
                T[:, I, J] = row * 0.5 * (R[:, i, k] * R[:, j, l] + R[:, i, l] * R[:, j, k])
    return T
