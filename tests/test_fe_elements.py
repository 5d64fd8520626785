"""FE engine: patch tests, analytic tube, superposition, equilibrium, singularity."""
import numpy as np
import pytest

from bonestrain.core.errors import SingularModelError
from bonestrain.fe.assembly import element_strains, element_volumes, mass_matrix, stiffness_matrix
from bonestrain.fe.couplings import rbe3_distribution, rbe3_load_matrix
from bonestrain.fe.materials import isotropic_D, orthotropic_D, strain_rotation
from bonestrain.fe.recovery import principal, strain_measures
from bonestrain.fe.static import StaticModel, resultant, rigid_body_modes
from bonestrain.mesh.primitives import box_mesh, tube_mesh

E, NU = 17e9, 0.3


def _hex_block(n=3, L=1.0):
    g = np.linspace(0, L, n + 1)
    X, Y, Z = np.meshgrid(g, g, g, indexing="ij")
    pts = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])
    idx = np.arange(len(pts)).reshape(n + 1, n + 1, n + 1)
    cells = []
    for i in range(n):
        for j in range(n):
            for k in range(n):
                c = [idx[i, j, k], idx[i + 1, j, k], idx[i + 1, j + 1, k], idx[i, j + 1, k],
                     idx[i, j, k + 1], idx[i + 1, j, k + 1], idx[i + 1, j + 1, k + 1], idx[i, j + 1, k + 1]]
                cells.append(c)
    rng = np.random.default_rng(3)
    interior = np.all((pts > 1e-9) & (pts < L - 1e-9), axis=1)
    pts[interior] += rng.uniform(-0.08, 0.08, (interior.sum(), 3)) * L / n  # distorted elements
    return pts, np.array(cells)


@pytest.fixture(scope="module", params=["tet4", "tet10", "hex8"])
def patch_mesh(request):
    if request.param == "hex8":
        return _hex_block()
    m = box_mesh(1.0, 1.0, 1.0, 0.3, order=1 if request.param == "tet4" else 2)
    return m.points, m.cells


def test_patch_uniform_strain_reproduced(patch_mesh):
    """Displacement patch test: prescribe a linear field on the boundary, solve,
    recover it exactly inside (every element, every strain component)."""
    pts, cells = patch_mesh
    eps0 = np.array([1e-3, -4e-4, 2e-4, 3e-4, -5e-4, 6e-4])  # xx yy zz yz xz xy (engineering)
    G = np.array([[eps0[0], eps0[5] / 2, eps0[4] / 2],
                  [eps0[5] / 2, eps0[1], eps0[3] / 2],
                  [eps0[4] / 2, eps0[3] / 2, eps0[2]]])
    u_exact = pts @ G.T
    K = stiffness_matrix(pts, cells, isotropic_D(np.full(len(cells), E), NU))
    on_boundary = np.any((pts < 1e-9) | (pts > 1 - 1e-9), axis=1)
    fixed = (3 * np.flatnonzero(on_boundary)[:, None] + np.arange(3)).ravel()
    free = np.setdiff1d(np.arange(3 * len(pts)), fixed)
    u = u_exact.ravel().copy()
    rhs = -K[free][:, fixed] @ u[fixed]
    import scipy.sparse.linalg as spla
    u[free] = spla.spsolve(K[free][:, free].tocsc(), rhs)
    assert np.abs(u - u_exact.ravel()).max() < 1e-10
    eps = element_strains(pts, cells, u)
    assert np.abs(eps - eps0).max() < 1e-10
    # and the interior nodes are in equilibrium: K u has zero force there
    assert np.abs((K @ u)[free]).max() < 1e-6 * np.abs(K @ u).max()


def test_volume_and_mass_exact(patch_mesh):
    pts, cells = patch_mesh
    assert element_volumes(pts, cells).sum() == pytest.approx(1.0, rel=1e-12)
    M = mass_matrix(pts, cells, 1900.0)
    R = rigid_body_modes(pts)
    # translational mass = rho * V in each direction
    assert R[:, 0] @ (M @ R[:, 0]) == pytest.approx(1900.0, rel=1e-12)


def test_rigid_body_modes_are_stress_free():
    m = box_mesh(1.0, 0.5, 0.3, 0.15, order=2)
    K = stiffness_matrix(m.points, m.cells, isotropic_D(np.full(len(m.cells), E), NU))
    R = rigid_body_modes(m.points)
    assert np.abs(K @ R).max() < 1e-6 * abs(K).max()


def test_orthotropic_isotropic_limit_and_rotation():
    D_iso = isotropic_D([E], NU)[0]
    G = E / (2 * (1 + NU))
    D_orth = orthotropic_D(E, E, E, G, G, G, NU, NU, NU)[0]
    assert np.allclose(D_orth, D_iso, rtol=1e-10, atol=1e-3)
    # a rotated isotropic material is the same material
    th = 0.7
    R = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
    assert np.allclose(orthotropic_D(E, E, E, G, G, G, NU, NU, NU, rotation=R[None])[0], D_iso,
                       rtol=1e-10, atol=1e-3)
    # strain rotation agrees with the tensor rule eps_g = R eps_l R^T
    e = np.array([1., 2, 3, 4, 5, 6]) * 1e-4
    from bonestrain.fe.recovery import voigt_to_tensor
    Eg = R @ voigt_to_tensor(e) @ R.T
    eg = strain_rotation(R[None])[0] @ e
    assert np.allclose(voigt_to_tensor(eg), Eg, atol=1e-15)


def test_principal_strains():
    e = np.array([1e-3, 2e-4, -5e-4, 0, 0, 0])
    assert np.allclose(principal(e), [1e-3, 2e-4, -5e-4])
    m = strain_measures(np.array([0, 0, 0, 0, 0, 2e-3]))  # pure shear gamma_xy
    assert m["e_max_principal"] == pytest.approx(1e-3) and m["gamma_max"] == pytest.approx(2e-3)


# --- hollow tube against beam theory -----------------------------------------
RO, RI, L = 0.015, 0.010, 0.2


@pytest.fixture(scope="module")
def tube():
    m = tube_mesh(RO, RI, L, 0.003, order=2)
    K = stiffness_matrix(m.points, m.cells, isotropic_D(np.full(len(m.cells), E), NU))
    z = m.points[:, 2]
    base, tip = np.flatnonzero(z < 1e-9), np.flatnonzero(z > L - 1e-9)
    sm = StaticModel.build(K, m.points, (3 * base[:, None] + np.arange(3)).ravel())
    F = rbe3_load_matrix(m.points, tip, [0, 0, L])
    P, T = 1000.0, 100.0
    loads = np.column_stack([F[:, 0] * P, F[:, 2] * P, F[:, 5] * T])  # shear x, axial z, torque z
    return m, K, sm, loads, sol_cache(sm, loads), base, tip, P, T


def sol_cache(sm, loads):
    return sm.solve(loads)


def _section_fit(m, eps, z0, width=0.01):
    cent = m.points[m.cells[:, :4]].mean(axis=1)
    sel = np.abs(cent[:, 2] - z0) < width
    return cent[sel], eps[sel]


@pytest.mark.slow
def test_tube_axial_bending_torsion_vs_beam_theory(tube):
    m, K, sm, loads, sol, base, tip, P, T = tube
    A = np.pi * (RO ** 2 - RI ** 2)
    I = np.pi / 4 * (RO ** 4 - RI ** 4)
    J = 2 * I
    G = E / (2 * (1 + NU))
    eps = element_strains(m.points, m.cells, sol.U)
    c, e = _section_fit(m, eps, L / 2)
    # axial: eps_zz = N / (E A)
    assert e[:, 2, 1].mean() == pytest.approx(P / (E * A), rel=0.01)
    # bending: eps_zz = -M x / (E I), M = P (L - z); least-squares slope in x
    Xd = np.column_stack([np.ones(len(c)), c[:, 0], c[:, 1], c[:, 2] - L / 2])
    coef = np.linalg.lstsq(Xd, e[:, 2, 0], rcond=None)[0]
    assert -coef[1] == pytest.approx(P * (L / 2) / (E * I), rel=0.01)
    # torsion: twist rate between 0.3 L and 0.7 L equals T / (G J)
    def twist(z0):
        nodes = np.flatnonzero(np.abs(m.points[:, 2] - z0) < 1e-3)
        r = m.points[nodes, :2]
        u = sol.U[3 * nodes[:, None] + np.arange(2), 2]
        return np.mean((r[:, 0] * u[:, 1] - r[:, 1] * u[:, 0]) / (r ** 2).sum(1))
    nodes_a = np.abs(m.points[:, 2] - 0.3 * L) < 1e-3
    assert nodes_a.sum() > 10
    rate = (twist(0.7 * L) - twist(0.3 * L)) / (0.4 * L)
    assert rate == pytest.approx(T / (G * J), rel=0.01)


@pytest.mark.slow
def test_superposition_equals_direct_solve(tube):
    m, K, sm, loads, sol, *_ = tube
    c = np.random.default_rng(0).normal(size=loads.shape[1])
    direct = sm.solve(loads @ c)
    assert np.allclose(sol.U @ c, direct.U, rtol=1e-9, atol=1e-14)


@pytest.mark.slow
def test_reactions_balance_applied_loads(tube):
    m, K, sm, loads, sol, base, tip, P, T = tube
    Ra = resultant(m.points, loads)
    Rr = resultant(m.points, sol.reactions)
    scale = np.abs(Ra).max()
    assert np.abs(Ra + Rr).max() < 1e-8 * scale


def test_many_cases_in_wide_blocks_and_the_residual_probe():
    """Issue 22: the load cases are solved in calls as wide as the block budget
    allows, and the residual is judged on random combinations of the cases;
    each case's own residual is at least as small as they say, and a case whose
    solution is spoiled shows in the combinations and is refined case by case."""
    from bonestrain.fe import static as fs
    m = tube_mesh(RO, RI, L, 0.006, order=1)
    K = stiffness_matrix(m.points, m.cells, isotropic_D(np.full(len(m.cells), E), NU))
    z = m.points[:, 2]
    base = np.flatnonzero(z < 1e-9)
    sm = StaticModel.build(K, m.points, (3 * base[:, None] + np.arange(3)).ravel())
    rng = np.random.default_rng(1)
    F = np.zeros((K.shape[0], 40))
    for j in range(40):  # point loads of scales 1e-3..1e3 N on random nodes
        F[3 * rng.integers(len(m.points)) + rng.integers(3), j] = 10.0 ** rng.uniform(-3, 3)
    F[sm.fixed_dofs] = 0.0
    sol = sm.solve(F)
    assert sol.timings["residual_check"].startswith(f"{fs.RESIDUAL_PROBES} random")
    fr = sm.free_dofs
    own = np.abs((K @ sol.U - F)[fr]).max(axis=0) / np.abs(F).max(axis=0)
    assert own.max() < 1e-9 and sol.timings["max_relative_residual"] < 1e-9
    # the same cases one at a time: the same answer
    ref = np.column_stack([sm.solve(F[:, j]).U for j in range(0, 40, 13)])
    assert np.abs(sol.U[:, ::13] - ref).max() <= 1e-9 * np.abs(ref).max()
    # a spoiled case (its displacement off by 1e-4 of its size) fails the probe
    U = sol.U.copy()
    U[fr, 7] *= 1 + 1e-4
    rel, exact = fs.residual_probe(K, U, F, fr)
    assert not exact and rel > 1e-6
    refined, worst = sm._refine(U, F)
    assert refined == 1 and worst < 1e-9
    assert np.abs(U - sol.U).max() <= 1e-9 * np.abs(sol.U).max()


def test_solve_and_release_gives_the_same_answer_and_frees_the_factor():
    """Issue 22: a model solved once frees its factor before the reactions are
    formed (the unit solve's peak memory); the displacements and reactions are
    those of a model that keeps it, and a later solve says it was released."""
    from bonestrain.fe.solvers import SolverError
    m = tube_mesh(RO, RI, L, 0.008, order=1)
    K = stiffness_matrix(m.points, m.cells, isotropic_D(np.full(len(m.cells), E), NU))
    base = np.flatnonzero(m.points[:, 2] < 1e-9)
    fixed = (3 * base[:, None] + np.arange(3)).ravel()
    F = np.zeros((K.shape[0], 3))
    top = np.flatnonzero(m.points[:, 2] > L - 1e-9)
    F[3 * top + 2, 0], F[3 * top, 1], F[3 * top + 1, 2] = -1.0, 0.5, 0.25
    kept = StaticModel.build(K, m.points, fixed).solve(F)
    sm = StaticModel.build(K, m.points, fixed)
    once = sm.solve(F, release=True)
    assert np.array_equal(once.U, kept.U) and np.array_equal(once.reactions, kept.reactions)
    # the reactions balance the load: each case's applied force comes back at the supports
    assert np.allclose(once.reactions.reshape(-1, 3, 3).sum(axis=0), -F.reshape(-1, 3, 3).sum(axis=0), atol=1e-9)
    with pytest.raises(SolverError, match="released"):
        sm.factor.solve(F[sm.free_dofs, 0])


def test_assembly_in_chunks_equals_one_chunk(monkeypatch):
    """Issue 22: the element matrices are formed in chunks of CHUNK_BYTES (the
    assembly's peak memory); any chunking gives the same matrix to round-off."""
    from bonestrain.fe import assembly
    m = tube_mesh(RO, RI, L, 0.008, order=2)
    D = isotropic_D(np.random.default_rng(3).uniform(5e9, 20e9, len(m.cells)), NU)
    one = stiffness_matrix(m.points, m.cells, D)
    monkeypatch.setattr(assembly, "CHUNK_BYTES", 8 * 30 ** 2 * 37)  # 37 tet10 per chunk
    assert len(list(assembly._chunks(len(m.cells), 30))) > 3
    many = stiffness_matrix(m.points, m.cells, D)
    assert (one != many).nnz == 0 or abs(one - many).max() <= 1e-13 * abs(one).max()
    assert np.array_equal(one.indices, many.indices) and np.array_equal(one.indptr, many.indptr)


def test_rbe3_resultant_exact_and_no_stiffness():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(9, 3)) * 0.01
    p = np.array([0.02, -0.01, 0.05])
    T = rbe3_distribution(x, p)
    w = rng.normal(size=6)
    f = T @ w
    R = resultant(x, f.ravel(), about=p)
    assert np.allclose(R, w, atol=1e-12)
    # a pure force at the nodes' centroid is shared equally (uniform weights),
    # and a force off the centroid adds exactly the moment of its offset
    c = x.mean(axis=0)
    Tc = rbe3_distribution(x, c)
    assert np.allclose(Tc @ np.array([9.0, 0, 0, 0, 0, 0]), [[1.0, 0, 0]] * 9)
    F = rbe3_load_matrix(x, np.arange(9), p)
    assert np.allclose(resultant(x, F @ w, about=c)[3:], w[3:] + np.cross(p - c, w[:3]))


def test_unconstrained_model_names_free_modes():
    m = box_mesh(1.0, 0.5, 0.3, 0.2)
    K = stiffness_matrix(m.points, m.cells, isotropic_D(np.full(len(m.cells), E), NU))
    with pytest.raises(SingularModelError, match="all six"):
        StaticModel.build(K, m.points, [])
    # fixing one node's x, y, z leaves the three rotations free
    with pytest.raises(SingularModelError, match="3 rigid-body mode"):
        StaticModel.build(K, m.points, [0, 1, 2])
    # fixing z on a whole face leaves x, y translations and rotation about z free
    face = np.flatnonzero(m.points[:, 2] < 1e-9)
    with pytest.raises(SingularModelError, match="translation x") as exc:
        StaticModel.build(K, m.points, 3 * face + 2)
    assert "rotation about z" in str(exc.value)


def test_inverted_element_is_an_error():
    from bonestrain.core.errors import GeometryError
    pts = np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    with pytest.raises(GeometryError, match="inverted"):
        stiffness_matrix(pts, np.array([[0, 2, 1, 3]]), isotropic_D([E], NU))


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["superlu", "amg", "cholmod", "pardiso-ooc"])
def test_other_solver_backends_agree_with_pardiso(backend):
    from bonestrain.fe.solvers import available_backends
    if backend == "cholmod" and "cholmod" not in available_backends():
        pytest.skip("scikit-sparse (CHOLMOD) not installed")
    m = box_mesh(0.02, 0.02, 0.2, 0.004)
    K = stiffness_matrix(m.points, m.cells, isotropic_D(np.full(len(m.cells), E), NU))
    z = m.points[:, 2]
    fixed = (3 * np.flatnonzero(z < 1e-9)[:, None] + np.arange(3)).ravel()
    F = rbe3_load_matrix(m.points, np.flatnonzero(z > 0.2 - 1e-9), [0.01, 0.01, 0.2])[:, [0, 2, 5]]
    ref = StaticModel.build(K, m.points, fixed, backend="pardiso").solve(F).U
    if backend == "superlu":
        with pytest.warns(RuntimeWarning, match="SuperLU"):
            other = StaticModel.build(K, m.points, fixed, backend=backend)
    else:
        other = StaticModel.build(K, m.points, fixed, backend=backend)
    U = other.solve(F).U
    assert np.abs(U - ref).max() < 1e-6 * np.abs(ref).max()
    if backend == "pardiso-ooc":  # the factor's files go with the factorization
        import gc
        import os
        d = other.factor._ooc_dir
        assert os.path.isdir(d)
        del other
        gc.collect()
        assert not os.path.exists(d)


def test_stress_von_mises_and_energy():
    from bonestrain.fe.recovery import stresses, strain_energy_density, von_mises
    D = isotropic_D([E], NU)
    eps = np.array([[1e-3, 0, 0, 0, 0, 0]])  # uniaxial strain
    s = stresses(eps, D)
    lam = E * NU / ((1 + NU) * (1 - 2 * NU))
    mu = E / (2 * (1 + NU))
    assert s[0, 0] == pytest.approx((lam + 2 * mu) * 1e-3) and s[0, 1] == pytest.approx(lam * 1e-3)
    # uniaxial stress state: von Mises equals the axial stress
    assert von_mises(np.array([120e6, 0, 0, 0, 0, 0])) == pytest.approx(120e6)
    # pure shear tau: von Mises = sqrt(3) tau; energy = tau gamma / 2
    gam = 1e-3
    s = stresses(np.array([[0, 0, 0, 0, 0, gam]]), D)
    assert von_mises(s[0]) == pytest.approx(np.sqrt(3) * mu * gam)
    assert strain_energy_density(np.array([[0, 0, 0, 0, 0, gam]]), s)[0] == pytest.approx(0.5 * mu * gam ** 2)


def _hex_beam(nx, ny, nz, L, h):
    gx, gy, gz = np.linspace(0, L, nx + 1), np.linspace(0, h, ny + 1), np.linspace(0, h, nz + 1)
    X, Y, Z = np.meshgrid(gx, gy, gz, indexing="ij")
    pts = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])
    idx = np.arange(len(pts)).reshape(nx + 1, ny + 1, nz + 1)
    i, j, k = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    i, j, k = i.ravel(), j.ravel(), k.ravel()
    cells = np.stack([idx[i, j, k], idx[i + 1, j, k], idx[i + 1, j + 1, k], idx[i, j + 1, k],
                      idx[i, j, k + 1], idx[i + 1, j, k + 1], idx[i + 1, j + 1, k + 1], idx[i, j + 1, k + 1]], 1)
    return pts, cells


def test_hex8_incompatible_modes_pass_patch_and_cure_shear_locking():
    """Voxel (hex8) models: fully integrated bricks lock in bending; with
    incompatible modes the slender-cantilever tip deflection is within 2% of
    beam theory on 2 elements through the depth, and the patch test still holds."""
    pts, cells = _hex_block()
    eps0 = np.array([1e-3, -4e-4, 2e-4, 3e-4, -5e-4, 6e-4])
    G = np.array([[eps0[0], eps0[5] / 2, eps0[4] / 2], [eps0[5] / 2, eps0[1], eps0[3] / 2],
                  [eps0[4] / 2, eps0[3] / 2, eps0[2]]])
    K = stiffness_matrix(pts, cells, isotropic_D(np.full(len(cells), E), NU), incompatible_modes=True)
    bnd = np.any((pts < 1e-9) | (pts > 1 - 1e-9), axis=1)
    fixed = (3 * np.flatnonzero(bnd)[:, None] + np.arange(3)).ravel()
    free = np.setdiff1d(np.arange(3 * len(pts)), fixed)
    u = (pts @ G.T).ravel()
    import scipy.sparse.linalg as spla
    exact = u.copy()
    u[free] = spla.spsolve(K[free][:, free].tocsc(), -K[free][:, fixed] @ u[fixed])
    assert np.abs(u - exact).max() < 1e-10
    L, h, P = 1.0, 0.1, 100.0
    pts, cells = _hex_beam(20, 2, 2, L, h)
    I = h ** 4 / 12
    exact_tip = P * L ** 3 / (3 * E * I) + P * L / (5 / 6 * E / (2 * (1 + NU)) * h * h)
    x = pts[:, 0]
    fixed = (3 * np.flatnonzero(x < 1e-9)[:, None] + np.arange(3)).ravel()
    tip = np.flatnonzero(x > L - 1e-9)
    f = rbe3_load_matrix(pts, tip, [L, h / 2, h / 2])[:, 1] * P
    tips = {}
    for im in (False, True):
        Kb = stiffness_matrix(pts, cells, isotropic_D(np.full(len(cells), E), NU), incompatible_modes=im)
        U = StaticModel.build(Kb, pts, fixed).solve(f).U
        tips[im] = U[3 * tip + 1].mean()
    assert tips[True] == pytest.approx(exact_tip, rel=0.02)
    assert tips[False] < 0.9 * exact_tip  # the locking the modes remove (measured: 13% stiff)


def _tube_errors(h, order):
    m = tube_mesh(RO, RI, L, h, order)
    K = stiffness_matrix(m.points, m.cells, isotropic_D(np.full(len(m.cells), E), NU))
    z = m.points[:, 2]
    base, tip = np.flatnonzero(z < 1e-9), np.flatnonzero(z > L - 1e-9)
    sm = StaticModel.build(K, m.points, (3 * base[:, None] + np.arange(3)).ravel())
    F = rbe3_load_matrix(m.points, tip, [0, 0, L])
    U = sm.solve(np.column_stack([F[:, 0] * 1000, F[:, 5] * 100])).U
    I = np.pi / 4 * (RO ** 4 - RI ** 4)
    G = E / (2 * (1 + NU))
    eps = element_strains(m.points, m.cells, U)
    c, e = _section_fit(m, eps, L / 2)
    Xd = np.column_stack([np.ones(len(c)), c[:, 0], c[:, 1], c[:, 2] - L / 2])
    bend = -np.linalg.lstsq(Xd, e[:, 2, 0], rcond=None)[0][1] / (1000 * L / 2 / (E * I)) - 1
    # twist rate from the mean rotation of the elements' centroids about z
    cent = m.points[m.cells].mean(axis=1)
    dofs = 3 * m.cells
    ux, uy = U[dofs, 1].mean(axis=1), U[dofs + 1, 1].mean(axis=1)
    rot = (cent[:, 0] * uy - cent[:, 1] * ux) / (cent[:, :2] ** 2).sum(axis=1)
    mid = (cent[:, 2] > 0.3 * L) & (cent[:, 2] < 0.7 * L)
    rate = np.polyfit(cent[mid, 2], rot[mid], 1)[0]
    return abs(bend), abs(rate / (100 / (G * 2 * I)) - 1)


@pytest.mark.slow
def test_tube_convergence_order():
    """tet4 strain and twist errors fall with the mesh size (observed order of
    the twist-rate error >= 1 between 4 and 2 mm); tet10 is within 1% at 4 mm."""
    errs = {h: _tube_errors(h, 1) for h in (0.004, 0.0028, 0.002)}
    bend = [errs[h][0] for h in sorted(errs, reverse=True)]
    twist = [errs[h][1] for h in sorted(errs, reverse=True)]
    assert bend[0] > bend[-1] and twist[0] > twist[1] > twist[2]
    order = np.log(twist[0] / twist[2]) / np.log(0.004 / 0.002)
    print(f"tet4 twist-rate errors {twist}, observed order {order:.2f}; bending {bend}")
    assert order >= 1.0
    b10, t10 = _tube_errors(0.004, 2)
    assert b10 < 0.01 and t10 < 0.01


def _clamped_bar_upper(E_el=None):
    """A 20 x 20 x 200 mm tet4 bar clamped at z = 0: mesh, free DOFs and the
    upper triangle of K_ff (what PARDISO factorizes)."""
    from bonestrain.fe.solvers import free_upper
    m = box_mesh(0.02, 0.02, 0.2, 0.004)
    z = m.points[:, 2]
    free = np.setdiff1d(np.arange(3 * len(m.points)),
                        (3 * np.flatnonzero(z < 1e-9)[:, None] + np.arange(3)).ravel())
    E_el = np.full(len(m.cells), E) if E_el is None else E_el
    return m, free, free_upper(stiffness_matrix(m.points, m.cells, isotropic_D(E_el, NU)), free)


@pytest.mark.slow
def test_refactor_same_pattern_equals_fresh_factorization():
    """New material values on the same mesh: PARDISO's numerical phase alone,
    with the old ordering and symbolic analysis, gives the fresh answer."""
    from bonestrain.fe.solvers import factorize
    m, free, A1 = _clamped_bar_upper()
    z = m.points[:, 2]
    F = rbe3_load_matrix(m.points, np.flatnonzero(z > 0.2 - 1e-9), [0.01, 0.01, 0.2])[free][:, [0, 2, 5]]
    E1 = np.full(len(m.cells), E)
    E2 = E * (1 + 0.5 * (m.points[m.cells].mean(axis=1)[:, 2] > 0.1))  # stiffer upper half
    A2 = _clamped_bar_upper(E2)[2]
    f = factorize(A1, "pardiso", upper=True)
    f.refactor(A2)
    fresh = factorize(A2, "pardiso", upper=True).solve(F)
    assert np.abs(f.solve(F) - fresh).max() < 1e-9 * np.abs(fresh).max()
    other = A2[:-3][:, :-3]
    with pytest.raises(ValueError, match="sparsity pattern differs"):
        f.refactor(other)
    # through the static model: its K (reactions, residual check) follows
    fixed = np.setdiff1d(np.arange(3 * len(m.points)), free)
    Kf = stiffness_matrix(m.points, m.cells, isotropic_D(E1, NU))
    sm = StaticModel.build(Kf, m.points, fixed, backend="pardiso")
    sm.refactor(stiffness_matrix(m.points, m.cells, isotropic_D(E2, NU)))
    Ffull = np.zeros((3 * len(m.points), 3))
    Ffull[free] = F
    sol = sm.solve(Ffull)
    assert sol.timings["refined_cases"] == 0 and sol.timings["max_relative_residual"] < 1e-9
    assert np.abs(sol.U[free] - fresh).max() < 1e-9 * np.abs(fresh).max()


@pytest.mark.slow
def test_supervariable_ordering_groups_nodes_and_solves_like_pardisos_own():
    """Nested dissection of the node graph: each node's free DOFs form one
    supervariable and stay contiguous in the permutation; the factorization
    with it solves the same system and holds no more entries than with
    PARDISO's own METIS ordering of the DOF graph."""
    from bonestrain.fe.ordering import nested_dissection, supervariables, symmetric_pattern
    from bonestrain.fe.solvers import factorize, free_upper
    m = tube_mesh(0.012, 0.008, 0.12, 0.0025)
    z = m.points[:, 2]
    fixed_nodes = np.flatnonzero(z < 1e-9)
    # one node with only its x DOF fixed: a supervariable of two DOFs
    partial = np.flatnonzero(np.abs(z - 0.06) < 0.003)[0]
    fixed = np.concatenate([(3 * fixed_nodes[:, None] + np.arange(3)).ravel(), [3 * partial]])
    free = np.setdiff1d(np.arange(3 * len(m.points)), fixed)
    A = free_upper(stiffness_matrix(m.points, m.cells, isotropic_D(np.full(len(m.cells), E), NU)), free)
    group = supervariables(symmetric_pattern(A))
    node = free // 3
    # same group <=> same node
    assert len(np.unique(group)) == len(np.unique(node))
    assert len(np.unique(np.column_stack([group, node]), axis=0)) == len(np.unique(node))
    perm = nested_dissection(A)
    assert np.array_equal(np.sort(perm), np.arange(len(free)))
    runs = np.flatnonzero(np.diff(node[perm]) != 0)  # the node changes only between groups
    assert len(runs) == len(np.unique(node)) - 1
    F = rbe3_load_matrix(m.points, np.flatnonzero(z > 0.12 - 1e-9), [0, 0, 0.12])[free]
    ours, theirs = (factorize(A, "pardiso", upper=True, ordering=o) for o in ("supervariable", "pardiso"))
    assert ours.stats["ordering"] == "supervariable" and theirs.stats["ordering"] == "pardiso"
    x, y = ours.solve(F), theirs.solve(F)
    assert np.abs(x - y).max() < 1e-9 * np.abs(y).max()
    assert ours.stats["factor_nnz"] <= 1.02 * theirs.stats["factor_nnz"]


@pytest.mark.slow
def test_dropped_pardiso_factorization_releases_its_memory():
    """pypardiso keeps MKL's factor until phase -1 is called: a dropped
    Factorization must call it (else a cohort run leaks ~2 GB per 300k-DOF
    model). MKL zeroes its handle ``pt`` when the memory is released."""
    import gc
    from bonestrain.fe.solvers import factorize
    f = factorize(_clamped_bar_upper()[2], "pardiso", upper=True)
    solver = f._impl
    assert solver.pt.any()
    del f
    gc.collect()
    assert not solver.pt.any()


@pytest.mark.slow
def test_pardiso_uses_every_core_after_gmsh_meshed():
    """gmsh's General.NumThreads = 1 lowers the process's OpenMP threads, which
    MKL follows: the factorization must set MKL's threads itself."""
    import ctypes
    from bonestrain.fe.solvers import factorize, solver_threads
    if solver_threads() == 1:
        pytest.skip("one CPU: the test could not fail")
    A = _clamped_bar_upper()[2]  # meshed by gmsh with one thread
    f = factorize(A, "pardiso", upper=True)
    f._impl.libmkl.MKL_Get_Max_Threads.restype = ctypes.c_int
    assert f._impl.libmkl.MKL_Get_Max_Threads() == solver_threads()


def test_a_second_matrix_on_the_same_pattern_reuses_its_ordering():
    """Issue 22: the nested-dissection ordering is computed once per sparsity
    pattern; new values on the same pattern (another material) take it and
    solve as a fresh ordering would, a new pattern gets its own."""
    pytest.importorskip("pymetis")
    pytest.importorskip("pypardiso")
    from bonestrain.fe import solvers
    from bonestrain.fe.solvers import factorize
    m, free, A1 = _clamped_bar_upper()
    E2 = E * (1 + 0.5 * (m.points[m.cells].mean(axis=1)[:, 2] > 0.1))
    A2 = _clamped_bar_upper(E2)[2]
    solvers._ORDERINGS.clear()
    f1 = factorize(A1, "pardiso", upper=True, ordering="supervariable")
    assert len(solvers._ORDERINGS) == 1
    f2 = factorize(A2, "pardiso", upper=True, ordering="supervariable")
    assert len(solvers._ORDERINGS) == 1  # the same pattern: the same entry
    assert np.array_equal(f1._impl.perm, f2._impl.perm)
    b = np.random.default_rng(0).normal(size=(A1.shape[0], 2))
    solvers._ORDERINGS.clear()
    fresh = factorize(A2, "pardiso", upper=True, ordering="supervariable")
    assert np.array_equal(fresh._impl.perm, f2._impl.perm)
    assert np.array_equal(fresh.solve(b), f2.solve(b))
    smaller = A1[:-3][:, :-3]
    factorize(smaller, "pardiso", upper=True, ordering="supervariable")
    assert len(solvers._ORDERINGS) == 2
