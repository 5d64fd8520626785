"""RBE2 elimination, springs, inertia relief."""
import numpy as np
import pytest

from bonestrain.fe.assembly import element_strains, mass_matrix, stiffness_matrix
from bonestrain.fe.constraints import RigidSpider, add_springs, eliminate_rbe2, inertia_relief
from bonestrain.fe.couplings import rbe3_load_matrix
from bonestrain.fe.materials import isotropic_D
from bonestrain.fe.static import StaticModel, resultant
from bonestrain.mesh.primitives import box_mesh

E, NU, RHO = 17e9, 0.3, 1900.0
L, W = 0.2, 0.02


@pytest.fixture(scope="module")
def bar():
    m = box_mesh(W, W, L, 0.005, order=2)
    K = stiffness_matrix(m.points, m.cells, isotropic_D(np.full(len(m.cells), E), NU))
    return m, K


def _ends(m):
    z = m.points[:, 2]
    return np.flatnonzero(z < 1e-9), np.flatnonzero(z > L - 1e-9)


def test_rbe2_held_master_equals_fixed_nodes_and_reaction_is_the_wrench(bar):
    m, K = bar
    base, tip = _ends(m)
    spider = RigidSpider("base", np.array([W / 2, W / 2, 0.0]), base)
    red = eliminate_rbe2(K, m.points, [spider])
    f = rbe3_load_matrix(m.points, tip, [W / 2, W / 2, L]) @ np.array([30., -20, 500, 1, 2, 3])
    sm = StaticModel.build(red.K, m.points, red.master_dofs["base"], rigid_modes=red.rigid_modes(m.points))
    sol = sm.solve(red.load(f))
    u = red.expand(sol.U)
    ref = StaticModel.build(K, m.points, (3 * base[:, None] + np.arange(3)).ravel()).solve(f)
    # equal to round-off amplified by the conditioning of K (~1e8)
    assert np.abs(u - ref.U).max() < 1e-7 * np.abs(ref.U).max()
    # the held master's reaction is the wrench balancing the applied load
    w = sol.reactions[red.master_dofs["base"]]
    assert np.allclose(w, -resultant(m.points, f, about=spider.point), rtol=1e-8, atol=1e-8)


def test_rbe2_free_master_moves_rigidly_and_transmits_a_wrench(bar):
    m, K = bar
    base, tip = _ends(m)
    tip_spider = RigidSpider("tip", np.array([W / 2, W / 2, L]), tip)
    red = eliminate_rbe2(K, m.points, [tip_spider])
    fixed = (3 * base[:, None] + np.arange(3)).ravel()
    kept_pos = np.searchsorted(red.kept_node_dofs, fixed)
    sm = StaticModel.build(red.K, m.points, kept_pos, rigid_modes=red.rigid_modes(m.points))
    P = 100.0
    sol = sm.solve(red.load(np.zeros(3 * len(m.points)), {"tip": [0, 0, P, 0, 0, 0]}))
    u = red.expand(sol.U).reshape(-1, 3)
    # slaves follow the master rigidly: u_s = u_m + theta x (x_s - x_m)
    um = sol.U[red.master_dofs["tip"]]
    rigid = um[:3] + np.cross(um[3:], m.points[tip] - tip_spider.point)
    assert np.abs(u[tip] - rigid).max() < 1e-12 * np.abs(u).max()
    # and a rigid end is stiffer than no spider (same resultant by RBE3)
    f3 = rbe3_load_matrix(m.points, tip, tip_spider.point)[:, 2] * P
    free_end = StaticModel.build(K, m.points, fixed).solve(f3)
    assert u[tip, 2].mean() <= free_end.U.reshape(-1, 3)[tip, 2].mean() * (1 + 1e-9)
    assert u[tip, 2].mean() == pytest.approx(P * L / (E * W * W), rel=0.02)


def test_springs_add_stiffness_only_where_asked(bar):
    m, K = bar
    Ks = add_springs(K, [0, 5], 1e6)
    d = (Ks - K).diagonal()
    assert d[0] == 1e6 and d[5] == 1e6 and np.count_nonzero(d) == 2


def test_inertia_relief_self_balanced_equals_fixed_end(bar):
    """Equal and opposite end loads: no inertial forces, and away from the ends
    the strain equals the fixed-end answer, F / (E A)."""
    m, K = bar
    M = mass_matrix(m.points, m.cells, RHO)
    base, tip = _ends(m)
    P = 1000.0
    f = (rbe3_load_matrix(m.points, tip, [W / 2, W / 2, L])[:, 2]
         - rbe3_load_matrix(m.points, base, [W / 2, W / 2, 0])[:, 2]) * P
    ir = inertia_relief(K, M, m.points, f)
    assert np.abs(ir.inertial_forces).max() < 1e-9 * P
    assert np.abs(ir.support_reactions).max() < 1e-6 * P
    fixed = StaticModel.build(K, m.points, (3 * base[:, None] + np.arange(3)).ravel()).solve(
        rbe3_load_matrix(m.points, tip, [W / 2, W / 2, L])[:, 2] * P)
    cz = m.points[m.cells[:, :4]].mean(axis=1)[:, 2]
    mid = np.abs(cz - L / 2) < L / 4
    e_ir = element_strains(m.points, m.cells, ir.U)[mid, 2]
    e_fx = element_strains(m.points, m.cells, fixed.U)[mid, 2]
    assert np.allclose(e_ir, e_fx, rtol=1e-3, atol=1e-3 * P / (E * W * W))


def test_inertia_relief_unbalanced_load_linear_axial_force(bar):
    """One end load F on a free bar: inertia gives a uniform body force, so the
    axial force falls linearly, N(z) = F z / L (loaded at z = L)."""
    m, K = bar
    M = mass_matrix(m.points, m.cells, RHO)
    _, tip = _ends(m)
    P = 1000.0
    f = rbe3_load_matrix(m.points, tip, [W / 2, W / 2, L])[:, 2] * P
    ir = inertia_relief(K, M, m.points, f)
    assert resultant(m.points, f + ir.inertial_forces) == pytest.approx(np.zeros(6), abs=1e-8 * P)
    assert ir.rigid_acceleration[2] == pytest.approx(P / (RHO * W * W * L), rel=1e-9)
    cz = m.points[m.cells[:, :4]].mean(axis=1)[:, 2]
    ez = element_strains(m.points, m.cells, ir.U)[:, 2]
    for z0 in (0.3 * L, 0.5 * L, 0.7 * L):
        sel = np.abs(cz - z0) < 0.004
        assert ez[sel].mean() == pytest.approx(P * z0 / L / (E * W * W), rel=0.02)
