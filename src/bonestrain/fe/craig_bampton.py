"""Craig-Bampton reduction of a flexible bone (Craig & Bampton 1968, AIAA J 6:1313),
as the flexible-body seeds (000, 001, 002) wrote to Adams MNF files.

Interface (boundary) DOFs b: the 6 DOFs of each RBE2 master (joint centres,
optionally muscle attachments). Interior DOFs i: everything else after slave
elimination. The basis is
    u = [u_b; u_i] = [[I, 0], [Psi, Phi]] [u_b; eta],
with constraint modes Psi = -K_ii^-1 K_ib (static shapes for unit interface
motions) and fixed-interface normal modes Phi (K_ii phi = w^2 M_ii phi, lowest
N, by shift-invert Lanczos about 0 on the one factorization of K_ii that also
gave Psi). As Adams does for MNF files, the combined basis is orthonormalised:
the reduced eigenproblem K_r q = w^2 M_r q gives a basis that diagonalises
both reduced matrices (with the rigid-body modes at ~0 Hz when the interface
is free). Modal strain shapes (strain per element per mode) and per-mode
strain-energy participation (002 flags modes above 1%) come with it.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .assembly import element_strains
from .constraints import ReducedSystem, eliminate_rbe2
from .solvers import factorize, principal_submatrix


@dataclass
class CraigBamptonBody:
    """A reduced flexible body. ``basis`` maps reduced coordinates to node
    displacements (3n, r); ``K``/``M`` are the reduced matrices (r, r)."""
    basis: np.ndarray
    K: np.ndarray
    M: np.ndarray
    frequencies_hz: np.ndarray  # of the orthonormalised basis (or of Phi if not)
    interface: dict  # master name -> point
    n_constraint_modes: int
    n_normal_modes: int
    fixed_interface_frequencies_hz: np.ndarray
    orthonormalised: bool
    modal_strains: np.ndarray | None = None  # (m, 6, r) element strains per basis vector
    timings: dict = field(default_factory=dict)

    def strain_energy_participation(self, q: np.ndarray) -> np.ndarray:
        """Fraction of strain energy per basis vector for amplitudes q (r[, k]).
        Exact for an orthonormalised (K-diagonal) basis."""
        q = np.asarray(q)
        e = 0.5 * np.diag(self.K)[:, None] * (q.reshape(len(self.K), -1) ** 2)
        return e / np.maximum(e.sum(axis=0, keepdims=True), 1e-300)

    def save(self, path: str | Path) -> Path:
        """HDF5 file (format documented in ``docs/formats.md``): datasets basis,
        K, M, frequencies_hz, fixed_interface_frequencies_hz, interface_points,
        modal_strains (optional); attributes interface_names and counts."""
        import h5py
        path = Path(path)
        with h5py.File(path, "w") as h:
            h.attrs["format"] = "bonestrain craig-bampton body v1"
            h.attrs["units"] = "SI: m, kg, N; basis maps reduced coordinates to node displacements (m)"
            h.attrs["interface_names"] = list(self.interface)
            h.attrs["n_constraint_modes"] = self.n_constraint_modes
            h.attrs["n_normal_modes"] = self.n_normal_modes
            h.attrs["orthonormalised"] = self.orthonormalised
            h["basis"] = self.basis
            h["K"] = self.K
            h["M"] = self.M
            h["frequencies_hz"] = self.frequencies_hz
            h["fixed_interface_frequencies_hz"] = self.fixed_interface_frequencies_hz
            h["interface_points"] = np.array(list(self.interface.values())).reshape(-1, 3)
            if self.modal_strains is not None:
                h.create_dataset("modal_strains", data=self.modal_strains.astype(np.float32), compression="gzip")
        return path

    @classmethod
    def load(cls, path: str | Path) -> "CraigBamptonBody":
        import h5py
        with h5py.File(path, "r") as h:
            names = [str(n) for n in h.attrs["interface_names"]]
            pts = h["interface_points"][()]
            return cls(h["basis"][()], h["K"][()], h["M"][()], h["frequencies_hz"][()],
                       dict(zip(names, pts)), int(h.attrs["n_constraint_modes"]),
                       int(h.attrs["n_normal_modes"]), h["fixed_interface_frequencies_hz"][()],
                       bool(h.attrs["orthonormalised"]),
                       h["modal_strains"][()] if "modal_strains" in h else None)


def craig_bampton(K: sp.spmatrix, M: sp.spmatrix, points: np.ndarray, spiders, n_modes: int = 30, *,
                  cells: np.ndarray | None = None, orthonormalise: bool = True, backend=None,
                  progress=None) -> CraigBamptonBody:
    """Reduce (K, M) to the RBE2 masters of ``spiders`` plus ``n_modes``
    fixed-interface modes. ``cells`` given: modal strain shapes are computed."""
    t0 = time.perf_counter()
    red: ReducedSystem = eliminate_rbe2(K, points, spiders)
    n_ext = red.T.shape[0]
    M_ext = sp.block_diag([M, sp.csr_matrix((n_ext - M.shape[0],) * 2)], format="csr")
    Mr = (red.T.T @ M_ext @ red.T).tocsr()
    Kr = red.K
    b = np.concatenate([red.master_dofs[s.name] for s in red.spiders])
    i = np.setdiff1d(np.arange(Kr.shape[0]), b)
    Kr.sort_indices()
    Kib = sp.csr_matrix(Kr[b][:, i].T)  # K symmetric: rows b are cheap to slice from CSR
    Mii = principal_submatrix(Mr, i)
    fac = factorize(principal_submatrix(Kr, i, upper=True), backend, upper=True)
    t_fac = time.perf_counter()
    Psi = -fac.solve(Kib.toarray())
    t_psi = time.perf_counter()
    if progress:
        progress(f"K_ii factorized ({fac.backend}, {t_fac - t0:.1f} s); {len(b)} constraint modes")
    if n_modes > 0:
        shape = (len(i), len(i))
        op = spla.LinearOperator(shape, matvec=lambda x: fac.solve(x), dtype=float)
        def kii(x):  # K_ii x without forming K_ii (shift-invert about 0 hardly calls it)
            full = np.zeros(Kr.shape[0])
            full[i] = x
            return (Kr @ full)[i]
        A = spla.LinearOperator(shape, matvec=kii, dtype=float)
        w2, Phi = spla.eigsh(A, k=n_modes, M=Mii, sigma=0.0, which="LM", OPinv=op)
        order = np.argsort(w2)
        w2, Phi = w2[order], Phi[:, order]
    else:
        w2, Phi = np.zeros(0), np.zeros((len(i), 0))
    t_eig = time.perf_counter()
    if progress:
        progress(f"{n_modes} fixed-interface modes in {t_eig - t_psi:.1f} s")
    nb, nm = len(b), Phi.shape[1]
    B = np.zeros((Kr.shape[0], nb + nm))
    B[b, :nb] = np.eye(nb)
    B[np.ix_(i, np.arange(nb))] = Psi
    B[np.ix_(i, np.arange(nb, nb + nm))] = Phi
    Kcb = B.T @ (Kr @ B)
    Mcb = B.T @ (Mr @ B)
    Kcb, Mcb = 0.5 * (Kcb + Kcb.T), 0.5 * (Mcb + Mcb.T)
    if orthonormalise:
        lam, Q = sla.eigh(Kcb, Mcb)
        B = B @ Q
        Kcb, Mcb = np.diag(lam), np.eye(len(lam))
        freqs = np.sqrt(np.clip(lam, 0, None)) / (2 * np.pi)
    else:
        freqs = np.sqrt(np.clip(w2, 0, None)) / (2 * np.pi)
    basis = red.expand(B)
    timings = {"factorization_s": t_fac - t0, "constraint_modes_s": t_psi - t_fac,
               "eigensolve_s": t_eig - t_psi, "backend": fac.backend}
    body = CraigBamptonBody(basis, Kcb, Mcb, freqs, {s.name: s.point for s in red.spiders}, nb, nm,
                            np.sqrt(np.clip(w2, 0, None)) / (2 * np.pi), orthonormalise, None, timings)
    if cells is not None:
        body.modal_strains = element_strains(points, cells, basis)
    body.timings["total_s"] = time.perf_counter() - t0
    return body
