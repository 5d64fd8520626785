"""Sparse direct solvers for symmetric positive definite stiffness matrices.

One factorization, many right-hand sides. Back-ends by preference:
PARDISO (Intel MKL, through pypardiso; Schenk & Gaertner 2004), CHOLMOD
(SuiteSparse, through scikit-sparse; Chen et al. 2008), then SciPy's SuperLU as
a warned fallback (it is far slower and more memory hungry on 3D elasticity).
"""
from __future__ import annotations

import contextlib
import os
import shutil
import time
import warnings
import weakref
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from ..core.errors import BonestrainError, InputError, SingularModelError
from ..core.memory import release_free_memory
from ..core.outdir import sweep_stale, tagged_name, working_dir  # PARDISO's out-of-core files live in the cwd
from .ordering import have_metis, nested_dissection


def available_backends() -> list[str]:
    out = []
    try:
        import pypardiso  # noqa: F401
        out.append("pardiso")
    except ImportError:
        pass
    try:
        from sksparse.cholmod import cholesky  # noqa: F401
        out.append("cholmod")
    except ImportError:
        pass
    out.append("superlu")
    return out


@dataclass
class Factorization:
    """A factorized SPD matrix: ``solve(B)`` for one or many right-hand sides."""

    backend: str
    n: int
    factor_seconds: float
    _impl: object
    _matrix: object = None
    _ooc_dir: object = None
    stats: dict = None
    _finalizer: object = field(default=None, repr=False)  # PARDISO's memory freed with the object (factorize)

    def release(self) -> None:
        """Free the factor's memory now (PARDISO: phase -1 and its out-of-core
        files); later solves raise. Without a call it goes with the object."""
        if self._finalizer is not None:
            self._finalizer()
        self._impl = self._matrix = None
        # MKL frees the factor into the heap (its blocks are below the heap's
        # mmap threshold, core/memory.py): without a trim its 0.8 GB stayed
        # resident under everything that followed (measured on the demo)
        release_free_memory()

    def solve(self, B: np.ndarray) -> np.ndarray:
        if self._impl is None:
            raise SolverError(f"{self.backend}: this factorization was released; factorize again")
        B = np.asarray(B, float)
        if self.backend.startswith("pardiso"):
            with working_dir(self._ooc_dir):  # out of core: the factor's files are read from the cwd
                X = pardiso_solve_phase(self._impl, self._matrix, B, n=self.n, ooc=self._ooc_dir)
        elif self.backend == "cholmod":
            X = self._impl(B)
        else:
            X = self._impl.solve(B)
        if not np.all(np.isfinite(X)):
            raise SingularModelError(f"{self.backend}: solution has non-finite values: "
                                     "the stiffness matrix is singular")
        return X.reshape(B.shape)

    def refactor(self, K_upper: sp.csr_matrix) -> float:
        """Numerical factorization of a matrix with the same sparsity pattern
        (the upper triangle, as factorized), reusing PARDISO's ordering and
        symbolic analysis (phase 22 only: ~20 % less time at 300k DOF). For
        one mesh with new material values, e.g. one template mesh morphed and
        mapped for every subject of a cohort. Returns the seconds taken."""
        if not self.backend.startswith("pardiso"):
            raise InputError(f"refactor needs PARDISO (this factorization is {self.backend})")
        A = sp.csr_matrix(K_upper)
        A.sort_indices()
        old = self._matrix
        if not (A.shape == old.shape and np.array_equal(A.indptr, old.indptr)
                and np.array_equal(A.indices, old.indices)):
            raise InputError("refactor: the matrix's sparsity pattern differs from the factorized one; "
                             "factorize it afresh")
        t = time.perf_counter()
        solver = self._impl
        _set_mkl_threads(solver)
        solver.set_phase(22)
        with working_dir(self._ooc_dir):
            try:
                solver._call_pardiso(A, np.zeros((A.shape[0], 1)))
            except Exception as exc:
                code = getattr(exc, "value", None)
                if isinstance(code, int):
                    raise pardiso_error(code, "refactorization", n=A.shape[0], ooc=self._ooc_dir) from None
                raise SingularModelError(f"PARDISO refactorization failed ({exc})") from None
        # pypardiso solves only for the matrix it believes factorized
        solver.factorized_A = solver._hash_csr_matrix(A) if A.nnz > solver.size_limit_storage else A.copy()
        self._matrix = A
        self.factor_seconds = time.perf_counter() - t
        return self.factor_seconds


def pardiso_solve_phase(solver, A: sp.csr_matrix, B: np.ndarray, *, n: int, ooc=None) -> np.ndarray:
    """Forward and back substitution (PARDISO phase 33) of the factor ``solver``
    holds for ``A``, all columns of B in one call, straight into MKL.

    pypardiso's own ``solve`` checks before every call that A is the matrix it
    factorized (a comparison of all its non-zeros) and copies B and X between
    C and Fortran order; on the demo (179k DOF, 150 right-hand sides in 10
    calls) that overhead was half of the 6.4 s, and each call also streams the
    whole factor (104M entries) from memory, so fewer, wider calls are faster:
    1.8 s for the 150 columns in one call, 1.8 s in three (measured on the demo's K).
    The factorization and ``refactor`` keep ``A`` the factorized matrix."""
    import ctypes
    one = B.ndim == 1
    Bf = np.asfortranarray(B.reshape(B.shape[0], -1), dtype=np.float64)
    X = np.zeros_like(Bf, order="F")
    ia, ja = solver_indices(solver, A)
    err = ctypes.c_int32(0)
    i32, f64 = ctypes.POINTER(ctypes.c_int32), ctypes.POINTER(ctypes.c_double)
    solver._mkl_pardiso(solver.pt.ctypes.data_as(ctypes.POINTER(solver._pt_type[0])),
                        ctypes.byref(ctypes.c_int32(1)), ctypes.byref(ctypes.c_int32(1)),  # maxfct, mnum
                        ctypes.byref(ctypes.c_int32(solver.mtype)), ctypes.byref(ctypes.c_int32(33)),
                        ctypes.byref(ctypes.c_int32(A.shape[0])), A.data.ctypes.data_as(f64),
                        ia.ctypes.data_as(i32), ja.ctypes.data_as(i32), solver.perm.ctypes.data_as(i32),
                        ctypes.byref(ctypes.c_int32(Bf.shape[1])), solver.iparm.ctypes.data_as(i32),
                        ctypes.byref(ctypes.c_int32(0)), Bf.ctypes.data_as(f64), X.ctypes.data_as(f64),
                        ctypes.byref(err))
    if err.value != 0:
        raise pardiso_error(err.value, "solve", n=n, ooc=ooc)
    return X[:, 0] if one else X


def solver_indices(solver, A: sp.csr_matrix) -> tuple[np.ndarray, np.ndarray]:
    """A's 1-based int32 CSR indices (PARDISO's ia, ja), made once per matrix
    and kept on the solver (pypardiso made them on every call)."""
    got = getattr(solver, "_bonestrain_indices", None)
    if got is None or got[0] is not A:
        got = (A, (A.indptr + 1).astype(np.int32), (A.indices + 1).astype(np.int32))
        solver._bonestrain_indices = got
    return got[1], got[2]


# PARDISO settings (1-based as in the MKL manual). iparm(1) = 1: use these, not
# the defaults, because the default two steps of iterative refinement made each
# multi-RHS solve 4-5x slower here (80 RHS at 300k DOF: 13 s against 2.7 s) for
# no gain on an SPD factorization (residual 6e-7 of |b| either way); the caller
# checks the residual and refines only if needed (StaticModel.solve).
PARDISO_IPARM = {
    1: 1,    # user-supplied iparm
    2: 2,    # fill-in reducing ordering: METIS nested dissection (unless a user ordering is given)
    8: 0,    # no automatic iterative refinement
    18: -1,  # report nnz of the factor in iparm(18)
    19: -1,  # report the factorization's Mflop in iparm(19)
}


def solver_threads() -> int:
    """Threads for the factorization: $MKL_NUM_THREADS or $OMP_NUM_THREADS when
    set (a Dask worker sharing a node sets them), else every CPU this process
    may run on."""
    for var in ("MKL_NUM_THREADS", "OMP_NUM_THREADS"):
        v = os.environ.get(var, "").split(",")[0].strip()
        if v.isdigit() and int(v) > 0:
            return int(v)
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def _set_mkl_threads(solver) -> None:
    # MKL follows the process's OpenMP thread count unless told otherwise, and
    # gmsh's General.NumThreads = 1 (set for a reproducible mesh) lowers that
    # count to 1: every run that meshed first then factorized on one core
    # (300k DOF: 15.2 s numeric phase with MKL at 1 thread, ~9 s at 2; measured)
    import ctypes
    solver.libmkl.MKL_Set_Num_Threads(ctypes.c_int(solver_threads()))


def factorize(K: sp.spmatrix, backend: str | None = None, *, upper: bool = False,
              ooc_core_mb: int = 8000, ordering: str = "auto") -> Factorization:
    """Factorize SPD ``K`` once. ``backend`` None picks the best available.
    ``upper``: K holds only its upper triangle (CSR), as :func:`free_upper` gives.

    ``ordering`` (PARDISO): "supervariable" = METIS nested dissection of the
    node graph (:mod:`bonestrain.fe.ordering`, needs pymetis), "pardiso" =
    PARDISO's own METIS on the DOF graph, "auto" = the first when pymetis is
    installed. The factor's size and flop count are kept in ``stats``.

    ``backend = "pardiso-ooc"``: PARDISO out of core (iparm(60) = 2) for models whose factor exceeds
    the memory: at most ``ooc_core_mb`` of it in memory, the rest in files under
    ``$BONESTRAIN_OOC_DIR`` (default: the system's temporary folder), removed with the factorization."""
    backend = backend or available_backends()[0]
    if ordering not in ("auto", "supervariable", "pardiso"):  # before any out-of-core folder exists
        raise InputError(f"unknown ordering '{ordering}' (auto, supervariable, pardiso)")
    K = sp.csr_matrix(K)
    if upper and not backend.startswith("pardiso"):
        K = K + sp.triu(K, 1, format="csr").T
    release_free_memory()  # the heap's free pages (the assembly's temporaries) go back before the factor comes
    t = time.perf_counter()
    if backend in ("pardiso", "pardiso-ooc"):
        import pypardiso
        from pypardiso.pardiso_wrapper import PyPardisoError
        solver = pypardiso.PyPardisoSolver(mtype=2)  # real symmetric positive definite
        _set_mkl_threads(solver)
        for i, v in PARDISO_IPARM.items():
            solver.set_iparm(i, v)
        ooc_dir = None
        try:  # on any failure or signal: MKL's memory and the out-of-core files go
            if backend == "pardiso-ooc":
                ooc_dir = _ooc_setup(solver, ooc_core_mb)
            solver.set_phase(12)
            A = K if upper else sp.triu(K, format="csr")  # PARDISO mtype 2 reads the upper triangle
            A.sort_indices()
            if ordering == "auto":
                ordering = "supervariable" if have_metis() else "pardiso"
            t_order = None  # PARDISO's own ordering is timed inside its analysis
            if ordering == "supervariable":
                t0 = time.perf_counter()
                solver.set_iparm(5, 1)  # user permutation
                solver.perm = pattern_ordering(A)
                t_order = time.perf_counter() - t0
            try:
                with working_dir(ooc_dir):
                    solver.factorize(A)
            except PyPardisoError as exc:
                raise pardiso_error(exc.value, "factorization", n=A.shape[0], ooc=ooc_dir) from None
        except BaseException:
            with contextlib.suppress(Exception):  # the failure that got us here is the one to report
                _release_pardiso(solver, ooc_dir)
            if ooc_dir is not None:
                shutil.rmtree(ooc_dir, ignore_errors=True)
            raise
        f = Factorization(backend, K.shape[0], time.perf_counter() - t, solver, A, ooc_dir)
        f.stats = {"ordering": ordering, "ordering_s": t_order,
                   # iparm(18), iparm(19) are int32: read as unsigned (a 1.4M-DOF factor has > 2^31 entries)
                   "factor_nnz": int(np.int64(solver.get_iparm(18)) % 2**32),
                   "factor_gflop": int(np.int64(solver.get_iparm(19)) % 2**32) / 1e3}
        # pypardiso does not release MKL's memory when the solver object goes: without
        # this each dropped 300k-DOF factorization kept its 2 GB (measured)
        f._finalizer = weakref.finalize(f, _release_pardiso, solver, ooc_dir)
        return f
    if backend == "cholmod":
        from sksparse.cholmod import CholmodNotPositiveDefiniteError, cholesky
        try:
            f = cholesky(sp.csc_matrix(K))
        except CholmodNotPositiveDefiniteError as exc:
            raise SingularModelError(f"CHOLMOD: stiffness matrix not positive definite ({exc})") from None
        return Factorization("cholmod", K.shape[0], time.perf_counter() - t, f)
    if backend == "superlu":
        import scipy.sparse.linalg as spla
        warnings.warn("no PARDISO or CHOLMOD found: falling back to SciPy SuperLU, "
                          "which is slow and memory hungry for 3D elasticity", RuntimeWarning, stacklevel=2)
        try:
            f = spla.splu(sp.csc_matrix(K), permc_spec="MMD_AT_PLUS_A")
        except RuntimeError as exc:
            raise SingularModelError(f"SuperLU: stiffness matrix is singular ({exc})") from None
        return Factorization("superlu", K.shape[0], time.perf_counter() - t, f)
    raise InputError(f"unknown solver backend '{backend}' (have {', '.join(available_backends())})")


@dataclass
class AMGSolver:
    """Conjugate gradients preconditioned by smoothed-aggregation AMG whose
    near-null space is the six rigid-body modes (Vanek, Mandel & Brezina 1996;
    pyamg), for models too large to factorize. Same ``solve`` interface as a
    Factorization; ``tol`` is the relative residual."""

    backend: str
    n: int
    factor_seconds: float
    _ml: object
    _K: object
    tol: float = 1e-8
    maxiter: int = 2000
    iterations: list = None

    def release(self) -> None:
        """Drop the hierarchy and the matrix (as Factorization.release); later solves raise."""
        self._ml = self._K = None

    def solve(self, B: np.ndarray) -> np.ndarray:
        import scipy.sparse.linalg as spla
        if self._ml is None:
            raise SolverError("amg: this solver was released; set it up again")
        B = np.asarray(B, float)
        cols = B.reshape(self.n, -1)
        X = np.zeros_like(cols)
        M = self._ml.aspreconditioner(cycle="V")
        self.iterations = []
        for j in range(cols.shape[1]):
            it = [0]

            def count(_):
                it[0] += 1
            X[:, j], info = spla.cg(self._K, cols[:, j], rtol=self.tol, maxiter=self.maxiter, M=M,
                                    callback=count)
            if info != 0:
                raise SingularModelError(f"AMG-CG did not converge to {self.tol:g} in {self.maxiter} "
                                         "iterations (unconstrained or badly conditioned model?)")
            self.iterations.append(it[0])
        return X.reshape(B.shape)


def amg_solver(K: sp.spmatrix, rigid_modes: np.ndarray, *, tol: float = 1e-8) -> AMGSolver:
    """Set up AMG-CG for SPD ``K`` with near-null space ``rigid_modes`` (n, 6)
    restricted to the free DOFs."""
    import pyamg
    t = time.perf_counter()
    K = sp.csr_matrix(K)
    # a sparse LU on the coarsest level: pyamg's default dense pseudo-inverse
    # made every V-cycle ~100x slower here
    ml = pyamg.smoothed_aggregation_solver(K, B=rigid_modes, symmetry="hermitian",
                                           presmoother=("gauss_seidel", {"sweep": "symmetric"}),
                                           postsmoother=("gauss_seidel", {"sweep": "symmetric"}),
                                           max_coarse=500, coarse_solver="splu")
    return AMGSolver("amg-cg", K.shape[0], time.perf_counter() - t, ml, K, tol)


# oneMKL PARDISO's ``error`` output (Intel oneAPI MKL Developer Reference,
# "pardiso", table of return error values); -9 to -11 occur out of core only
PARDISO_ERRORS = {
    -1: "input inconsistent",
    -2: "not enough memory",
    -3: "reordering problem",
    -4: "zero pivot, numerical factorization or iterative refinement problem",
    -5: "unclassified (internal) error",
    -6: "reordering failed (matrix types 11 and 13 only)",
    -7: "diagonal matrix is singular",
    -8: "32-bit integer overflow problem",
    -9: "not enough memory for out-of-core",
    -10: "error opening the out-of-core files",
    -11: "read/write error with the out-of-core files",
    -12: "pardiso_64 called from a 32-bit library",
    -13: "interrupted by the mkl_progress function",
}


class SolverError(BonestrainError):
    """The linear solver failed for a reason other than a singular model
    (memory, files, an input or internal error), with the solver's own code."""


def pardiso_error(code: int, phase: str, *, n: int | None = None, ooc=None) -> BonestrainError:
    """The one-line error for PARDISO's return code ``code`` in ``phase``:
    SingularModelError for a zero pivot (-4, -7: the matrix is not positive
    definite), SolverError with what to change for the others."""
    what = PARDISO_ERRORS.get(int(code), "unknown error code")
    head = f"PARDISO {phase} failed (error {code}: {what})" + (f" for {n} DOF" if n else "")
    if code in (-4, -7):
        return SingularModelError(f"{head}: the stiffness matrix is not positive definite "
                                  "(unconstrained or disconnected parts, or elements with no stiffness?)")
    if code == -2:
        hint = "the factor does not fit in memory: use a coarser mesh (larger mesh size) or the out-of-core solver"
    elif code == -9:
        hint = ("the out-of-core factor's in-memory part does not fit: lower ooc_core_mb "
                "(MKL_PARDISO_OOC_MAX_CORE_SIZE) or use a coarser mesh")
    elif code in (-10, -11):
        hint = (f"the out-of-core files in {ooc or 'the temporary folder'} could not be written or read "
                "(disk full or not writable?): set $BONESTRAIN_OOC_DIR to a folder with free space")
    elif code == -8:
        hint = "the model is too large for 32-bit PARDISO indices: use a coarser mesh"
    else:
        hint = "report this with the study file"
    return SolverError(f"{head}: {hint}")


def _release_pardiso(solver, ooc_dir: str | None) -> None:
    """Free PARDISO's internal memory (phase -1) and its out-of-core files."""
    try:
        solver.free_memory(everything=True)
    finally:
        if ooc_dir is not None:
            shutil.rmtree(ooc_dir, ignore_errors=True)


OOC_PREFIX = "bonestrain_pardiso_ooc_"


def _ooc_setup(solver, core_mb: int) -> str:
    import tempfile
    solver.set_iparm(60, 2)
    # read by MKL when the numerical factorization starts
    os.environ["MKL_PARDISO_OOC_MAX_CORE_SIZE"] = str(int(core_mb))
    parent = os.environ.get("BONESTRAIN_OOC_DIR") or tempfile.gettempdir()
    # folders named with host and PID: those of killed runs (SIGKILL: no cleanup
    # possible) are swept by the next out-of-core factorization here
    sweep_stale(parent, OOC_PREFIX)
    d = os.path.join(parent, tagged_name(OOC_PREFIX))
    os.mkdir(d, 0o700)
    return d


_ORDERINGS: dict = {}  # sparsity pattern's digest -> PARDISO's 1-based permutation (the latest few)
ORDERINGS_KEPT = 4


def pattern_ordering(A: sp.csr_matrix) -> np.ndarray:
    """The nested-dissection ordering of A's pattern (1-based int32, as PARDISO
    reads it), computed once per pattern in a process: a second matrix on the
    same mesh and supports (``[material] compare``'s factorization) reuses it
    (METIS on the demo: ~1 s of its 5.5 s factorization).
    The ordering depends on the pattern alone and METIS is deterministic, so
    reusing it changes no number."""
    import hashlib
    h = hashlib.sha1(np.ascontiguousarray(A.indptr)).hexdigest() + hashlib.sha1(
        np.ascontiguousarray(A.indices)).hexdigest() + str(A.shape)
    perm = _ORDERINGS.get(h)
    if perm is None:
        perm = np.ascontiguousarray(nested_dissection(A).astype(np.int32) + 1)
        while len(_ORDERINGS) >= ORDERINGS_KEPT:
            _ORDERINGS.pop(next(iter(_ORDERINGS)))
        _ORDERINGS[h] = perm
    return perm.copy()


def free_upper(K: sp.csr_matrix, free: np.ndarray) -> sp.csr_matrix:
    """The upper triangle of K[free][:, free] (what PARDISO reads)."""
    return principal_submatrix(K, free, upper=True)


def principal_submatrix(K: sp.csr_matrix, keep: np.ndarray, *, upper: bool = False) -> sp.csr_matrix:
    """K[keep][:, keep] (``keep`` increasing), or its upper triangle, in one
    vectorised pass over the non-zeros: SciPy's two fancy-indexing passes
    (and a triu) copy the matrix three times, ~2 s at 300k DOF."""
    K = sp.csr_matrix(K)
    n = K.shape[0]
    new = np.full(n, -1, dtype=np.int64)
    new[keep] = np.arange(len(keep))
    rows = np.repeat(np.arange(n), np.diff(K.indptr))
    r, c = new[rows], new[K.indices]
    ok = (r >= 0) & (c >= r) if upper else (r >= 0) & (c >= 0)
    r, c, v = r[ok], c[ok], K.data[ok]
    # rows stay in order (CSR traversal), columns within a row keep their order
    indptr = np.r_[0, np.cumsum(np.bincount(r, minlength=len(keep)))]
    A = sp.csr_matrix((v, c.astype(np.int32), indptr.astype(np.int32)), shape=(len(keep), len(keep)))
    A.has_sorted_indices = K.has_sorted_indices
    return A
