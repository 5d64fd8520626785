"""Fill-reducing ordering for the sparse direct factorization.

Nested dissection (George 1973) by METIS (Karypis & Kumar 1998) on the
*supervariable* graph of the matrix: the rows of a stiffness matrix come in
groups with identical sparsity (the three DOFs of a node, the six of an RBE2
master), so METIS partitions the ~3x smaller node graph, each vertex weighted
by its group's size, and the expanded ordering keeps every group contiguous,
so the supernodes hold whole 3x3 blocks. PARDISO's own METIS (iparm(2) = 2)
orders the DOF graph. Measured on the 300k-DOF tet4 tibia
(benchmarks/fe_scaling.py): 420 instead of 456 GFlop and 215M instead of 224M
factor entries; ordering (1.9-2.4 s) + PARDISO's symbolic phase with it
(0.9-1.1 s) take about as long as PARDISO's own analysis (2.8-3.5 s).
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp


def have_metis() -> bool:
    try:
        import pymetis  # noqa: F401
    except ImportError:
        return False
    return True


def symmetric_pattern(A: sp.spmatrix) -> sp.csr_matrix:
    """Pattern (int8 ones) of A + A^T with the diagonal, as CSR with sorted
    indices; A may hold only one triangle."""
    A = sp.csr_matrix(A)
    P = sp.csr_matrix((np.ones(A.nnz, np.int8), A.indices, A.indptr), shape=A.shape)
    S = (P + P.T + sp.identity(A.shape[0], dtype=np.int8, format="csr")).tocsr()
    S.sort_indices()
    return S


def supervariables(S: sp.csr_matrix, seed: int = 0) -> np.ndarray:
    """Group index per row: rows with identical sparsity pattern (diagonal
    included) share a group. Each row's column set is hashed as a sum of
    random 64-bit keys (wrapping), so equal sets give equal hashes. A collision
    between different sets (probability ~ n^2 / 2^64) is checked for by the
    row lengths and the smallest and largest columns; one that passed even
    those would only worsen the ordering, never the solution (any permutation
    factorizes the same matrix)."""
    n = S.shape[0]
    keys = np.random.default_rng(seed).integers(0, 2**63, size=n, dtype=np.int64).view(np.uint64)
    with np.errstate(over="ignore"):
        h = np.add.reduceat(keys[S.indices], S.indptr[:-1]) if S.nnz else np.zeros(n, np.uint64)
    lengths = np.diff(S.indptr)
    first, last = S.indices[S.indptr[:-1]], S.indices[S.indptr[1:] - 1]
    _, group = np.unique(h, return_inverse=True)
    for attr in (lengths, first, last):
        ref = np.zeros(group.max() + 1, attr.dtype)
        ref[group] = attr
        if np.any(ref[group] != attr):
            # a hash collision: fall back to one group per row (always correct)
            return np.arange(n)
    return group.ravel()


def nested_dissection(A: sp.spmatrix) -> np.ndarray:
    """Fill-reducing permutation of the symmetric matrix A (or one of its
    triangles): ``perm[k]`` is the original row placed k-th, the convention
    PARDISO's user permutation (iparm(5) = 1) takes. Needs pymetis."""
    import pymetis
    S = symmetric_pattern(A)
    group = supervariables(S)
    n_groups = group.max() + 1
    size = np.bincount(group, minlength=n_groups)
    # quotient graph: group g adjacent to h when any row of g has a column of h
    R = sp.csr_matrix((np.ones(len(group), np.int8), (group, np.arange(len(group)))),
                      shape=(n_groups, len(group)))
    first_row = np.zeros(n_groups, np.int64)
    first_row[group[::-1]] = np.arange(len(group))[::-1]  # one representative row per group
    Q = (S[first_row] @ R.T).tocsr()  # identical rows: one suffices
    Q.setdiag(0)
    Q.eliminate_zeros()
    Q.sort_indices()
    if Q.nnz == 0:
        return np.argsort(group, kind="stable")
    order, _ = pymetis.nested_dissection(
        adjacency=pymetis.CSRAdjacency(Q.indptr.astype(np.int32), Q.indices.astype(np.int32)),
        vweights=size.astype(np.int32))
    rank = np.empty(n_groups, np.int64)
    rank[np.asarray(order)] = np.arange(n_groups)
    return np.argsort(rank[group], kind="stable")
