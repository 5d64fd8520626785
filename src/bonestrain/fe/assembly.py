"""Vectorised assembly of linear-elastic stiffness and mass matrices.

No Python loop over elements: per quadrature point, the Jacobians, shape-function
gradients and element matrices of a whole chunk of elements are computed with
NumPy broadcasting, then scattered into a CSR matrix in one COO -> CSR pass.
Chunks bound the memory of the (m, 3n, 3n) element-matrix stack.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..core.errors import GeometryError, InputError
from .elements import Element, element_for

CHUNK = 100_000  # elements per chunk at most: 100k tet4 element matrices are 115 MB
#: bytes of one chunk's element-matrix stack (m, 3n, 3n): 100k tet4 or 16k tet10.
#: The stack, its strain-displacement matrices and its sorted copy are the
#: assembly's peak memory; all 37k tet10 of the demo in one chunk took 0.8 GB
#: above the matrix itself (issue 22), three chunks take a third of it
CHUNK_BYTES = 120e6


def shape_gradients(points: np.ndarray, cells: np.ndarray, element: Element, xi: np.ndarray):
    """Physical gradients dN/dx (m, q, n, 3) and Jacobian determinants (m, q) at
    natural points ``xi`` (q, 3). Raises GeometryError on inverted elements."""
    N, dN = element.shape(xi)  # (q, n), (q, n, 3)
    X = points[cells]  # (m, n, 3)
    # J_ij = dx_j / dxi_i, as batched matmuls (einsum does not use BLAS here)
    J = np.matmul(dN.transpose(0, 2, 1)[None], X[:, None])  # (m, q, 3, 3)
    det, invJ = det_inv3(J)
    if (det <= 0).any():
        bad = np.flatnonzero((det <= 0).any(axis=1))
        raise GeometryError(f"{len(bad)} inverted or degenerate {element.name} elements "
                            f"(first: element {bad[0]}, min det J {det.min():.3e})")
    dNdx = np.matmul(dN[None], invJ.transpose(0, 1, 3, 2))  # (m, q, n, 3)
    return dNdx, det


def det_inv3(J: np.ndarray):
    """Determinants and inverses of a stack of 3x3 matrices (..., 3, 3) by
    cofactors: one vectorised pass, several times faster than np.linalg's
    per-matrix LAPACK calls on millions of tiny matrices. Inverses of singular
    matrices are inf/nan; callers check the determinant first."""
    a, b, c = J[..., 0, 0], J[..., 0, 1], J[..., 0, 2]
    d, e, f = J[..., 1, 0], J[..., 1, 1], J[..., 1, 2]
    g, h, i = J[..., 2, 0], J[..., 2, 1], J[..., 2, 2]
    C00, C01, C02 = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * C00 + b * C01 + c * C02
    inv = np.empty_like(J)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = 1.0 / det
        inv[..., 0, 0], inv[..., 1, 0], inv[..., 2, 0] = C00 * r, C01 * r, C02 * r
        inv[..., 0, 1] = (c * h - b * i) * r
        inv[..., 1, 1] = (a * i - c * g) * r
        inv[..., 2, 1] = (b * g - a * h) * r
        inv[..., 0, 2] = (b * f - c * e) * r
        inv[..., 1, 2] = (c * d - a * f) * r
        inv[..., 2, 2] = (a * e - b * d) * r
    return det, inv


def strain_displacement(dNdx: np.ndarray) -> np.ndarray:
    """B matrices (..., 6, 3n) from gradients (..., n, 3); Voigt xx yy zz yz xz xy
    with engineering shear strains."""
    n = dNdx.shape[-2]
    B = np.zeros(dNdx.shape[:-2] + (6, 3 * n))
    dx, dy, dz = dNdx[..., 0], dNdx[..., 1], dNdx[..., 2]
    B[..., 0, 0::3] = dx
    B[..., 1, 1::3] = dy
    B[..., 2, 2::3] = dz
    B[..., 3, 1::3] = dz
    B[..., 3, 2::3] = dy
    B[..., 4, 0::3] = dz
    B[..., 4, 2::3] = dx
    B[..., 5, 0::3] = dy
    B[..., 5, 1::3] = dx
    return B


def element_dofs(cells: np.ndarray) -> np.ndarray:
    return (3 * cells[:, :, None] + np.arange(3)).reshape(len(cells), -1)


def scatter_blocks(cells, blocks_iter, n_dof) -> sp.csr_matrix:
    """Sum element matrices into CSR through 3x3 node blocks: one sort of the
    node-pair keys (n_nodes_per_element^2 per element, 9x fewer than scalar
    entries) gives each block its slot, and the 9 block components are summed
    with ``np.bincount``; then one BSR -> CSR conversion."""
    n = n_dof // 3
    cells = cells.astype(np.int64)
    m, k = cells.shape
    keys = (cells[:, :, None] * n + cells[:, None, :]).ravel()
    order = np.argsort(keys)
    sk = keys[order]
    first = np.r_[True, sk[1:] != sk[:-1]]
    slot = np.empty(len(keys), dtype=np.int64)
    slot[order] = np.cumsum(first) - 1
    ukeys = sk[first]
    del keys, order, sk, first
    acc = np.zeros((3, 3, len(ukeys)))
    for sl, Ke in blocks_iter:
        s = slot[sl.start * k * k: sl.stop * k * k]
        # one contiguous copy into (component i, component j, element, node a,
        # node b): bincount then reads each component sequentially (strided
        # views of the (m, 3n, 3n) stack cost twice the bincounts themselves)
        Kc = np.ascontiguousarray(Ke.reshape(len(Ke), k, 3, k, 3).transpose(2, 4, 0, 1, 3))
        del Ke
        for i in range(3):
            for j in range(3):
                acc[i, j] += np.bincount(s, weights=Kc[i, j].ravel(), minlength=len(ukeys))
    rows, cols = ukeys // n, ukeys % n
    indptr = np.r_[0, np.cumsum(np.bincount(rows, minlength=n))]
    return sp.bsr_matrix((acc.transpose(2, 0, 1), cols, indptr), shape=(n_dof, n_dof)).tocsr()


def _chunks(m: int, dofs_per_element: int):
    """Slices of at most CHUNK elements whose (m, d, d) element matrices fit CHUNK_BYTES."""
    per = int(max(1, min(CHUNK, CHUNK_BYTES // (8 * dofs_per_element ** 2))))
    for s in range(0, m, per):
        yield slice(s, min(m, s + per))


def stiffness_matrix(points: np.ndarray, cells: np.ndarray, D: np.ndarray, *,
                     incompatible_modes: bool = False) -> sp.csr_matrix:
    """Global stiffness K = sum_e sum_q w_q det J B^T D_e B (SI: N/m).

    ``D`` is (m, 6, 6) per element (or (6, 6) for one material).
    ``incompatible_modes`` (hex8 only): Wilson's incompatible bending modes with
    Taylor's correction (see :func:`hex8_incompatible_blocks`), which is how
    voxel (hex8) bone models avoid the shear locking of fully integrated bricks
    in bending, as Abaqus C3D8I does.
    """
    el = element_for(cells)
    D = np.broadcast_to(D, (len(cells), 6, 6))
    if incompatible_modes:
        if el.name != "hex8":
            raise InputError("incompatible modes are defined for hex8 elements only")
        return scatter_blocks(cells, hex8_incompatible_blocks(points, cells, D), 3 * len(points))

    def blocks():
        for sl in _chunks(len(cells), 3 * cells.shape[1]):
            dNdx, det = shape_gradients(points, cells[sl], el, el.quad_points)
            B = strain_displacement(dNdx)  # (m, q, 6, 3n)
            wdet = det * el.quad_weights
            Ke = np.zeros((B.shape[0], B.shape[3], B.shape[3]))
            for q in range(B.shape[1]):  # quadrature points (1 for tet4, 4 for tet10)
                Bq = B[:, q]
                DB = np.matmul(D[sl], Bq)
                Ke += wdet[:, q, None, None] * np.matmul(Bq.transpose(0, 2, 1), DB)
            yield sl, Ke

    return scatter_blocks(cells, blocks(), 3 * len(points))


def hex8_incompatible_modes(points, cells, D):
    """The pieces of hex8 with 3 x 3 incompatible modes P_k = 1 - xi_k^2 (Wilson
    et al. 1973), their gradients taken with the centre Jacobian J0 and scaled
    by det J0 / det J (Taylor, Beresford & Wilson 1976, IJNME 10:1211), which
    makes the element pass the patch test: (Kuu (m, 24, 24), Kua (m, 24, 9),
    Kaa (m, 9, 9), mode_B) with ``mode_B(xi, det_xi)`` the (m, 6, 9) strain of
    the modes at natural point xi. ``D`` (m, 6, 6). Used by the assembly
    (condensed K) and by strain recovery (alpha = -Kaa^-1 Kau u)."""
    from .elements import HEX8
    el = HEX8
    dNdx, det = shape_gradients(points, cells, el, el.quad_points)
    B = strain_displacement(dNdx)  # (m, q, 6, 24)
    _, dN0 = el.shape(np.zeros((1, 3)))
    J0 = np.einsum("ni,enj->eij", dN0[0], points[cells])
    invJ0 = np.linalg.inv(J0)
    det0 = np.linalg.det(J0)

    def mode_B(xi, det_xi):
        dP = np.diag(-2 * np.asarray(xi, float))  # (3 modes, 3 natural derivatives)
        dPdx = np.einsum("eji,ni->enj", invJ0, dP) * (det0 / det_xi)[:, None, None]
        return strain_displacement(dPdx)  # (m, 6, 9)

    m = len(cells)
    Kuu = np.zeros((m, 24, 24))
    Kua = np.zeros((m, 24, 9))
    Kaa = np.zeros((m, 9, 9))
    for q, xi in enumerate(el.quad_points):
        G = mode_B(xi, det[:, q])
        w = (det[:, q] * el.quad_weights[q])[:, None, None]
        Bq = B[:, q]
        DB, DG = np.matmul(D, Bq), np.matmul(D, G)
        Kuu += w * np.matmul(Bq.transpose(0, 2, 1), DB)
        Kua += w * np.matmul(Bq.transpose(0, 2, 1), DG)
        Kaa += w * np.matmul(G.transpose(0, 2, 1), DG)
    return Kuu, Kua, Kaa, mode_B


def hex8_incompatible_blocks(points, cells, D):
    """Condensed element matrices K = K_uu - K_ua K_aa^-1 K_au of
    :func:`hex8_incompatible_modes`, chunk by chunk."""
    for sl in _chunks(len(cells), 24):
        Kuu, Kua, Kaa, _ = hex8_incompatible_modes(points, cells[sl], D[sl])
        yield sl, Kuu - np.matmul(Kua, np.linalg.solve(Kaa, Kua.transpose(0, 2, 1)))


def mass_matrix(points: np.ndarray, cells: np.ndarray, density) -> sp.csr_matrix:
    """Consistent mass matrix, per-element density (kg/m^3). Integrated with a rule
    of degree >= 2 (tet4 uses the tet10 rule) so that it is exact for linear N."""
    from .elements import TET10
    el = element_for(cells)
    qp, qw = (TET10.quad_points, TET10.quad_weights) if el.name == "tet4" else (el.quad_points, el.quad_weights)
    rho = np.broadcast_to(np.asarray(density, float), (len(cells),))
    N, _ = el.shape(qp)

    def blocks():
        for sl in _chunks(len(cells), 3 * cells.shape[1]):
            _, det = shape_gradients(points, cells[sl], el, qp)
            Ms = np.einsum("e,eq,q,qa,qb->eab", rho[sl], det, qw, N, N)  # scalar (n, n)
            n = Ms.shape[1]
            M = np.zeros((len(Ms), 3 * n, 3 * n))
            for d in range(3):
                M[:, d::3, d::3] = Ms
            yield sl, M

    return scatter_blocks(cells, blocks(), 3 * len(points))


def element_volumes(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    el = element_for(cells)
    _, det = shape_gradients(points, cells, el, el.quad_points)
    return det @ el.quad_weights


def centroid_B(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """B matrices (m, 6, 3n) at each element's centroid (exact for tet4)."""
    el = element_for(cells)
    xi = el.ref_nodes[:4].mean(axis=0, keepdims=True) if el.name != "hex8" else np.zeros((1, 3))
    dNdx, _ = shape_gradients(points, cells, el, xi)
    return strain_displacement(dNdx[:, 0])


def element_strains(points: np.ndarray, cells: np.ndarray, U: np.ndarray, B=None, *,
                    dtype=np.float64, chunk: int = 20_000) -> np.ndarray:
    """Centroid strains (m, 6[, k]) for displacement vector(s) U (3n[, k]),
    computed in element chunks so that the gathered U (m, 3n_e, k) never
    exists whole; ``dtype`` float32 halves the stored unit-case responses."""
    dofs = element_dofs(cells)
    if U.ndim == 1:
        B = centroid_B(points, cells) if B is None else B
        return np.einsum("eij,ej->ei", B, U[dofs]).astype(dtype, copy=False)
    out = np.empty((len(cells), 6, U.shape[1]), dtype=dtype)
    for s in range(0, len(cells), chunk):
        sl = slice(s, min(len(cells), s + chunk))
        Bc = centroid_B(points, cells[sl]) if B is None else B[sl]
        out[sl] = np.matmul(Bc, U[dofs[sl]])
    return out
