"""Linear static analysis with fixed degrees of freedom and many load cases.

The free-free block K_ff is factorized once; every unit load case is one
right-hand side; any later combination of them is a matrix product (the bone is
linear elastic, so the response to sum_j c_j f_j is sum_j c_j u_j).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from ..core.errors import InputError, SingularModelError
from .solvers import Factorization, factorize, free_upper  # noqa: F401

RIGID_MODE_NAMES = ("translation x", "translation y", "translation z",
                    "rotation about x", "rotation about y", "rotation about z")


def rigid_body_modes(points: np.ndarray) -> np.ndarray:
    """(3n, 6) rigid-body displacement fields: 3 translations, 3 rotations about the
    centroid (the near-null-space of the unconstrained stiffness)."""
    c = points - points.mean(axis=0)
    n = len(points)
    R = np.zeros((3 * n, 6))
    for d in range(3):
        R[d::3, d] = 1.0
    # rotation about axis a: u = e_a x r
    R[1::3, 3], R[2::3, 3] = -c[:, 2], c[:, 1]
    R[0::3, 4], R[2::3, 4] = c[:, 2], -c[:, 0]
    R[0::3, 5], R[1::3, 5] = -c[:, 1], c[:, 0]
    return R


def check_constrained(points: np.ndarray, fixed_dofs: np.ndarray, *, tol: float = 1e-8,
                      modes: np.ndarray | None = None) -> None:
    """Raise SingularModelError naming the rigid-body modes that the fixed DOFs
    leave free (the supports must remove all six). ``modes`` gives the rigid-body
    modes directly when the unknowns are not plain node DOFs (RBE2 masters)."""
    R = rigid_body_modes(points) if modes is None else modes
    scale = np.abs(R).max(axis=0)
    Rc = R[fixed_dofs] / scale
    if len(fixed_dofs) == 0:
        raise SingularModelError("model has no supports: all six rigid-body modes are free "
                                 f"({', '.join(RIGID_MODE_NAMES)})")
    # the full 6x6 V is needed; the full U (n_fixed^2) is not (it cost 0.3 s at 3k fixed DOFs)
    _, s, vt = np.linalg.svd(Rc, full_matrices=len(Rc) < 6)
    s = np.concatenate([s, np.zeros(6 - len(s))]) if len(s) < 6 else s
    free = vt[s < tol * max(s.max(), 1.0)]
    if len(free):
        names = []
        for v in free:
            k = int(np.argmax(np.abs(v)))
            names.append(RIGID_MODE_NAMES[k])
        raise SingularModelError(f"supports leave {len(free)} rigid-body mode(s) free: "
                                 f"{', '.join(names)}; fix more degrees of freedom")


REFINE_ABOVE = 1e-6  # relative residual (max |K u - f| on free DOFs / max |f|)
#: right-hand sides per solver call (and as much again for the solutions). Each
#: call streams the whole factor, so wider is faster, but PARDISO takes about
#: three times the block besides: on the demo 100 MB blocks (3 calls) solved
#: the 150 cases in 2.1 s at +820 MB, 50 MB blocks (5 calls) in 2.5 s at +640 MB
#: (benchmarks/solve_blocks.py); the peak memory is the scarcer of the two
RHS_BLOCK_BYTES = 50e6
RESIDUAL_BLOCK = 16  # load cases per sparse product of the case-by-case residual check
RESIDUAL_PROBES = 4  # random combinations of the load cases the residual is first judged on


@dataclass
class StaticSolution:
    U: np.ndarray  # (3n, k) displacements per load case
    reactions: np.ndarray  # (3n, k): K u - f (non-zero on fixed DOFs only)
    timings: dict = field(default_factory=dict)


@dataclass
class StaticModel:
    """K with fixed DOFs eliminated and factorized once."""

    K: sp.csr_matrix
    fixed_dofs: np.ndarray
    free_dofs: np.ndarray
    factor: Factorization

    @classmethod
    def build(cls, K: sp.csr_matrix, points: np.ndarray, fixed_dofs, backend=None,
              rigid_modes: np.ndarray | None = None, ordering: str = "auto") -> "StaticModel":
        fixed, free = supported_dofs(K, points, fixed_dofs, rigid_modes)
        if backend == "amg":  # iterative, for models too large to factorize
            from .solvers import amg_solver
            R = rigid_body_modes(points) if rigid_modes is None else rigid_modes
            return cls(K, fixed, free, amg_solver(K[free][:, free], R[free]))
        return cls(K, fixed, free, factorize(free_upper(K, free), backend, upper=True, ordering=ordering))

    def refactor(self, K: sp.csr_matrix) -> float:
        """The same mesh and supports with new stiffness values (new materials):
        numerical refactorization reusing the solver's symbolic analysis (see
        Factorization.refactor). Returns its seconds."""
        K = sp.csr_matrix(K)
        if K.shape != self.K.shape:
            raise InputError(f"refactor: K is {K.shape}, the model {self.K.shape}")
        seconds = self.factor.refactor(free_upper(K, self.free_dofs))
        self.K = K
        return seconds

    def release(self) -> None:
        """Free the factor now (PARDISO's memory), not when the model goes: what
        follows a solve (the reactions, the caller's outputs) then does not
        stack on it. The model can no longer solve; ``reactions`` still works."""
        self.factor.release()

    def reactions(self, U: np.ndarray, F: np.ndarray) -> np.ndarray:
        """K u - f on the fixed DOFs (the support reactions), zero elsewhere."""
        F2 = F[:, None] if F.ndim == 1 else F
        U2 = U[:, None] if U.ndim == 1 else U
        Rxn = np.zeros_like(F2)
        if len(self.fixed_dofs):
            Rxn[self.fixed_dofs] = self.K[self.fixed_dofs] @ U2 - F2[self.fixed_dofs]
        return Rxn[:, 0] if F.ndim == 1 else Rxn

    def solve(self, F: np.ndarray, *, release: bool = False) -> StaticSolution:
        """Displacements and reactions for load vectors F (3n[, k]) with zero
        prescribed displacement on the fixed DOFs. ``release``: the factor is
        freed (:meth:`release`) before the reactions are formed, for a model
        solved once (the unit solve: 215 MB of reactions off the demo's peak)."""
        F = np.asarray(F, float)
        one = F.ndim == 1
        F2 = F[:, None] if one else F
        t = time.perf_counter()
        fr, fx = self.free_dofs, self.fixed_dofs
        U = np.zeros_like(F2)
        # as many load cases per solver call as RHS_BLOCK_BYTES allows: each call
        # streams the whole factor from memory, so wide blocks are cheaper
        width = max(1, int(RHS_BLOCK_BYTES // (8 * max(len(fr), 1))))
        for c0 in range(0, F2.shape[1], width):
            cs = slice(c0, min(F2.shape[1], c0 + width))
            # the block gathered straight into the column order the solver
            # reads (one copy of it, not a row gather and then a transpose)
            B = np.empty((len(fr), cs.stop - cs.start), order="F")
            np.take(F2[:, cs], fr, axis=0, out=B, mode="clip")  # fr is in range: no bounds pass
            U[fr, cs] = self.factor.solve(B)
            del B
        t_subst = time.perf_counter() - t
        # the solver's residual K u - f on the free DOFs: one step of iterative
        # refinement where it exceeds REFINE_ABOVE of the load (a
        # backward-stable Cholesky of a stiffness matrix leaves ~eps * cond(K)
        # ~ 1e-8 here). Judged on random combinations of the cases first
        # (residual_probe), case by case only when a combination fails.
        rel, exact = residual_probe(self.K, U, F2, fr)
        refined = 0
        each = exact or rel > REFINE_ABOVE  # too few cases, or a combination failed: case by case
        if each:
            refined, rel = self._refine(U, F2)
        if release:
            self.release()
        Rxn = self.reactions(U, F2)
        t_solve = time.perf_counter() - t
        sol = StaticSolution(U[:, 0] if one else U, Rxn[:, 0] if one else Rxn,
                             {"solve_s": t_solve, "substitution_s": t_subst, "factor_s": self.factor.factor_seconds,
                              "backend": self.factor.backend, "n_rhs": F2.shape[1],
                              "max_relative_residual": float(rel), "refined_cases": int(refined),
                              "residual_check": "case by case" if each else
                              f"{RESIDUAL_PROBES} random combinations of the cases"})
        return sol

    def _refine(self, U: np.ndarray, F: np.ndarray) -> tuple[int, float]:
        """Each case's relative residual on the free DOFs, and one step of
        iterative refinement for those above REFINE_ABOVE (U updated in place).
        Returns (cases refined, the largest relative residual after it)."""
        fr = self.free_dofs
        refined, worst = 0, 0.0
        for c0 in range(0, F.shape[1], RESIDUAL_BLOCK):
            cs = slice(c0, min(F.shape[1], c0 + RESIDUAL_BLOCK))
            R = (self.K @ U[:, cs] - F[:, cs])[fr]
            scale = np.maximum(np.abs(F[:, cs]).max(axis=0), 1e-300)
            r = np.abs(R).max(axis=0) / scale
            bad = np.flatnonzero(r > REFINE_ABOVE)
            if len(bad):
                cols = c0 + bad
                U[np.ix_(fr, cols)] -= self.factor.solve(R[:, bad]).reshape(len(fr), -1)
                R2 = (self.K @ U[:, cols] - F[:, cols])[fr]
                r[bad] = np.abs(R2).max(axis=0) / scale[bad]
                refined += len(bad)
            worst = max(worst, float(r.max()))
        return refined, worst


def supported_dofs(K: sp.csr_matrix, points: np.ndarray, fixed_dofs,
                   rigid_modes: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(fixed, free) DOFs of K held at ``fixed_dofs``, after the checks that the
    supports remove every rigid-body mode and that every DOF has stiffness
    (SingularModelError naming what is wrong otherwise)."""
    fixed = np.unique(np.asarray(fixed_dofs, dtype=np.int64))
    check_constrained(points, fixed, modes=rigid_modes)
    orphan = np.flatnonzero(K.diagonal() <= 0)
    if len(orphan):
        raise SingularModelError(f"{len(orphan)} DOFs have no stiffness (DOF {orphan[0]}, "
                                 f"node {orphan[0] // 3}, belongs to no element)")
    return fixed, np.setdiff1d(np.arange(K.shape[0]), fixed)


def residual_probe(K: sp.csr_matrix, U: np.ndarray, F: np.ndarray, free: np.ndarray) -> tuple[float, bool]:
    """The largest relative residual max|K u - f| / max|f| on the free DOFs of
    RESIDUAL_PROBES random combinations of the load cases, each case weighted
    by a standard normal draw over its own largest load (a fixed seed: a rerun
    gives the same figure). A case whose residual is far above the others
    shows in every combination unless all its draws are near zero (odds of
    1e-8 for 4 probes at |g| < 0.01), at 4 sparse products instead of one per
    case (0.76 s for the demo's 150). Returns (that residual, False), or
    (0.0, True) when there are too few cases for combinations to save work."""
    k = F.shape[1]
    if k <= 2 * RESIDUAL_PROBES:
        return 0.0, True
    # max |f| per case by two reductions: np.abs(F) would be a second F (215 MB
    # for the demo, at the solve's peak)
    scale = np.maximum(np.maximum(F.max(axis=0), -F.min(axis=0)), 1e-300)
    W = np.random.default_rng(0).standard_normal((k, RESIDUAL_PROBES)) / scale[:, None]
    FW = F @ W
    R = (K @ (U @ W) - FW)[free]
    return float((np.abs(R).max(axis=0) / np.maximum(np.abs(FW).max(axis=0), 1e-300)).max()), False


def resultant(points: np.ndarray, forces: np.ndarray, about=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Force and moment resultant (6[, k]) of nodal forces (3n[, k]) about a point."""
    # as one (6, 3n) @ (3n, k) product: rows [I | r x] per node (np.cross on
    # (n, 3, k) stacks is ~50x slower for the hundreds of unit cases of a bone)
    n = len(points)
    out = resultant_operator(points, about) @ forces.reshape(3 * n, -1)
    return out[:, 0] if forces.ndim == 1 else out


def resultant_operator(points: np.ndarray, about=(0.0, 0.0, 0.0)) -> np.ndarray:
    """The (6, 3n) matrix of :func:`resultant`: rows [I | r x] per node."""
    n = len(points)
    r = points - np.asarray(about, float)
    P = np.zeros((6, n, 3))
    P[0, :, 0] = P[1, :, 1] = P[2, :, 2] = 1.0
    x, y, z = r[:, 0], r[:, 1], r[:, 2]
    P[3, :, 1], P[3, :, 2] = -z, y  # Mx = y fz - z fy
    P[4, :, 0], P[4, :, 2] = z, -x  # My = z fx - x fz
    P[5, :, 0], P[5, :, 1] = -y, x  # Mz = x fy - y fx
    return P.reshape(6, 3 * n)
