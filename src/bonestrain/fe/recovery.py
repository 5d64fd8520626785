"""Strain and stress recovery: principal values, max shear, von Mises, energy, and
nodal averaging for surface sites."""
from __future__ import annotations

from ..core.errors import InputError
import numpy as np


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


def principal_values(e: np.ndarray) -> np.ndarray:
    """Principal strains (..., 3), descending, of engineering Voigt strains
    (..., 6) in closed form (Smith 1961, Comm ACM 4:168, trigonometric solution
    of the characteristic cubic): ~20x faster than ``np.linalg.eigh`` on
    millions of tensors (every node of every frame); absolute error ~1e-15 of
    the tensor's magnitude, except where two values nearly coincide (then ~1e-8
    of it)."""
    xx, yy, zz = e[..., 0], e[..., 1], e[..., 2]
    yz, xz, xy = 0.5 * e[..., 3], 0.5 * e[..., 4], 0.5 * e[..., 5]
    q = (xx + yy + zz) / 3
    p1 = yz * yz + xz * xz + xy * xy
    a, b, c = xx - q, yy - q, zz - q
    p = np.sqrt((a * a + b * b + c * c + 2 * p1) / 6)
    with np.errstate(divide="ignore", invalid="ignore"):
        ip = np.where(p > 0, 1 / p, 0.0)
        a, b, c, yz_, xz_, xy_ = a * ip, b * ip, c * ip, yz * ip, xz * ip, xy * ip
        r = 0.5 * (a * (b * c - yz_ * yz_) - xy_ * (xy_ * c - yz_ * xz_) + xz_ * (xy_ * yz_ - b * xz_))
    phi = np.arccos(np.clip(r, -1, 1)) / 3
    e1 = q + 2 * p * np.cos(phi)
    e3 = q + 2 * p * np.cos(phi + 2 * np.pi / 3)
    return np.stack([e1, 3 * q - e1 - e3, e3], axis=-1)


def von_mises(s: np.ndarray) -> np.ndarray:
    """Von Mises stress of Voigt stresses (..., 6)."""
    sx, sy, sz, syz, sxz, sxy = np.moveaxis(s, -1, 0)
    return np.sqrt(0.5 * ((sx - sy) ** 2 + (sy - sz) ** 2 + (sz - sx) ** 2)
                   + 3 * (syz ** 2 + sxz ** 2 + sxy ** 2))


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


def _node_gradient_operators(points: np.ndarray, cells: np.ndarray):
    """Shape-function gradients of each element at its own nodes, arranged as
    (m, n_e * 3, n_e): row (j, d) holds dN_i/dx_d at node j, and element
    volumes (m,)."""
    from .assembly import shape_gradients
    from .elements import element_for
    el = element_for(cells)
    dNdx, _ = shape_gradients(points, cells, el, el.ref_nodes)  # (m, j, i, d)
    _, det = shape_gradients(points, cells, el, el.quad_points)
    m, ne = cells.shape
    return np.ascontiguousarray(dNdx.transpose(0, 1, 3, 2)).reshape(m, ne * 3, ne), det @ el.quad_weights


def _node_strains(points: np.ndarray, cells: np.ndarray, Ue: np.ndarray):
    """Engineering Voigt strains of each element at its own nodes, laid out
    node-slot-major (n_e, c, 6, k) (so no large transposes are needed), from
    nodal displacements Ue (n_e, c, 3, k) (slot-major too: ``U[cells.T]``), and
    element volumes (c,).

    Straight-sided elements (tet4, tet10 with mid-edge nodes at the edge
    midpoints: constant Jacobian) take the fast path: the natural-coordinate
    gradients du/dxi at every node are one BLAS product with the reference
    element's matrix, shared by all elements, then du_a/dx_d = sum_xi
    (J^-1)_{d xi} du_a/dxi elementwise. Curved elements use each node's own
    Jacobian."""
    from .assembly import det_inv3, shape_gradients
    from .elements import element_for
    el = element_for(cells)
    c, ne = cells.shape
    k = Ue.shape[-1]
    _, dN = el.shape(el.ref_nodes)  # (j, i, xi)
    X = points[cells]  # (c, i, 3)
    J = np.matmul(dN.transpose(0, 2, 1)[None], X[:, None])  # (c, j, xi, x): J_ij = dx_j / dxi_i
    det, invJ = det_inv3(J)
    if (det <= 0).any():
        from ..core.errors import GeometryError
        bad = np.flatnonzero((det <= 0).any(axis=1))
        raise GeometryError(f"{len(bad)} inverted or degenerate {el.name} elements "
                            f"(first: element {bad[0]}, min det J {det.min():.3e})")
    _, detq = shape_gradients(points, cells, el, el.quad_points)
    vol = detq @ el.quad_weights
    eps = np.empty((ne, c, 6, k))
    straight = np.abs(J - J[:, :1]).max(initial=0.0) <= 1e-10 * np.abs(J).max(initial=1.0)
    # a straight-sided element's strain is linear: at a mid-edge node it is the
    # mean of the two corner values, so only the corners are computed
    nj = 4 if (straight and el.name == "tet10") else ne
    if straight:
        R = dN[:nj].transpose(0, 2, 1).reshape(nj * 3, ne)  # rows (node slot j, xi)
        Hxi = (R @ Ue.reshape(ne, -1)).reshape(nj, 3, c, 3, k)  # [j, xi, e, a, k]
        M = invJ[:, 0][None, :, :, :, None]  # (1, e, d, xi, 1): dN/dx_d = sum_xi M[d, xi] dN/dxi

        def grad(d, a):  # du_a/dx_d at every node slot: (j, e, k)
            return (M[:, :, d, 0] * Hxi[:, 0, :, a] + M[:, :, d, 1] * Hxi[:, 1, :, a]
                    + M[:, :, d, 2] * Hxi[:, 2, :, a])
    else:
        dNdx = np.matmul(dN[None], invJ.transpose(0, 1, 3, 2))  # (c, j, i, d)
        G = np.ascontiguousarray(dNdx.transpose(0, 1, 3, 2)).reshape(c, ne * 3, ne)
        H = np.matmul(G, Ue.transpose(1, 0, 2, 3).reshape(c, ne, 3 * k)).reshape(c, ne, 3, 3, k)  # [e, j, d, a, k]

        def grad(d, a):
            return H[:, :, d, a].transpose(1, 0, 2)
    e_ = eps[:nj]
    e_[:, :, 0], e_[:, :, 1], e_[:, :, 2] = grad(0, 0), grad(1, 1), grad(2, 2)
    e_[:, :, 3] = grad(2, 1) + grad(1, 2)  # gamma_yz = dv/dz + dw/dy
    e_[:, :, 4] = grad(2, 0) + grad(0, 2)  # gamma_xz = du/dz + dw/dx
    e_[:, :, 5] = grad(1, 0) + grad(0, 1)  # gamma_xy = du/dy + dv/dx
    if nj < ne:  # tet10 mid-edge slots, VTK edge order
        from .elements import TET10_EDGES
        eps[4:] = 0.5 * (eps[TET10_EDGES[:, 0]] + eps[TET10_EDGES[:, 1]])
    return eps, vol


def nodal_fields(points: np.ndarray, cells: np.ndarray, U: np.ndarray, D: np.ndarray | None = None, *,
                 chunk: int | None = None):
    """Nodal strains (n_nodes, 6[, k]) and, with ``D`` ((6, 6) or per element
    (m, 6, 6)), nodal stresses of the same shape (else None).

    Each element's strain is evaluated *at its own nodes* with its own shape
    functions (tet4: the constant strain; tet10: the linear strain field, so the
    mid-edge nodes get the strain at the mid-edge natural points, not zero), the
    stress there is D_e eps, and both are averaged over the elements sharing the
    node, weighted by element volume (the standard nodal averaging of
    post-processors, Zienkiewicz & Zhu 1992, IJNME 33:1331, section 2). A node
    used by no element gets zeros. Work goes in element chunks so that the
    gathered (chunk, n_e, 6, k) strains stay near 64 MB.
    """
    import scipy.sparse as sp
    cells = np.asarray(cells)
    m, ne = cells.shape
    n = len(points)
    single = U.ndim == 1
    Uk = U[:, None] if single else U
    k = Uk.shape[1]
    if chunk is None:
        chunk = int(max(256, min(20_000, 8e6 / (ne * 6 * k))))
    Uk = Uk.reshape(n, 3, k)
    eps_sum = np.zeros((n, 6 * k))
    wsum = np.zeros(n)
    D = None if D is None else np.asarray(D, float)
    if D is not None and D.ndim == 3 and len(D) == 1:
        D = D[0]  # one material for every element
    if D is not None and D.ndim == 3 and len(D) != m:
        raise InputError(f"D has {len(D)} matrices for {m} elements")
    if D is not None and D.ndim == 3 and np.array_equal(D.min(axis=0), D.max(axis=0)):
        D = D[0]  # homogeneous material given per element
    # one material: the average of D eps is D times the average of eps
    homogeneous = D is not None and D.ndim == 2
    sig_sum = np.zeros((n, 6 * k)) if D is not None and not homogeneous else None
    for s in range(0, m, chunk):
        sl = slice(s, min(m, s + chunk))
        c = cells[sl]
        eps, vol = _node_strains(points, c, Uk[c.T])  # (ne, c, 6, k): node-slot major
        # volume-weighted scatter onto nodes as one sparse product (no np.add.at);
        # columns in the same slot-major order as eps
        # (rows: only the chunk's nodes, so no (n_nodes, 6k) temporary per chunk)
        rows, local = np.unique(c.T.ravel(), return_inverse=True)
        S = sp.csr_matrix((np.tile(vol, ne), (local.ravel(), np.arange(c.size))), shape=(len(rows), c.size))
        eps_sum[rows] += S @ eps.reshape(c.size, 6 * k)
        wsum += np.bincount(c.ravel(), weights=np.repeat(vol, ne), minlength=n)
        if D is not None and not homogeneous:
            Dc = D[sl][None]  # (6,6) or (1,c,6,6), eps slot-major
            sig = np.matmul(Dc, eps)
            sig_sum[rows] += S @ sig.reshape(c.size, 6 * k)
    wsum[wsum == 0] = 1.0
    eps_n = (eps_sum / wsum[:, None]).reshape(n, 6, k)
    if D is None:
        sig_n = None
    elif homogeneous:
        sig_n = np.einsum("ij,njk->nik", D, eps_n)
    else:
        sig_n = (sig_sum / wsum[:, None]).reshape(n, 6, k)
    if single:
        eps_n = eps_n[..., 0]
        sig_n = None if sig_n is None else sig_n[..., 0]
    return eps_n, sig_n


def nodal_strains(points: np.ndarray, cells: np.ndarray, U: np.ndarray, *, chunk: int | None = None) -> np.ndarray:
    """Engineering Voigt strains (n_nodes, 6[, k]) at every node (corner and
    mid-edge) for displacement vector(s) U (3 n_nodes[, k]): each element's
    strain at its own nodes, volume-weighted average over the elements sharing
    the node (see :func:`nodal_fields`). Exact for a field the element space
    reproduces: uniform strain on tet4, linear strain (quadratic displacement)
    on straight-sided tet10."""
    return nodal_fields(points, cells, U, chunk=chunk)[0]


def voigt_to_tensor9(e: np.ndarray) -> np.ndarray:
    """Engineering Voigt strains (..., 6) -> full tensor components (..., 9),
    row-major (xx xy xz yx yy yz zx zy zz), tensor (not engineering) shears:
    the one 9-component layout that VTK and XDMF ("Tensor") read alike."""
    return voigt_to_tensor(e).reshape(e.shape[:-1] + (9,))


#: XDMF's "Tensor6" (a symmetric tensor): xx, xy, xz, yy, yz, zz, taken from the
#: row-major 9 components of :func:`voigt_to_tensor9` (xx xy xz yx yy yz zx zy zz)
TENSOR6_OF_TENSOR9 = (0, 1, 2, 4, 5, 8)


def tensor9_to_tensor6(t9: np.ndarray) -> np.ndarray:
    """Symmetric tensor components (..., 9) -> XDMF Tensor6 (..., 6): two thirds
    of the bytes, the same tensor (ParaView reads either)."""
    return np.ascontiguousarray(np.asarray(t9)[..., TENSOR6_OF_TENSOR9])


def tensor6_to_tensor9(t6: np.ndarray) -> np.ndarray:
    """The inverse of :func:`tensor9_to_tensor6`."""
    t6 = np.asarray(t6)
    xx, xy, xz, yy, yz, zz = np.moveaxis(t6, -1, 0)
    return np.stack([xx, xy, xz, xy, yy, yz, xz, yz, zz], axis=-1)


def point_fields_at(points: np.ndarray, cells: np.ndarray, u: np.ndarray, D: np.ndarray | None = None, *,
                    chunk: int | None = None) -> dict[str, np.ndarray]:
    """Nodal fields for viewers (mesh.vtu, the XDMF time series) of displacement
    vector(s) ``u`` (3n,) or (3n, k):

    - ``displacement_m`` (n, 3)
    - ``strain`` (n, 9): the strain tensor, row-major, tensor shear components
      (see :func:`voigt_to_tensor9`), dimensionless
    - ``e_max_principal_ue``, ``e_min_principal_ue``, ``gamma_max_ue`` (n,):
      principal strains and max shear strain (e1 - e3) of the nodal strain, in
      microstrain
    - ``von_mises_Pa`` (n,): with ``D``, von Mises stress of the nodal stress

    Nodal values as in :func:`nodal_fields` (strain at each element's nodes,
    volume-weighted average). With u (3n, k) every array gets a leading frame
    axis: (k, n, ...)."""
    u = np.asarray(u, float)
    eps, sig = nodal_fields(points, cells, u, D, chunk=chunk)
    return viewer_fields(u, eps, sig, len(points))


def viewer_fields(u: np.ndarray, eps: np.ndarray, sig: np.ndarray | None, n: int) -> dict[str, np.ndarray]:
    """The fields of :func:`point_fields_at` from the displacements ``u`` (3n[, k])
    of ``n`` nodes and their nodal strains and stresses (n, 6[, k])."""
    if u.ndim == 2:  # (n, 6, k) -> (k, n, 6)
        eps = np.moveaxis(eps, -1, 0)
        sig = None if sig is None else np.moveaxis(sig, -1, 0)
        disp = u.T.reshape(u.shape[1], n, 3)
    else:
        disp = u.reshape(n, 3)
    pv = principal_values(eps)
    out = {"displacement_m": disp, "strain": voigt_to_tensor9(eps),
           "e_max_principal_ue": pv[..., 0] * 1e6,
           "e_min_principal_ue": pv[..., 2] * 1e6,
           "gamma_max_ue": (pv[..., 0] - pv[..., 2]) * 1e6}
    if sig is not None:
        out["von_mises_Pa"] = von_mises(sig)
    return out


def nodal_average_operators(points: np.ndarray, cells: np.ndarray, nodes: np.ndarray, D: np.ndarray | None = None):
    """The nodal strains (and, with ``D``, stresses) of :func:`nodal_fields` at
    ``nodes`` as sparse operators on the displacements: (S_eps, S_sig), each
    (6 len(nodes), 3 n_points), rows 6 k .. 6 k + 5 for ``nodes[k]`` (S_sig
    None without D).

    The same average: each element containing the node contributes its own
    strain at that node (its shape-function gradients there, :func:`shape_gradients`
    at the reference node), weighted by its volume. Built once, every frame
    is then one sparse product (superposition: a field series is S @ (U C)),
    and only the elements that contain the nodes are visited: the outer
    surface's corner nodes of the demo take 60k (element, node) pairs instead
    of every element at all ten of its nodes per frame."""
    import scipy.sparse as sp

    from .assembly import shape_gradients
    from .elements import element_for
    cells = np.asarray(cells)
    nodes = np.asarray(nodes, dtype=np.int64)
    n = len(points)
    pos = np.full(n, -1, dtype=np.int64)
    pos[nodes] = np.arange(len(nodes))
    hit = pos[cells] >= 0
    elems = np.flatnonzero(hit.any(axis=1))
    c = cells[elems]
    el = element_for(c)
    dNdx, _ = shape_gradients(points, c, el, el.ref_nodes)  # (m, node slot j, shape fn i, d)
    _, det = shape_gradients(points, c, el, el.quad_points)
    vol = det @ el.quad_weights
    e_loc, slot = np.nonzero(hit[elems])  # the (element, node slot) pairs at the nodes
    G = dNdx[e_loc, slot]  # (p, i, d): dN_i/dx_d at the pair's node
    p, ne = G.shape[:2]
    B = np.zeros((p, 6, ne, 3))  # engineering Voigt xx yy zz yz xz xy
    for k, (a, d) in enumerate(((0, 0), (1, 1), (2, 2))):
        B[:, k, :, a] = G[..., d]
    for k, (a, b) in zip((3, 4, 5), ((1, 2), (0, 2), (0, 1))):  # gamma_ab = du_a/dx_b + du_b/dx_a
        B[:, k, :, a] = G[..., b]
        B[:, k, :, b] = G[..., a]
    node = pos[c[e_loc, slot]]
    w = vol[e_loc]
    w = w / np.bincount(node, weights=w, minlength=len(nodes))[node]
    # summed as (6 x 3) blocks of (node, mesh node) pairs, as the stiffness is
    # (assembly.scatter_blocks): one sort of the pairs' keys instead of one of
    # every scalar entry (the scalar COO -> CSR took 0.5 s of each 0.7 s call)
    keys, slot_of = np.unique((node[:, None] * n + c[e_loc]).ravel(), return_inverse=True)
    indptr = np.r_[0, np.cumsum(np.bincount(keys // n, minlength=len(nodes)))]

    def summed(W: np.ndarray) -> sp.csr_matrix:  # (p, 6, ne, 3) weighted pieces -> CSR
        blocks = np.empty((len(keys), 6, 3))
        for r in range(6):
            for d in range(3):
                blocks[:, r, d] = np.bincount(slot_of, weights=W[:, r, :, d].ravel(), minlength=len(keys))
        S = sp.bsr_matrix((blocks, keys % n, indptr), shape=(6 * len(nodes), 3 * n)).tocsr()
        S.eliminate_zeros()  # a strain row's block has zeros where its DOF does not enter
        return S

    S_eps = summed(w[:, None, None, None] * B)
    S_sig = None
    if D is not None:
        D = np.asarray(D, float)
        D = D[0] if D.ndim == 3 and len(D) == 1 else D  # one material given as a stack of one
        De = D[elems][e_loc] if D.ndim == 3 else D[None]
        DB = np.matmul(De, B.reshape(p, 6, ne * 3)).reshape(B.shape)
        S_sig = summed(w[:, None, None, None] * DB)
    return S_eps, S_sig
