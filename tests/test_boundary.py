"""Boundary-condition strategies: held distal joint, distal 10 % fixed (seed 004),
inertia relief of the free bone with its weight and d'Alembert loads, and the
Craig-Bampton interface spiders."""
from dataclasses import replace

import numpy as np
import pytest

from bonestrain.coupling.boundary import (INERTIAL_CASES, craig_bampton_interfaces, equilibrium_check,
                                          inertial_coefficients, inertial_unit_loads, rigid_acceleration_fields,
                                          solve_load_model)
from bonestrain.coupling.loadmodel import build_load_model
from bonestrain.core.errors import InputError
from bonestrain.fe.assembly import element_strains, mass_matrix
from bonestrain.fe.constraints import eliminate_rbe2
from bonestrain.fe.static import resultant
from bonestrain.materials import homogeneous
from bonestrain.mesh.primitives import box_mesh, tube_mesh
from bonestrain.mesh.tetra import TetMesh
from bonestrain.msk.loads import LoadHistory

RO, RI, L, H = 0.014, 0.009, 0.30, 0.005  # tube: outer/inner radius, length, mesh size (m)
G = np.array([0.0, -9.81, 0.0])


@pytest.fixture(scope="module")
def tube():
    m = tube_mesh(RO, RI, L, H, order=1)
    return TetMesh(m.points, m.cells, m.surface_faces, m.meta)


@pytest.fixture(scope="module")
def material(tube):
    return homogeneous(len(tube.cells))


def _history(n=4, seed=0, mass=3.0, balanced_joints=False, kinematics=True):
    """Synthetic LoadHistory on the tube: knee at z = L, ankle at z = 0, one
    muscle attached on the surface at 70 % height."""
    rng = np.random.default_rng(seed)
    kf = rng.normal(0, 300, (n, 3)) + [0, 0, -1500]
    km = rng.normal(0, 5, (n, 3))
    af = rng.normal(0, 300, (n, 3)) + [0, 0, 1500]
    am = rng.normal(0, 5, (n, 3))
    if balanced_joints:  # ankle balances the knee exactly (no muscle)
        af = -kf
        am = -km - np.cross([0, 0, L], kf)
    z = np.zeros((n, 3))
    return LoadHistory(
        body="tube", time=np.linspace(0, 0.1, n), mass=mass, mass_center=np.array([0, 0, 0.6 * L]),
        inertia=np.diag([0.03, 0.03, 0.004]), joint_names=("knee_r", "ankle_r"),
        joint_force=np.stack([kf, af]), joint_moment=np.stack([km, am]),
        joint_point=np.array([[0, 0, L], [0, 0, 0.0]]),
        muscle_names=("m1",), muscle_force=np.zeros((1, n)) if balanced_joints else rng.uniform(100, 400, (1, n)),
        attachment_muscle=np.array([0]), attachment_names=("m1_ins",),
        attachment_point=np.tile([RO, 0, 0.7 * L], (1, n, 1)).astype(float),
        attachment_direction=np.tile([0, 0, 1.0], (1, n, 1)),
        origin_acceleration=rng.normal(0, 3, (n, 3)) if kinematics else z,
        angular_velocity=rng.normal(0, 4, (n, 3)) if kinematics else z,
        angular_acceleration=rng.normal(0, 30, (n, 3)) if kinematics else z,
        gravity=np.tile(G, (n, 1)), body_weight=700.0)


def _lm(tube, lh, material, strategy, **kw):
    return build_load_model(tube, lh, strategy=strategy, density=material, articular_depth=0.004,
                            articular_radius=0.03, **kw)


def _mid_strain(mesh, U):
    cz = mesh.points[mesh.cells].mean(axis=1)[:, 2]
    sel = np.abs(cz - L / 2) < 0.02
    return element_strains(mesh.points, mesh.cells, U)[sel]


# ---------------------------------------------------------------------------
# inertial unit cases
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("order", [1, 2])
def test_inertial_cases_resultants_match_rigid_body_dynamics(order):
    """Box of known mass distribution, away from the origin: the weighted unit
    cases' resultant is -m a_G + m g and, about the centroid, -(I alpha + w x I w)
    (exact with the consistent mass of tet4 and tet10)."""
    a, b, c, rho = 0.02, 0.03, 0.05, 1500.0
    m0 = box_mesh(a, b, c, 0.01, order=order)
    off = np.array([0.04, -0.1, 0.2])
    pts = m0.points + off
    M = mass_matrix(pts, m0.cells, rho)
    F = inertial_unit_loads(M, pts)
    mass = rho * a * b * c
    cg = off + [a / 2, b / 2, c / 2]
    I = mass / 12 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])
    rng = np.random.default_rng(3)
    for _ in range(3):
        a0, al, w, g = rng.normal(0, 5, 3), rng.normal(0, 20, 3), rng.normal(0, 6, 3), rng.normal(0, 10, 3)
        ww = np.outer(w, w)
        coef = np.concatenate([a0 - g, al, [ww[0, 0], ww[1, 1], ww[2, 2], ww[1, 2], ww[0, 2], ww[0, 1]]])
        R = resultant(pts, F @ coef, about=cg)
        aG = a0 + np.cross(al, cg) + np.cross(w, np.cross(w, cg))
        assert R[:3] == pytest.approx(mass * (g - aG), rel=1e-9, abs=1e-12)
        assert R[3:] == pytest.approx(-(I @ al + np.cross(w, I @ w)), rel=1e-8, abs=1e-12)
    # each family alone: translation m, angular m alpha x c, centripetal m w x (w x c)
    R = resultant(pts, F, about=cg)
    assert R[:3, :3] == pytest.approx(-mass * np.eye(3), rel=1e-10)
    assert np.abs(R[3:, :3]).max() < 1e-12
    for d in range(3):
        e = np.eye(3)[d]
        assert R[:3, 3 + d] == pytest.approx(-mass * np.cross(e, cg), rel=1e-9, abs=1e-12)
        assert R[3:, 3 + d] == pytest.approx(-I @ e, rel=1e-8, abs=1e-14)
    w = np.array([1.0, 2.0, -0.5])
    ww = np.outer(w, w)
    cen = F[:, 6:] @ [ww[0, 0], ww[1, 1], ww[2, 2], ww[1, 2], ww[0, 2], ww[0, 1]]
    assert resultant(pts, cen)[:3] == pytest.approx(-mass * np.cross(w, np.cross(w, cg)), rel=1e-9)


def test_acceleration_fields_are_the_rigid_body_field():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(5, 3))
    A = rigid_acceleration_fields(x)
    a0, al, w = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
    coef = np.concatenate([a0, al, [w[0] ** 2, w[1] ** 2, w[2] ** 2, w[1] * w[2], w[0] * w[2], w[0] * w[1]]])
    ref = a0 + np.cross(al, x) + np.cross(w, np.cross(w, x))
    assert (A @ coef).reshape(-1, 3) == pytest.approx(ref, rel=1e-12)


@pytest.mark.slow
def test_free_body_under_pure_gravity_deforms_nothing(tube, material):
    """Gravity alone on the free bone: inertia relief finds a = g and no strain;
    and in free fall (a0 = g) the inertial loads vanish identically."""
    lh = _history(kinematics=False)
    lm = _lm(tube, lh, material, "inertia_relief", inertia_mass="bone")
    sol = solve_load_model(tube, material, lm)
    i0 = lm.case_names.index(INERTIAL_CASES[0])
    c = np.zeros(len(lm.case_names))
    c[i0:i0 + 3] = -G  # a0 - g with a0 = 0
    eps = element_strains(tube.points, tube.cells, sol.U @ c)
    assert np.abs(eps).max() < 1e-12
    assert sol.rigid_acceleration[:3] @ c == pytest.approx(G, abs=1e-9)
    assert np.abs(sol.rigid_acceleration[3:] @ c).max() < 1e-8
    lhf = replace(lh, origin_acceleration=np.tile(G, (lh.n_frames, 1)))
    cf = inertial_coefficients(lhf)
    assert np.abs(lm.unit_loads[:, i0:] @ cf).max() == 0.0


# ---------------------------------------------------------------------------
# inertia relief
# ---------------------------------------------------------------------------
@pytest.mark.slow
def test_inertia_relief_balances_an_unbalanced_load_without_support(tube, material):
    lh = _history()
    lm = _lm(tube, lh, material, "inertia_relief")
    assert lm.description["strategy_name"] == "inertia_relief"
    assert len(lm.fixed_dofs) == 0
    assert lm.unit_loads.shape[1] == 6 + 6 + 6 + 12
    assert lm.description["fe_mass_used_kg"] == pytest.approx(lh.mass, rel=1e-10)
    sol = solve_load_model(tube, material, lm)
    # an unbalanced load: the knee reaction alone, and the full history
    C = lm.coefficients(lh)
    C_knee = C.copy()
    C_knee[6:] = 0
    for CC in (C_knee, C):
        eq = equilibrium_check(tube, lm, sol, CC)
        assert eq["max_relative_force_residual"] < 1e-6
        assert eq["max_relative_moment_residual"] < 1e-6
        assert eq["support_reaction_relative"] < 1e-6
    eq = equilibrium_check(tube, lm, sol, C_knee)
    # the knee force alone is removed as a rigid acceleration F / m
    F = lh.joint_force[0]
    assert eq["relief_force_N"] == pytest.approx(np.linalg.norm(F, axis=1), rel=1e-8)
    assert eq["max_rigid_translational_acceleration_m_s2"] == pytest.approx(
        np.linalg.norm(F, axis=1).max() / lh.mass, rel=1e-8)


@pytest.mark.slow
def test_inertia_relief_of_superposition_is_superposition_of_reliefs(tube, material):
    """Relief per unit case, combined, equals relief of the combined load."""
    from bonestrain.fe.assembly import stiffness_matrix
    from bonestrain.fe.constraints import inertia_relief
    from bonestrain.fe.materials import isotropic_D
    lh = _history()
    lm = _lm(tube, lh, material, "inertia_relief")
    sol = solve_load_model(tube, material, lm)
    C = lm.coefficients(lh)
    K = stiffness_matrix(tube.points, tube.cells, isotropic_D(material.E, material.nu))
    M = mass_matrix(tube.points, tube.cells, lm.density)
    direct = inertia_relief(K, M, tube.points, lm.unit_loads @ C)
    scale = np.abs(direct.U).max()
    assert np.abs(sol.U @ C - direct.U).max() < 1e-8 * scale
    assert sol.rigid_acceleration @ C == pytest.approx(direct.rigid_acceleration, rel=1e-8, abs=1e-10)


@pytest.mark.slow
def test_inertia_relief_of_balanced_loads_equals_fixed_support_away_from_it(tube, material):
    """Knee and ankle reactions in exact balance, no inertia: the free bone's
    mid-shaft strain equals that of the bone held at the ankle (St-Venant)."""
    lh = _history(balanced_joints=True, kinematics=False)
    ir = _lm(tube, lh, material, "inertia_relief", inertia_mass="bone")
    held = _lm(tube, lh, material, "held_distal")
    s_ir = solve_load_model(tube, material, ir)
    s_h = solve_load_model(tube, material, held)
    C_ir = ir.coefficients(lh)
    C_ir[-12:-9] = 0  # no weight either: pure joint loads (a0 - g = 0)
    C_h = held.coefficients(lh)
    eq = equilibrium_check(tube, ir, s_ir, C_ir)
    assert eq["max_relief_force_N"] < 1e-6 * np.linalg.norm(lh.joint_force[0], axis=1).max()
    e_ir, e_h = _mid_strain(tube, s_ir.U @ C_ir), _mid_strain(tube, s_h.U @ C_h)
    scale = np.abs(e_h).max()
    assert scale > 1e-5
    assert np.abs(e_ir - e_h).max() < 0.01 * scale


def test_segment_mass_balances_to_the_free_body_residual(tube, material):
    """With the FE mass scaled to the segment mass and the FE mass centre at the
    model's, applied + inertial forces sum to OpenSim's free-body force residual."""
    lh0 = _history()
    lm0 = _lm(tube, lh0, material, "inertia_relief")
    c_fe = np.array(lm0.description["fe_mass_centre_m"])
    assert c_fe[:2] == pytest.approx([0, 0], abs=2e-4)
    lh0 = replace(lh0, mass_center=c_fe)
    C = lm0.coefficients(lh0)
    Ra = resultant(tube.points, lm0.unit_loads @ C)
    assert Ra[:3].T == pytest.approx(lh0.free_body_residual()[:, :3], rel=1e-8, abs=1e-8)


# ---------------------------------------------------------------------------
# supported strategies
# ---------------------------------------------------------------------------
def test_fixed_distal_fraction_holds_the_distal_ten_percent(tube, material):
    lh = _history()
    lm = _lm(tube, lh, material, "fixed_distal_fraction")
    assert lm.description["strategy_name"] == "fixed_distal_fraction"
    assert "004" in lm.description["citation"]
    z = tube.points[:, 2]
    expect = np.flatnonzero(z <= 0.10 * L)
    assert np.array_equal(np.sort(lm.held_nodes), expect)
    assert np.array_equal(np.sort(lm.fixed_dofs), np.sort((3 * expect[:, None] + np.arange(3)).ravel()))
    assert lm.unit_loads.shape[1] == 12  # knee + muscle; the ankle is absorbed
    sol = solve_load_model(tube, material, lm)
    C = lm.coefficients(lh)
    eq = equilibrium_check(tube, lm, sol, C)
    assert eq["max_relative_force_residual"] < 1e-8
    Ra = resultant(tube.points, lm.unit_loads @ C, about=lm.held_point)
    assert eq["support_reaction"] == pytest.approx(-Ra, rel=1e-8, abs=1e-6)
    # with 20 % the cut moves
    lm2 = _lm(tube, lh, material, "fixed_distal_fraction", fixed_fraction=0.2)
    assert np.array_equal(np.sort(lm2.held_nodes), np.flatnonzero(z <= 0.2 * L))


def test_held_distal_is_todays_model(tube, material):
    lh = _history()
    lm = build_load_model(tube, lh, articular_depth=0.004)
    assert lm.description["strategy_name"] == "held_distal"
    z = tube.points[:, 2]
    assert (z[lm.held_nodes] < 1e-9).all()
    assert lm.case_names[:6] == tuple(f"knee_r_{w}" for w in ("Fx", "Fy", "Fz", "Mx", "My", "Mz"))
    assert lm.coefficients(lh).shape == (12, lh.n_frames)
    sol = solve_load_model(tube, material, lm)
    eq = equilibrium_check(tube, lm, sol, lm.coefficients(lh))
    assert eq["max_relative_force_residual"] < 1e-8
    assert sol.rigid_acceleration is None and sol.inertial_forces is None


def test_bad_strategy_and_missing_density_are_one_line_errors(tube):
    lh = _history()
    with pytest.raises(InputError, match="strategy = 'free'"):
        build_load_model(tube, lh, strategy="free", articular_depth=0.004)
    with pytest.raises(InputError, match="density"):
        build_load_model(tube, lh, strategy="inertia_relief", articular_depth=0.004)
    with pytest.raises(InputError, match="fixed_fraction"):
        build_load_model(tube, lh, strategy="fixed_distal_fraction", fixed_fraction=1.5, articular_depth=0.004)


@pytest.mark.slow
def test_craig_bampton_interfaces_at_the_joint_centres(tube, material):
    lh = _history()
    lm = _lm(tube, lh, material, "inertia_relief")
    sp = craig_bampton_interfaces(tube, lh, lm)
    assert [s.name for s in sp] == ["knee_r", "ankle_r"]
    assert sp[0].point == pytest.approx([0, 0, L]) and sp[1].point == pytest.approx([0, 0, 0])
    z = tube.points[:, 2]
    # the articular patches of the load model: the end faces (ring nodes whose
    # averaged normal leans to the side may be left out by articular_nodes)
    assert np.array_equal(sp[0].slaves, lm.proximal_nodes) and np.array_equal(sp[1].slaves, lm.distal_nodes)
    assert (z[sp[0].slaves] > L - 1e-9).all() and (z[sp[1].slaves] < 1e-9).all()
    assert len(sp[0].slaves) >= 0.8 * (z > L - 1e-9).sum() and len(sp[1].slaves) >= 0.8 * (z < 1e-9).sum()
    from bonestrain.fe.assembly import stiffness_matrix
    from bonestrain.fe.materials import isotropic_D
    K = stiffness_matrix(tube.points, tube.cells, isotropic_D(material.E, material.nu))
    red = eliminate_rbe2(K, tube.points, sp)
    n_slave = len(sp[0].slaves) + len(sp[1].slaves)
    assert red.K.shape[0] == 3 * (len(tube.points) - n_slave) + 12
    # they plug into the reduction: 12 interface DOFs, free-free body with six
    # rigid-body modes at ~0 Hz and the first flexible one well above
    from bonestrain.fe.craig_bampton import craig_bampton
    body = craig_bampton(K, mass_matrix(tube.points, tube.cells, material.density), tube.points, sp, n_modes=4)
    assert body.basis.shape[1] == 12 + 4
    f = np.sort(body.frequencies_hz)
    assert f[5] < 1e-3 * f[6] and f[6] > 100.0


def test_a_ct_fields_negative_apparent_density_becomes_a_mass_density_for_inertia(tube):
    """Known defect (issue 20's diagnosis): inertia relief refused the demo's CT
    density (apparent density down to -81 kg/m^3 in fatty marrow). For inertial
    loads a CT field now gives the bone-tissue + water-like mixture of the
    literature calibration: 0 -> 1000, 1920 -> 1920, halfway -> the mean, and
    the inertia-relief load model builds; a homogeneous field is unchanged."""
    from dataclasses import replace as dc_replace

    from bonestrain.fe.assembly import element_volumes
    from bonestrain.materials import CORTICAL_TISSUE_DENSITY as RC, WATER_LIKE_DENSITY as RW, inertial_density
    m = len(tube.cells)
    rng = np.random.default_rng(4)
    app = rng.uniform(-81.0, 2100.0, m)
    app[:4] = [-81.0, 0.0, RC, RC / 2]
    ct = dc_replace(homogeneous(m), density=app, hu=rng.uniform(-100, 1800, m))
    rho = inertial_density(ct)
    np.testing.assert_allclose(rho[:4], [RW, RW, RC, (RC + RW) / 2])
    assert rho.min() >= RW and rho.max() <= RC
    plain = homogeneous(m)
    np.testing.assert_array_equal(inertial_density(plain), plain.density)
    lh = _history()
    with pytest.raises(InputError, match="> 0"):
        _lm(tube, lh, app, "inertia_relief", inertia_mass="bone")  # the apparent density as it was passed
    lm = _lm(tube, lh, rho, "inertia_relief", inertia_mass="bone")
    vol = element_volumes(tube.points, tube.cells)
    assert lm.description["fe_bone_mass_kg"] == pytest.approx(float(rho @ vol))


def test_a_footprint_spreads_a_muscle_over_its_band_with_the_same_wrench(tube):
    """[boundary] footprints (issue 20, 2c): the muscle's unit cases spread by RBE3
    over the surface nodes of its side within the band (here 20-45 % of the
    length from the knee around its point at 30 %), the same force and moment
    about its point as the 6-node patch; a section below the band carries the
    same statics, one inside it less of the muscle."""
    from bonestrain.post.sections import section_cut, section_statics
    lh = _history()
    six = build_load_model(tube, lh, articular_depth=0.004)
    wide = build_load_model(tube, lh, articular_depth=0.004, footprints={"m1": [0.2, 0.45]})
    key = "m1_ins"
    nodes = wide.patches[key]
    z = tube.points[nodes, 2]
    assert len(nodes) > 10 * len(six.patches[key])
    assert (z >= (1 - 0.45) * L - 1e-9).all() and (z <= (1 - 0.2) * L + 1e-9).all()
    assert (tube.points[nodes, 0] > 0).all()  # its side of the bone (the point is at +x)
    cols = [wide.case_names.index(f"{key}_{w}") for w in ("Fx", "Fy", "Fz", "Mx", "My", "Mz")]
    np.testing.assert_allclose(resultant(tube.points, wide.unit_loads[:, cols]),
                               resultant(tube.points, six.unit_loads[:, cols]), atol=1e-9)
    assert wide.description["footprints"][key]["n_nodes"] == len(nodes)
    kp, ap = lh.joint_point[0], lh.joint_point[1]
    below = section_cut(tube, kp, ap, 0.6).frame  # 60 % from the knee: below the band
    inside = section_cut(tube, kp, ap, 0.35).frame
    for fr, same in ((below, True), (inside, False)):
        a = section_statics(tube.points, wide.unit_loads[:, cols], fr)
        b = section_statics(tube.points, six.unit_loads[:, cols], fr)
        assert np.allclose(a, b, atol=1e-9) == same
    with pytest.raises(InputError, match="not among the muscles"):
        build_load_model(tube, lh, articular_depth=0.004, footprints={"nope": [0.2, 0.4]})
    with pytest.raises(InputError, match="expected 0 <= from < to <= 1"):
        build_load_model(tube, lh, articular_depth=0.004, footprints={"m1": [0.5, 0.4]})


@pytest.mark.parametrize("strategy", ["held_distal", "fixed_distal_fraction"])
def test_adjoint_responses_equal_the_unit_solutions_read_at_the_same_rows(tube, strategy):
    """Issue 22: what [material] compare reads (gauge rows of G U and the
    support reactions' resultant) from one solve per row of G by reciprocity
    equals reading the unit solutions; on another material than the one the
    load model was built with, and a heterogeneous one, so the test can fail
    on a K that is not the one solved."""
    from bonestrain.coupling.boundary import adjoint_responses, equilibrium_of_resultants
    lh = _history()
    mat = homogeneous(len(tube.cells))
    lm = _lm(tube, lh, mat, strategy)
    cz = tube.points[tube.cells].mean(axis=1)[:, 2]
    other = replace(mat, E=mat.E * (1.0 + 2.0 * (cz > 0.5 * L)))  # a stiffer proximal half
    sol = solve_load_model(tube, other, lm)
    rng = np.random.default_rng(3)
    rows = np.zeros((7, 3 * len(tube.points)))
    for i in range(7):  # gauge-like rows: a few DOFs each
        rows[i, rng.integers(0, rows.shape[1], 12)] = rng.normal(size=12)
    GU, reac, timings = adjoint_responses(tube, other, lm, rows)
    direct = rows @ sol.U
    assert np.abs(GU - direct).max() <= 1e-9 * np.abs(direct).max()
    Rr = resultant(tube.points, sol.reactions, about=lm.held_point)
    assert np.abs(reac - Rr).max() <= 1e-9 * np.abs(Rr).max()
    C = lm.coefficients(lh)
    a = equilibrium_check(tube, lm, sol, C)
    b = equilibrium_of_resultants(tube, lm, reac, C)
    assert b["support_reaction_max_force_N"] == pytest.approx(a["support_reaction_max_force_N"], rel=1e-9)
    assert b["max_relative_force_residual"] < 1e-8
    assert timings["n_adjoint_rhs"] == 7 + 6
    # the base material's solution reads differently: the adjoint used the other K
    base = rows @ solve_load_model(tube, mat, lm).U
    assert np.abs(GU - base).max() > 1e-3 * np.abs(direct).max()


def test_adjoint_responses_with_the_iterative_solver_agree_with_the_direct_one(tube):
    """Issue 22: with ``[run] solver = "amg"`` the reciprocity solve goes through
    AMG-CG on the free block (it cannot drop K as the factorization does); its
    gauge readings and reaction resultant equal the direct solver's to the CG
    tolerance, and the released solver refuses a later solve."""
    pytest.importorskip("pyamg")
    from bonestrain.coupling.boundary import adjoint_responses
    from bonestrain.fe.solvers import SolverError
    from bonestrain.fe.static import StaticModel
    lh = _history()
    mat = homogeneous(len(tube.cells))
    lm = _lm(tube, lh, mat, "held_distal")
    rng = np.random.default_rng(5)
    rows = np.zeros((4, 3 * len(tube.points)))
    for i in range(4):
        rows[i, rng.integers(0, rows.shape[1], 12)] = rng.normal(size=12)
    GU, reac, t_direct = adjoint_responses(tube, mat, lm, rows)
    GU_amg, reac_amg, t_amg = adjoint_responses(tube, mat, lm, rows, backend="amg")
    assert t_amg["backend"] == "amg-cg" and t_direct["backend"].startswith("pardiso")
    assert np.abs(GU_amg - GU).max() <= 1e-5 * np.abs(GU).max()
    assert np.abs(reac_amg - reac).max() <= 1e-5 * np.abs(reac).max()
    from bonestrain.coupling.boundary import load_model_stiffness
    sm = StaticModel.build(load_model_stiffness(tube, mat, lm), tube.points, lm.fixed_dofs, backend="amg")
    sm.release()
    with pytest.raises(SolverError, match="released"):
        sm.factor.solve(np.ones(len(sm.free_dofs)))
