"""Boundary-condition strategies of a long-bone load model, their solution and
their checks.

Strategies (``LoadModel.description["strategy_name"]``):

- ``held_distal`` (default): the distal joint is held; its articular nodes are
  fixed (an RBE2 to a fixed joint centre is a fixed node set) and absorb every
  applied load, the bone's own weight and inertia m (g - a_G) included (not
  applied; seed 000/001 joint-centre couplings).
- ``fixed_distal_fraction``: every node within the distal ``fixed_fraction``
  (10 %) of the proximal-distal joint length is fixed in its three translations
  (seed 004, section 2.4: "the most distal 10 % of nodes were locked in all three
  translational directions"). The distal joint's reaction is not applied: the
  support absorbs it, with the weight and inertia of the bone.
- ``inertia_relief``: the free bone, no support. Both joint reactions are applied
  (RBE3 over their articular patches), the muscles as in the other strategies,
  and the bone's own weight and d'Alembert loads from the load history's rigid
  body kinematics (12 inertial unit cases, :func:`inertial_unit_loads`). What is
  left unbalanced (OpenSim's residuals and the FE-vs-model mass distribution) is
  removed by inertia relief (MSC Nastran SOL 101 PARAM,INREL; Barnard & Sallah
  1985): a rigid-body acceleration whose inertia balances it, see
  :func:`bonestrain.fe.constraints.inertia_relief`.
- Craig-Bampton interfaces (for the dynamic issue): RBE2 spiders at the joint
  centres over the articular patches, :func:`craig_bampton_interfaces`.

``lm`` is a :class:`bonestrain.coupling.loadmodel.LoadModel` throughout (not imported
here: the load model is built on this module's strategies).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from ..core.errors import InputError
from ..fe.static import resultant

from ..core.log import get_logger

_log = get_logger(__name__)

STRATEGIES = ("held_distal", "fixed_distal_fraction", "inertia_relief")
INERTIA_MASS = ("segment", "bone")

# the 12 inertial unit cases: (a0 - g), alpha, and the 6 entries of omega omega^T
INERTIAL_CASES = ("inertia_a0-g_x", "inertia_a0-g_y", "inertia_a0-g_z",
                  "inertia_alpha_x", "inertia_alpha_y", "inertia_alpha_z",
                  "inertia_ww_xx", "inertia_ww_yy", "inertia_ww_zz",
                  "inertia_ww_yz", "inertia_ww_xz", "inertia_ww_xy")


def rigid_acceleration_fields(points: np.ndarray) -> np.ndarray:
    """(3n, 12) nodal acceleration fields of the 12 unit kinematic cases.

    A rigid body's acceleration at x (body frame, origin at the body origin) is
    a(x) = a0 + alpha x x + omega x (omega x x), and
    omega x (omega x x) = (omega . x) omega - |omega|^2 x = (W - tr(W) 1) x with
    W = omega omega^T (symmetric). a(x) is therefore linear in a0 (3 cases),
    alpha (3) and the 6 independent entries of W (xx, yy, zz, yz, xz, xy; the
    off-diagonal basis tensors are e_i e_j^T + e_j e_i^T, so their coefficient
    is omega_i omega_j once)."""
    x = np.asarray(points, float)
    n = len(x)
    A = np.zeros((n, 3, 12))
    for d in range(3):
        A[:, d, d] = 1.0
    e = np.eye(3)
    for d in range(3):
        A[:, :, 3 + d] = np.cross(e[d], x)
    # diagonal W basis e_d e_d^T: W x - x = x_d e_d - x
    for d in range(3):
        A[:, :, 6 + d] = -x
        A[:, d, 6 + d] += x[:, d]
    # off-diagonal (i, j): (e_i e_j^T + e_j e_i^T) x = x_j e_i + x_i e_j, trace 0
    for c, (i, j) in enumerate(((1, 2), (0, 2), (0, 1))):
        A[:, i, 9 + c] = x[:, j]
        A[:, j, 9 + c] = x[:, i]
    return A.reshape(3 * n, 12)


def inertial_unit_loads(M, points: np.ndarray) -> np.ndarray:
    """(3n, 12) nodal forces of the bone's weight and d'Alembert loads per unit
    kinematic case: f = -M a_nodes (body force rho (g - a(x))).

    With the consistent mass matrix this is exact for the linear field a(x):
    sum_i N_i a(x_i) = a(x) for tet4 and tet10, so M a_nodes = int N^T rho a dV,
    and its force and moment resultants are int rho a dV and int rho x x a dV
    exactly. Gravity is the translational case with coefficient -g (the
    coefficient of the first three cases is a0 - g)."""
    return -(M @ rigid_acceleration_fields(points))


def inertial_coefficients(lh) -> np.ndarray:
    """(12, n_frames) coefficients of the inertial unit cases from a LoadHistory:
    a0 - g, alpha, and omega_i omega_j (xx, yy, zz, yz, xz, xy), body frame."""
    w = lh.angular_velocity
    ww = np.stack([w[:, 0] ** 2, w[:, 1] ** 2, w[:, 2] ** 2,
                   w[:, 1] * w[:, 2], w[:, 0] * w[:, 2], w[:, 0] * w[:, 1]], axis=1)
    return np.hstack([lh.origin_acceleration - lh.gravity, lh.angular_acceleration, ww]).T


def element_density(density, n_elements: int) -> np.ndarray:
    """Per-element density from an array, a scalar or a MaterialField."""
    rho = getattr(density, "density", density)
    if rho is None:
        raise InputError("boundary condition 'inertia_relief': no density given; pass the "
                         "MaterialField (or its per-element density, kg/m^3) as density=")
    rho = np.broadcast_to(np.asarray(rho, float), (n_elements,)).copy()
    if not np.all(np.isfinite(rho)) or (rho <= 0).any():
        raise InputError(f"boundary condition 'inertia_relief': density must be finite and > 0 "
                         f"kg/m^3 in every element (min {np.nanmin(rho):.3g})")
    return rho


def distal_fraction_nodes(points: np.ndarray, proximal_point, distal_point,
                          fraction: float) -> tuple[np.ndarray, float]:
    """Nodes within the distal ``fraction`` of the proximal-distal joint length:
    axial coordinate t = (x - distal) . axis / L <= fraction, axis from the
    distal to the proximal joint point, L their distance (seed 004: the most
    distal 10 % fixed). Nodes beyond the distal joint point (t < 0, e.g. a
    malleolus) are included. Returns the node ids and the cut level t * L (m
    above the distal joint point)."""
    if not 0.0 < fraction < 1.0:
        raise InputError(f"boundary condition 'fixed_distal_fraction': fixed_fraction = {fraction}; "
                         "expected a fraction of the joint length in (0, 1), e.g. 0.10")
    p, d = np.asarray(proximal_point, float), np.asarray(distal_point, float)
    L = float(np.linalg.norm(p - d))
    axis = (p - d) / L
    t = (points - d) @ axis / L
    nodes = np.flatnonzero(t <= fraction)
    return nodes, fraction * L


@dataclass
class UnitSolution:
    """Responses to the unit load cases of a LoadModel (columns = lm.case_names).

    Parameters
    ----------
    U : np.ndarray
        (n_dof, k) displacements, m per unit of each case's load (inertia relief: rigid part removed).
    reactions : np.ndarray
        (n_dof, k) support reactions, N per unit of each case's load (inertia relief: ~0, determinate support).
    timings : dict
        Wall times of the solve, s.
    rigid_acceleration : np.ndarray or None
        (6, k) rigid-body accelerations of the relief (m/s^2 and rad/s^2); inertia relief only, else None.
    inertial_forces : np.ndarray or None
        (n_dof, k) d'Alembert forces -M R a, N; inertia relief only, else None.
    matrices : tuple or None
        (K, M) the solve assembled (M None for a supported model), kept only on request
        (``keep_matrices``: the flexible stage reduces the same matrices instead of assembling them again);
        never cached. None by default.
    """
    U: np.ndarray  # (n_dof, k) displacements (inertia relief: rigid part removed)
    reactions: np.ndarray  # (n_dof, k) support reactions (inertia relief: ~0, determinate support)
    timings: dict = field(default_factory=dict)
    rigid_acceleration: np.ndarray | None = None  # (6, k) inertia relief only
    inertial_forces: np.ndarray | None = None  # (n_dof, k) inertia relief: d'Alembert -M R a
    # (K, M) the solve assembled, kept only on request (keep_matrices: the flexible stage
    # reduces the same matrices instead of assembling them again); never cached
    matrices: tuple | None = field(default=None, repr=False, compare=False)


def solve_load_model(mesh, material, lm, *, backend=None,
                     keep_matrices: bool = False) -> UnitSolution:
    """Solve every unit case of ``lm`` with one factorization.

    Supported strategies: a StaticModel with ``lm.fixed_dofs``. Inertia relief:
    K from isotropic_D(material.E, material.nu) and the consistent mass matrix M
    from the density that the load model's inertial cases used (``lm.density``:
    the material's density, scaled to the segment mass for inertia_mass =
    "segment"; scaling M uniformly leaves the relief forces and the deformation
    unchanged, it only keeps the reported rigid-body acceleration consistent).
    The relief is linear in the load, so it is done per unit case and
    superposition holds. ``keep_matrices``: the returned solution carries
    ``matrices`` = (K, M) (M None for a supported model)."""
    from ..fe.assembly import mass_matrix
    from ..fe.constraints import inertia_relief
    from ..fe.static import StaticModel

    say = _log.info
    strategy = lm.description.get("strategy_name", "held_distal")
    t = time.perf_counter()
    K = load_model_stiffness(mesh, material, lm)
    timings = {"assembly_s": time.perf_counter() - t, "n_dof": int(K.shape[0]),
               "n_rhs": int(lm.unit_loads.shape[1]), "strategy": strategy}
    say(f"stiffness {K.shape[0]} DOF, {K.nnz} non-zeros assembled in {timings['assembly_s']:.1f} s")
    if strategy != "inertia_relief":
        sm = StaticModel.build(K, mesh.points, lm.fixed_dofs, backend=backend)
        say(f"{sm.factor.backend} factorization {sm.factor.factor_seconds:.1f} s; "
            f"solving {lm.unit_loads.shape[1]} unit load cases")
        sol = sm.solve(lm.unit_loads, release=True)  # solved once: the factor goes before the reactions
        timings.update({"factorization_s": sm.factor.factor_seconds, "solve_all_rhs_s": sol.timings["solve_s"],
                        "substitution_s": sol.timings["substitution_s"],
                        "backend": sm.factor.backend,
                        "max_relative_residual": sol.timings["max_relative_residual"]})
        say(f"solved in {sol.timings['solve_s']:.1f} s")
        return UnitSolution(sol.U, sol.reactions, timings, matrices=(K, None) if keep_matrices else None)
    rho = lm.density if lm.density is not None else element_density(material, len(mesh.cells))
    t = time.perf_counter()
    M = mass_matrix(mesh.points, mesh.cells, rho)
    timings["mass_assembly_s"] = time.perf_counter() - t
    say(f"consistent mass {float(M.sum()) / 3:.3f} kg assembled; inertia relief of "
        f"{lm.unit_loads.shape[1]} unit load cases")
    ir = inertia_relief(K, M, mesh.points, lm.unit_loads, backend=backend)
    timings.update({"factorization_s": ir.timings.get("factor_s"), "solve_all_rhs_s": ir.timings.get("solve_s"),
                    "backend": ir.timings.get("backend"),
                    "max_relative_residual": ir.timings.get("max_relative_residual")})
    say(f"solved in {ir.timings.get('solve_s', float('nan')):.1f} s")
    return UnitSolution(ir.U, ir.support_reactions, timings, ir.rigid_acceleration, ir.inertial_forces,
                        matrices=(K, M) if keep_matrices else None)


def load_model_stiffness(mesh, material, lm) -> sp.csr_matrix:
    """K of ``mesh`` with ``material`` and the springs of ``lm`` (a second body
    tied to the bone, coupling.fibula), as every solve of a load model takes it."""
    from ..fe.assembly import stiffness_matrix
    from ..fe.materials import isotropic_D
    D = material.elasticity_matrices() if hasattr(material, "elasticity_matrices") else \
        isotropic_D(material.E, material.nu)
    K = stiffness_matrix(mesh.points, mesh.cells, D)
    if getattr(lm, "springs", None) is not None:
        from .fibula import spring_matrix
        K = (K + spring_matrix(mesh.points, lm.springs, lm.spring_stiffness)).tocsr()
    return K


def equilibrium_check(mesh, lm, sol: UnitSolution, C: np.ndarray) -> dict:
    """Global equilibrium per frame of the FE model, about ``lm.held_point``.

    residual = applied (every unit case, inertial cases included) + inertia
    relief's d'Alembert forces (free strategy) + support reactions; relative to
    the gross applied force per frame, sum_j |c_j F_j| over the unit cases' force
    resultants F_j (the net applied force of a nearly balanced free body is ~0
    and would make the ratio meaningless). Also the support reaction resultant
    per frame and, for inertia relief, the rigid-body acceleration it had to add
    (the imbalance): of the mass centre in m/s^2 (relief force / FE mass), the
    angular one in rad/s^2, and as a force in N and body weights
    (``rigid_acceleration`` keeps the modal values: translation of the node
    centroid, rotation about it)."""
    about = lm.held_point
    Rin_u = None if sol.inertial_forces is None else resultant(mesh.points, sol.inertial_forces, about=about)
    return equilibrium_of_resultants(mesh, lm, resultant(mesh.points, sol.reactions, about=about), C,
                                     inertial=Rin_u, rigid_acceleration=sol.rigid_acceleration)


def equilibrium_of_resultants(mesh, lm, reaction_resultants: np.ndarray, C: np.ndarray, *,
                              inertial: np.ndarray | None = None, rigid_acceleration=None) -> dict:
    """:func:`equilibrium_check` from the unit cases' support-reaction
    resultants (6, k) about ``lm.held_point`` (and the inertial forces' and
    rigid accelerations of inertia relief), which :func:`adjoint_responses`
    gives without the unit displacements."""
    about = lm.held_point
    Ru = resultant(mesh.points, lm.unit_loads, about=about)  # (6, k)
    Ra = Ru @ C
    Rr = reaction_resultants @ C
    res = Ra + Rr
    Rin = None
    if inertial is not None:
        Rin = inertial @ C
        res = res + Rin
    gross = np.abs(C).T @ np.linalg.norm(Ru[:3], axis=0)  # (n,)
    gross = np.maximum(gross, 1e-30)
    rel = np.linalg.norm(res[:3], axis=0) / gross
    span = float(np.ptp(mesh.points, axis=0).max())
    relm = np.linalg.norm(res[3:], axis=0) / (gross * span)
    out = {"strategy_name": lm.description.get("strategy_name", "held_distal"),
           "about_point_m": np.asarray(about).tolist(),
           "relative_force_residual": rel, "max_relative_force_residual": float(rel.max()),
           "max_relative_moment_residual": float(relm.max()),
           "max_force_residual_N": float(np.abs(res[:3]).max()),
           "max_moment_residual_Nm": float(np.abs(res[3:]).max()),
           "max_net_applied_force_N": float(np.linalg.norm(Ra[:3], axis=0).max()),
           "support_reaction": Rr,
           "support_reaction_max_force_N": float(np.linalg.norm(Rr[:3], axis=0).max()),
           "support_reaction_max_moment_Nm": float(np.linalg.norm(Rr[3:], axis=0).max()),
           "support_reaction_relative": float((np.linalg.norm(Rr[:3], axis=0) / gross).max())}
    if rigid_acceleration is not None:
        a = rigid_acceleration @ C  # (6, n)
        f = np.linalg.norm(Rin[:3], axis=0)
        bw = lm.description.get("body_weight_N")
        mass = lm.description.get("fe_mass_used_kg")
        out.update({"rigid_acceleration": a,
                    "max_rigid_translational_acceleration_m_s2": float(f.max() / mass) if mass else None,
                    "max_rigid_angular_acceleration_rad_s2": float(np.linalg.norm(a[3:], axis=0).max()),
                    "relief_force_N": f, "max_relief_force_N": float(f.max()),
                    "max_relief_moment_Nm": float(np.linalg.norm(Rin[3:], axis=0).max()),
                    "max_relief_force_BW": float(f.max() / bw) if bw else None})
    return out


def adjoint_responses(mesh, material, lm, G, *, backend=None) -> tuple[np.ndarray, np.ndarray, dict]:
    """``G @ U`` (rows of G, k) and the support reactions' resultant about
    ``lm.held_point`` (6, k) for every unit case of ``lm`` under ``material``,
    without the unit displacements themselves.

    K is symmetric, so for a supported model (U = 0 on the fixed DOFs)
    G U = G_f K_ff^-1 F_f = (K_ff^-1 G_f^T)^T F_f (Maxwell-Betti reciprocity):
    one solve per row of G, and six for the reactions' resultant
    P_x (K_xf U_f - F_x), instead of one per unit case. For what is read only
    at a few gauges (``[material] compare``: 36 rows for six sites against the
    demo's 150 cases). Not for inertia relief, whose relief makes the
    response depend on the load through the mass matrix."""
    from ..fe.solvers import factorize, free_upper
    from ..fe.static import resultant_operator, supported_dofs
    if lm.description.get("strategy_name") == "inertia_relief":
        raise InputError("adjoint responses need a supported model (not inertia relief)")
    t = time.perf_counter()
    K = load_model_stiffness(mesh, material, lm)
    timings = {"assembly_s": time.perf_counter() - t, "n_dof": int(K.shape[0])}
    fx, fr = supported_dofs(K, mesh.points, lm.fixed_dofs)
    P = resultant_operator(mesh.points, lm.held_point)  # (6, 3n)
    G = sp.csr_matrix(G)
    H = (sp.csr_matrix(K)[fx][:, fr].T @ P[:, fx].T).T  # (6, n_free): P_x K_xf
    if backend == "amg":  # iterative: CG on the free block, as StaticModel builds it
        from ..fe.static import StaticModel
        factor = StaticModel.build(K, mesh.points, fx, backend=backend).factor
    else:
        K_ff = free_upper(K, fr)
        # only K_ff is solved with (no residual, no reactions): the full matrix
        # goes before the factor comes (165 MB off the demo's peak, which is here)
        del K
        factor = factorize(K_ff, backend, upper=True)
    rows = np.vstack([G[:, fr].toarray(), H])
    t = time.perf_counter()
    Y = factor.solve(rows.T)  # (n_free, rows)
    factor.release()
    F = lm.unit_loads
    resp = Y.T @ F[fr]
    timings.update({"factorization_s": factor.factor_seconds, "adjoint_solve_s": time.perf_counter() - t,
                    "n_adjoint_rhs": int(rows.shape[0]), "n_unit_cases": int(F.shape[1]),
                    "backend": factor.backend})
    return resp[:G.shape[0]], resp[G.shape[0]:] - P[:, fx] @ F[fx], timings


def craig_bampton_interfaces(mesh, lh, lm) -> list:
    """RBE2 interface spiders of a Craig-Bampton body (definition only): a 6-DOF
    master at each joint centre (OpenSim's ``joint_point``, body frame) driving
    that joint's articular patch (the plateau nodes of the proximal joint, the
    plafond nodes of the distal joint, as the load model selected them)."""
    from ..fe.constraints import RigidSpider
    jn = list(lh.joint_names)
    d = lm.description
    prox, dist = d["proximal_joint"], d["distal_joint"]
    for j in (prox, dist):
        if j not in jn:
            raise InputError(f"craig_bampton_interfaces: load history of '{lh.body}' has no joint '{j}' "
                             f"(has {', '.join(jn)})")
    pn, dn = np.asarray(lm.proximal_nodes), np.asarray(lm.distal_nodes)
    shared = np.intersect1d(pn, dn)
    if len(shared):
        raise InputError(f"craig_bampton_interfaces: {len(shared)} nodes belong to both articular "
                         f"patches ({prox}, {dist}); a node may be slave of one spider only")
    return [RigidSpider(prox, np.asarray(lh.joint_point[jn.index(prox)], float), pn),
            RigidSpider(dist, np.asarray(lh.joint_point[jn.index(dist)], float), dn)]


__all__ = ["STRATEGIES", "INERTIAL_CASES", "rigid_acceleration_fields", "inertial_unit_loads",
           "inertial_coefficients", "distal_fraction_nodes", "UnitSolution", "solve_load_model",
           "equilibrium_check", "craig_bampton_interfaces", "element_density"]
