"""Seed 002's sideways fall onto the greater trochanter (issue 11, item 3).

Displacement-controlled linear static analysis, no musculoskeletal stage:
surface nodes on the lateral face of the greater trochanter are fixed and the
surface nodes of the femoral-head cap facing away from the trochanter are moved
rigidly towards it by ``displacement_fraction`` (4 %, seed 002 after Orwoll et
al. 2009) of the distance from the tip of the head to the trochanter (002: 3.3
mm). The summed reaction at the head is 002's "fracture load". Because that
figure depends on the displacement chosen (a linear model has no peak), a
strain-based failure load is reported too: the model is linear, so every
strain scales with the displacement and the load at which a given volume of
bone first exceeds a principal-strain limit is read off one solution.

Conventions: the femur stays in its surface file's frame (metres); the
anatomical landmarks come from :func:`bonestrain.coupling.anatomy.femur_frame`.

References
----------
- Seed 002 (femur pilot): GT nodes fixed, head nodes displaced 3.3 mm = 4 % of
  the head-tip to trochanter distance, reaction 14.6 kN; peak compressive
  strain -10467 µε at the medial neck.
- Schileo E, Taddei F, Cristofolini L, Viceconti M (2008) Subject-specific
  finite element models implementing a maximum principal strain criterion are
  able to estimate failure risk and fracture location on human femurs tested
  in vitro. J Biomech 41:356-367: asymmetric maximum principal strain limits
  0.73 % tension / 1.04 % compression (from Bayraktar et al. 2004, J Biomech
  37:27, tissue yield strains), compressive failure in the fall configuration.
- Eckstein F et al. (2004) J Bone Miner Res 19:379: cadaver side-fall
  strength 3.9 +- 1.7 kN (as cited by issue 11).
- Keaveny TM et al. (2020) Osteoporos Int 31:1025 (BCT): fragile-bone femoral
  strength thresholds 3.0 kN women, 3.5 kN men.
"""
from __future__ import annotations

import csv
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import GeometryError

# --- parameters (the study's [fall] table carries the same defaults) -----------------
#: Seed 002 (after Orwoll et al. 2009): the head moves 4 % of the distance from
#: the tip of the femoral head to the greater trochanter (3.3 mm in 002).
DISPLACEMENT_FRACTION = 0.04
#: Trochanter support: surface nodes within 15 mm of the trochanter landmark
#: (a patch ~30 mm across, the size of the lateral face of the trochanter and of
#: the padded/PMMA cups of side-fall tests) whose outward normal lies within
#: 60 deg of the head-to-trochanter direction (the lateral face, not the neck or
#: fossa behind it). This module's choice, stated in the results.
TROCHANTER_RADIUS_MM = 15.0
TROCHANTER_CONE_DEG = 60.0
#: Head cap: surface nodes of the head sphere (within 1.15 r of its centre)
#: within 30 deg of the direction away from the trochanter: a cap ~2 r sin 30 deg
#: = 23 mm across for r = 23 mm, the order of the acetabular/cup contact of a
#: side-fall test. This module's choice, stated in the results.
HEAD_CAP_DEG = 30.0
HEAD_SHELL = 1.15
#: The head cap moves along the fall direction only ("along": a frictionless
#: plate, the tangential components free, so that the prescribed displacement
#: alone loads the bone); "all" also holds the cap sideways (a bonded rigid
#: plate: stiffer, a larger reaction). This module's choice; 002 does not say.
HEAD_CONSTRAINT = "along"
#: Principal-strain limits (Schileo et al. 2008 after Bayraktar et al. 2004).
TENSION_LIMIT = 0.0073
COMPRESSION_LIMIT = 0.0104
#: Failure when the volume of elements beyond a limit reaches 10 mm^3:
#: Schileo 2008 stops at the first surface node; a volume of a few elements at
#: the 2-4 mm sizes used here keeps a single distorted element from deciding
#: alone. By default the volume is that of ONE connected region (elements
#: sharing a node, ``connected_failure_load``): a crack starts where failed bone
#: is contiguous, and scattered single elements over the whole surface summed
#: would reach the volume at a lower load without any region having failed (the
#: summed figure is reported beside it). This module's choice; the curve of load
#: vs summed failed volume is reported so that any other volume can be read off.
FAILURE_VOLUME_MM3 = 10.0
REGION_WORDS = {True: "volume of one connected region (elements sharing a node)", False: "summed volume"}
#: Elements within 5 mm of a constrained node are not counted: the rigid head
#: cap and the fixed trochanter patch are idealisations whose edges concentrate
#: strain over about one to two elements (Saint-Venant), not failure of bone.
EXCLUDE_NEAR_SUPPORTS_MM = 5.0
#: Schileo et al. 2008 apply the limits at the bone surface (where the cortex
#: fails first and where strain gauges validate the models): "surface" counts
#: the elements with a face on the boundary; "all" every element.
FAILURE_REGION = "surface"
#: Mid-neck section at 1.5 head radii from the head centre along the neck axis
#: (r ~ 23 mm: ~35 mm, between the head-neck junction at ~1.1 r and the base of
#: the neck at ~2 r); a band of +- 2 mm picks its surface ring.
NECK_SECTION_RADII = 1.5
NECK_BAND_MM = 2.0

PUBLISHED = {
    "eckstein2004_side_fall_kN": {"mean": 3.9, "sd": 1.7, "label": "Eckstein et al. 2004, cadaver side-fall "
                                                                  "strength (mean +- SD)"},
    "keaveny2020_fragile_kN": {"female": 3.0, "male": 3.5, "label": "Keaveny et al. 2020, clinical fragile-bone "
                                                                    "femoral strength thresholds (BCT)"},
    "seed002_reaction_kN": {"value": 14.6, "label": "another subject, 002's method (4 % displacement, linear)"},
    "seed002_orwoll_ranges_kN": {"healthy": [2.5, 15.0], "osteoporotic": [1.9, 8.0],
                                 "label": "Orwoll 2009 ranges as cited by 002"},
    "seed002_medial_neck_ue": {"value": -10467.0, "label": "another subject, 002's method (medial neck, fall)"},
}


# --- geometry ---------------------------------------------------------------------
@dataclass(frozen=True)
class FallGeometry:
    """Landmarks of the fall (metres, the femur's own frame)."""
    head_centre: np.ndarray
    head_radius: float
    trochanter: np.ndarray
    direction: np.ndarray  # unit, head centre -> trochanter: the head moves along it
    head_tip: np.ndarray  # the head's surface point opposite the trochanter
    distance: float  # |head tip - trochanter|
    axes: np.ndarray  # anatomical frame rows (x anterior, y proximal, z right)

    def as_dict(self) -> dict:
        return {"head_centre_m": self.head_centre, "head_radius_mm": self.head_radius * 1e3,
                "greater_trochanter_m": self.trochanter, "direction": self.direction, "head_tip_m": self.head_tip,
                "head_tip_to_trochanter_mm": self.distance * 1e3}


def fall_geometry(head_centre, head_radius: float, trochanter, axes=np.eye(3)) -> FallGeometry:
    h, gt = np.asarray(head_centre, float), np.asarray(trochanter, float)
    d = gt - h
    if np.linalg.norm(d) < head_radius:
        raise GeometryError(f"greater trochanter {gt} lies inside the femoral head sphere (r {head_radius * 1e3:.1f} "
                            "mm): the landmarks are not a femur's")
    u = d / np.linalg.norm(d)
    tip = h - head_radius * u
    return FallGeometry(h, float(head_radius), gt, u, tip, float(np.linalg.norm(gt - tip)), np.asarray(axes, float))


def femur_fall_geometry(surface, side: str) -> tuple[FallGeometry, dict]:
    """:func:`fall_geometry` from :func:`~bonestrain.coupling.anatomy.femur_frame`."""
    from ..coupling.anatomy import femur_frame
    fr = femur_frame(surface, side)
    g = fall_geometry(fr.landmarks["head_centre"], fr.meta["head_radius_m"], fr.landmarks["greater_trochanter"],
                      fr.axes)
    return g, fr.as_dict()


def surface_node_normals(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted outward normals (n, 3) at the nodes of the boundary
    triangles (zero at interior nodes)."""
    p = points[faces]
    fn = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    n = np.zeros_like(points)
    for k in range(3):
        np.add.at(n, faces[:, k], fn)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)


def trochanter_nodes(points, faces, g: FallGeometry, *, radius_m: float, cone_deg: float) -> np.ndarray:
    """Surface nodes within ``radius_m`` of the trochanter landmark whose
    outward normal is within ``cone_deg`` of the head-to-trochanter direction."""
    nodes = np.unique(faces)
    nrm = surface_node_normals(points, faces)[nodes]
    near = np.linalg.norm(points[nodes] - g.trochanter, axis=1) <= radius_m
    facing = nrm @ g.direction >= np.cos(np.radians(cone_deg))
    return nodes[near & facing]


def head_cap_nodes(points, faces, g: FallGeometry, *, cap_deg: float, shell: float = HEAD_SHELL) -> np.ndarray:
    """Surface nodes of the head (within ``shell`` radii of its centre) within
    ``cap_deg`` of the direction pointing away from the trochanter."""
    nodes = np.unique(faces)
    d = points[nodes] - g.head_centre
    r = np.linalg.norm(d, axis=1)
    cosang = (d @ -g.direction) / np.maximum(r, 1e-30)
    return nodes[(r <= shell * g.head_radius) & (cosang >= np.cos(np.radians(cap_deg)))]


def surface_elements(cells: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Elements with a face on the boundary (three corner nodes on ``faces``)."""
    on = np.zeros(int(max(cells.max(), faces.max())) + 1, bool)
    on[faces.ravel()] = True
    return on[cells[:, :4]].sum(axis=1) >= 3


def neck_axis(points: np.ndarray, g: FallGeometry, *, iterations: int = 3) -> np.ndarray:
    """Unit femoral-neck axis from the head centre: the direction to the
    centroid of the bone surface in a thin slab at the mid-neck, started from
    the head-to-trochanter direction and iterated (the neck lies between them
    and the shaft)."""
    a = g.direction.copy()
    t_mid = NECK_SECTION_RADII * g.head_radius
    for _ in range(iterations):
        d = points - g.head_centre
        t = d @ a
        radial = np.linalg.norm(d - np.outer(t, a), axis=1)
        sel = (np.abs(t - t_mid) < NECK_BAND_MM * 1e-3) & (radial < 1.2 * g.head_radius)
        if sel.sum() < 8:
            break
        c = points[sel].mean(axis=0)
        a = (c - g.head_centre) / np.linalg.norm(c - g.head_centre)
    return a


def neck_ring(points, faces, g: FallGeometry, axis: np.ndarray) -> dict:
    """Surface nodes of the mid-neck section and their angular position: 0 deg
    superior (the proximal axis projected on the section), 90 deg anterior."""
    nodes = np.unique(faces)
    d = points[nodes] - g.head_centre
    t = d @ axis
    radial_v = d - np.outer(t, axis)
    sel = (np.abs(t - NECK_SECTION_RADII * g.head_radius) < NECK_BAND_MM * 1e-3) & \
        (np.linalg.norm(radial_v, axis=1) < 1.2 * g.head_radius)
    sup = g.axes[1] - (g.axes[1] @ axis) * axis
    sup /= np.linalg.norm(sup)
    ant = np.cross(axis, sup)
    ant *= np.sign(ant @ g.axes[0]) or 1.0
    rv = radial_v[sel]
    ang = np.degrees(np.arctan2(rv @ ant, rv @ sup)) % 360.0
    return {"nodes": nodes[sel], "angle_deg": ang, "superior": sup, "anterior": ant}


def aspect_name(angle_deg: float) -> str:
    """Superior (0), anterior (90), inferior (180; the medial/calcar aspect), posterior (270)."""
    names = ("superior", "anterior", "inferior (medial, calcar)", "posterior")
    return names[int(((angle_deg + 45.0) % 360.0) // 90.0)]


# --- the displacement-controlled solve --------------------------------------------------
@dataclass
class DisplacementSolution:
    U: np.ndarray  # (3n,) displacements
    reactions: np.ndarray  # (3n,) K U: the forces on the constrained DOFs (zero elsewhere)
    held: np.ndarray  # nodes fixed (zero displacement)
    moved: np.ndarray  # nodes moved by ``displacement``
    displacement: np.ndarray  # (3,) m
    timings: dict


def _dofs(nodes) -> np.ndarray:
    nodes = np.asarray(nodes, np.int64)
    return (3 * nodes[:, None] + np.arange(3)).ravel()


def _nodal_rotation(n_nodes: int, nodes, direction):
    """T (3n, 3n): u = T u', identity except at ``nodes``, whose local axis 1
    is ``direction`` (the columns of each block are the local axes)."""
    import scipy.sparse as sp
    from ..materials.mapping import _frame_from_axis
    R = _frame_from_axis(np.asarray(direction, float)[None])[0]  # columns: direction, two normals
    blocks = np.broadcast_to(np.eye(3), (n_nodes, 3, 3)).copy()
    blocks[np.asarray(nodes, np.int64)] = R
    return sp.bsr_matrix((blocks, np.arange(n_nodes), np.arange(n_nodes + 1)),
                         shape=(3 * n_nodes, 3 * n_nodes)).tocsr()


def displacement_controlled_solve(points, cells, D, held, moved, displacement, *, backend=None,
                                  K=None, components: str = "all") -> DisplacementSolution:
    """K u = f with u = 0 on ``held`` nodes and, on ``moved`` nodes, the
    prescribed ``displacement`` (3,), no other load. ``components``: "all"
    (every component: a rigid plate translation that also holds the nodes
    tangentially) or "along" (only the component along the displacement; the
    tangential ones free: a frictionless plate, the nodes in a rotated nodal
    frame, K' = T^T K T). One factorization of K_ff; the reactions are K u on
    the constrained DOFs (K_ff u_f = -K_fp u_p)."""
    from ..fe.assembly import stiffness_matrix
    from ..fe.static import StaticModel
    if components not in ("all", "along"):
        raise ValueError(f"components must be 'all' or 'along', not {components!r}")
    held, moved = np.asarray(held, np.int64), np.asarray(moved, np.int64)
    if len(np.intersect1d(held, moved)):
        raise GeometryError(f"{len(np.intersect1d(held, moved))} node(s) both fixed and moved: the trochanter "
                            "patch and the head cap overlap")
    t = time.perf_counter()
    K = stiffness_matrix(points, cells, D) if K is None else K
    t_asm = time.perf_counter() - t
    n3 = 3 * len(points)
    disp = np.asarray(displacement, float)
    if components == "all":
        T, Kl, moved_d = None, K, _dofs(moved)
        up = np.tile(disp, len(moved))
    else:
        T = _nodal_rotation(len(points), moved, disp / np.linalg.norm(disp))
        Kl = (T.T @ K @ T).tocsr()
        moved_d = 3 * moved  # local axis 1 of each moved node
        up = np.full(len(moved), np.linalg.norm(disp))
    fixed = np.concatenate([_dofs(held), moved_d])
    # the rigid-body check of the supports works in local DOFs (T^T of the modes)
    from ..fe.static import rigid_body_modes
    modes = None if T is None else T.T @ rigid_body_modes(points)
    model = StaticModel.build(Kl, points, fixed, backend, rigid_modes=modes)
    Up = np.zeros(n3)
    Up[moved_d] = up
    sol = model.solve(-(Kl @ Up))
    Ul = sol.U + Up
    Rl = np.zeros(n3)
    Rl[fixed] = (Kl @ Ul)[fixed]
    U, R = (Ul, Rl) if T is None else (T @ Ul, T @ Rl)  # back to global components
    return DisplacementSolution(U, R, held, moved, disp, {"assembly_s": t_asm, "components": components,
                                                          **sol.timings})


def reaction_balance(points, sol: DisplacementSolution, about=None) -> dict:
    """Resultants of the reactions on the moved and on the held nodes: with no
    other load on the bone they cancel (force and moment)."""
    from ..fe.static import resultant
    about = points.mean(axis=0) if about is None else about
    Rm = np.zeros_like(sol.reactions)
    Rh = np.zeros_like(sol.reactions)
    Rm[_dofs(sol.moved)] = sol.reactions[_dofs(sol.moved)]
    Rh[_dofs(sol.held)] = sol.reactions[_dofs(sol.held)]
    m, h = resultant(points, Rm, about), resultant(points, Rh, about)
    u = sol.displacement / np.linalg.norm(sol.displacement)
    fmag = float(np.linalg.norm(m[:3]))
    lever = float(np.ptp(points, axis=0).max())
    return {"moved_force_N": m[:3], "held_force_N": h[:3], "moved_force_magnitude_N": fmag,
            "moved_force_along_displacement_N": float(m[:3] @ u),
            "force_imbalance_rel": float(np.linalg.norm(m[:3] + h[:3]) / max(fmag, 1e-30)),
            "moment_imbalance_rel": float(np.linalg.norm(m[3:] + h[3:]) / max(fmag * lever, 1e-30)),
            "stiffness_N_per_mm": float(m[:3] @ u) / (np.linalg.norm(sol.displacement) * 1e3)}


# --- strain-based failure load ---------------------------------------------------
def element_risk_factor(strain: np.ndarray, *, tension: float = TENSION_LIMIT,
                        compression: float = COMPRESSION_LIMIT) -> np.ndarray:
    """Schileo et al. 2008's risk factor per element, max(e1 / tension, -e3 /
    compression), of engineering Voigt strains (m, 6); >= 1 fails."""
    from ..fe.recovery import principal_values
    p = principal_values(np.asarray(strain, float))
    return np.maximum(p[:, 0] / tension, -p[:, 2] / compression)


def failure_curve(risk: np.ndarray, volume_m3: np.ndarray, eligible=None) -> tuple[np.ndarray, np.ndarray]:
    """Linear model: at load factor s (times the solved displacement) an
    element has failed when s * risk >= 1. Returns the factors at which the
    eligible elements fail, ascending, and the failed volume (m^3) summed up
    to each."""
    ok = (risk > 0) if eligible is None else (np.asarray(eligible, bool) & (risk > 0))
    s = 1.0 / risk[ok]
    order = np.argsort(s)
    return s[order], np.cumsum(volume_m3[ok][order])


def strain_failure_load(risk, volume_m3, reaction_N: float, *, critical_volume_m3: float,
                        eligible=None) -> dict:
    """The load (reaction scaled linearly) at which the failed volume first
    reaches ``critical_volume_m3``; also at the first element (Schileo 2008's
    first-node rule, element-wise)."""
    s, cum = failure_curve(risk, volume_m3, eligible)
    if not len(s):
        raise GeometryError("no strained element is eligible for the failure criterion (all excluded near the "
                            "supports?): reduce [fall] exclude_near_supports_mm")
    k = int(np.searchsorted(cum, critical_volume_m3 * (1 - 1e-12)))
    if k >= len(s):
        raise GeometryError(f"the eligible volume ({cum[-1] * 1e9:.1f} mm3) is below the failure volume "
                            f"({critical_volume_m3 * 1e9:g} mm3)")
    return {"load_factor": float(s[k]), "failure_load_N": float(s[k] * reaction_N),
            "first_element_load_factor": float(s[0]), "first_element_load_N": float(s[0] * reaction_N),
            "critical_volume_mm3": critical_volume_m3 * 1e9, "n_failed_elements": k + 1}


def connected_failure_load(risk, volume_m3, corners: np.ndarray, reaction_N: float, *, critical_volume_m3: float,
                           eligible=None) -> dict:
    """The load at which one CONNECTED region of failed elements (elements
    sharing a node: ``corners`` (m, 4) their vertex nodes) first reaches
    ``critical_volume_m3``. Elements fail in the order of their load factor
    1 / risk (the linear model of :func:`failure_curve`); each failure joins the
    regions of its nodes (union-find), so scattered elements do not add up to a
    crack's volume as they do in :func:`strain_failure_load`. Also the number of
    regions and the summed failed volume at that load."""
    risk = np.asarray(risk, float)
    ok = (risk > 0) if eligible is None else (np.asarray(eligible, bool) & (risk > 0))
    idx = np.flatnonzero(ok)
    idx = idx[np.argsort(1.0 / risk[idx], kind="stable")]
    corners = np.asarray(corners)
    parent = {}
    vol = {}

    def find(a):
        root = a
        while parent[root] != root:
            root = parent[root]
        while parent[a] != root:  # path compression
            parent[a], a = root, parent[a]
        return root

    summed = 0.0
    for n_failed, e in enumerate(idx, start=1):
        nodes = [int(v) for v in corners[e]]
        roots = set()
        for v in nodes:
            if v not in parent:
                parent[v], vol[v] = v, 0.0
            roots.add(find(v))
        r0 = min(roots)
        total = float(volume_m3[e]) + sum(vol[r] for r in roots)
        for r in roots:
            parent[r] = r0
        vol[r0] = total
        summed += float(volume_m3[e])
        if total >= critical_volume_m3 * (1 - 1e-12):
            s = 1.0 / risk[e]
            regions = len({find(int(v)) for k in idx[:n_failed] for v in corners[k]})
            return {"load_factor": float(s), "failure_load_N": float(s * reaction_N),
                    "critical_volume_mm3": critical_volume_m3 * 1e9, "n_failed_elements": n_failed,
                    "region_volume_mm3": total * 1e9, "summed_failed_volume_mm3": summed * 1e9,
                    "n_regions": int(regions)}
    raise GeometryError(f"no connected region of eligible elements reaches the failure volume "
                        f"({critical_volume_m3 * 1e9:g} mm3; the largest holds {max(vol.values(), default=0) * 1e9:.1f}"
                        " mm3): lower [fall] failure_volume_mm3 or set failure_volume_connected = false")


def classify_fall_strength(load_N: float, sex: str | None = None) -> dict:
    """The load against the published side-fall strengths (Eckstein 2004;
    Keaveny 2020's fragile thresholds; sex None: both thresholds)."""
    kN = load_N / 1e3
    e = PUBLISHED["eckstein2004_side_fall_kN"]
    z = (kN - e["mean"]) / e["sd"]
    kv = PUBLISHED["keaveny2020_fragile_kN"]
    fragile = {s: bool(kN <= kv[s]) for s in ("female", "male")}
    out = {"load_kN": kN, "eckstein2004_z": z,
           "eckstein2004": ("below mean - 1 SD" if z < -1 else "above mean + 1 SD" if z > 1 else "within mean +- 1 SD"),
           "keaveny2020_fragile": fragile if sex is None else {sex: fragile[sex]}}
    if sex is not None:
        out["classification"] = (f"{'fragile' if fragile[sex] else 'not fragile'} by Keaveny 2020's {sex} "
                                 f"threshold ({kv[sex]:g} kN)")
    else:
        out["classification"] = "; ".join(f"{'fragile' if fragile[s] else 'not fragile'} by the {s} threshold "
                                          f"({kv[s]:g} kN)" for s in ("female", "male"))
    return out


# --- the study ------------------------------------------------------------------------
def run_fall(ctx) -> dict:
    """``[fall]``: bone -> mesh -> materials -> displacement-controlled solve ->
    reaction, strain-based failure load, classification, outputs, manifest."""
    from ..fe.assembly import element_strains, element_volumes
    from ..fe.recovery import point_fields_at
    from ..io.stl import write_stl
    from ..runner import (FEState, _done, _stage, bone_surface_stage, fe_material_stage, fe_mesh_stage,
                          _manifest, write_json)
    st, d = ctx.study, ctx.out
    f = st.fall
    fe = FEState()
    fe.surf = bone_surface_stage(ctx)
    fe_mesh_stage(ctx, fe)
    fe.mesh = fe.mesh_ct  # no registration: the femur stays in its own frame
    fe_material_stage(ctx, fe)
    mesh, mat = fe.mesh, fe.mat
    write_stl(d / "model" / "bone.stl", mesh.points, mesh.surface_faces)

    t = _stage(ctx, "fall")
    g, frame = femur_fall_geometry(fe.surf, st.bone.body_side)
    P, F = mesh.points, mesh.surface_faces
    held = trochanter_nodes(P, F, g, radius_m=f.trochanter_radius_mm * 1e-3, cone_deg=f.trochanter_cone_deg)
    moved = head_cap_nodes(P, F, g, cap_deg=f.head_cap_deg)
    for name, nodes in (("greater-trochanter support", held), ("femoral-head cap", moved)):
        if len(nodes) < 6:
            raise GeometryError(f"{st.bone.source_name}: the {name} has {len(nodes)} surface node(s) (< 6): the "
                                f"mesh is too coarse for it ([mesh] size_mm = {st.mesh.size_mm:g}) or the "
                                "landmarks are off; enlarge [fall] trochanter_radius_mm / head_cap_deg")
    delta = f.displacement_fraction * g.distance
    ctx.progress(f"head tip - trochanter {g.distance * 1e3:.1f} mm: head cap ({len(moved)} nodes) moved "
                 f"{delta * 1e3:.2f} mm towards the trochanter ({len(held)} nodes fixed)")
    D = mat.elasticity_matrices()
    sol = displacement_controlled_solve(P, mesh.cells, D, held, moved, delta * g.direction,
                                        backend=st.run.solver, components=f.head_constraint)
    bal = reaction_balance(P, sol)
    ctx.progress(f"reaction {bal['moved_force_magnitude_N'] / 1e3:.2f} kN (along the displacement "
                 f"{bal['moved_force_along_displacement_N'] / 1e3:.2f} kN); imbalance force "
                 f"{bal['force_imbalance_rel']:.1e}, moment {bal['moment_imbalance_rel']:.1e}")

    # strain-based failure load
    strain = element_strains(P, mesh.cells, sol.U)
    risk = element_risk_factor(strain, tension=f.tension_limit, compression=f.compression_limit)
    vol = np.abs(element_volumes(P, mesh.cells))
    from scipy.spatial import cKDTree
    k4 = 4
    centroids = P[mesh.cells[:, :k4]].mean(axis=1)
    dist, _ = cKDTree(P[np.concatenate([held, moved])]).query(centroids)
    eligible = dist > f.exclude_near_supports_mm * 1e-3
    if f.failure_region == "surface":
        eligible &= surface_elements(mesh.cells, F)
    F_ref = bal["moved_force_magnitude_N"]
    fail = strain_failure_load(risk, vol, F_ref, critical_volume_m3=f.failure_volume_mm3 * 1e-9, eligible=eligible)
    if f.failure_volume_connected:  # one region of failed elements, not failures anywhere summed
        summed = {k: fail[k] for k in ("load_factor", "failure_load_N", "n_failed_elements")}
        con = connected_failure_load(risk, vol, mesh.cells[:, :4], F_ref,
                                     critical_volume_m3=f.failure_volume_mm3 * 1e-9, eligible=eligible)
        fail.update(con)
        fail["summed_volume_criterion"] = summed
    fail["failure_displacement_mm"] = fail["load_factor"] * delta * 1e3
    fail["mode"] = _failure_mode(strain, risk, eligible, fail["load_factor"], f)
    cls_fail = classify_fall_strength(fail["failure_load_N"], f.sex)
    cls_4 = classify_fall_strength(F_ref, f.sex)
    ctx.progress(f"strain-based failure load {fail['failure_load_N'] / 1e3:.2f} kN "
                 f"({f.failure_volume_mm3:g} mm3 beyond {100 * f.tension_limit:g} % / "
                 f"-{100 * f.compression_limit:g} %): {cls_fail['classification']}")

    # fields and the mid-neck ring
    fields = point_fields_at(P, mesh.cells, sol.U, D)
    a = neck_axis(P, g)
    ring = neck_ring(P, F, g, a)
    neck = _neck_summary(ring, fields, sol.U, P, mesh.cells, a)
    failed = eligible & (risk * fail["load_factor"] >= 1.0 - 1e-12)
    c_f = centroids[failed].mean(axis=0)
    fail["location"] = {"centroid_m": c_f, "from_head_centre_mm": float(np.linalg.norm(c_f - g.head_centre) * 1e3),
                        "along_neck_axis_mm": float((c_f - g.head_centre) @ a * 1e3),
                        "from_trochanter_mm": float(np.linalg.norm(c_f - g.trochanter) * 1e3),
                        "mean_E_GPa": float(np.mean(np.asarray(mat.E)[failed]) / 1e9)}
    _done(ctx, "fall", t)

    t = _stage(ctx, "outputs")
    from ..ct.pipeline import material_cell_data
    cd = material_cell_data(mat)
    cd.update({"risk_factor_at_4pct": risk, "failure_load_factor": np.where(risk > 0, 1 / np.maximum(risk, 1e-30),
                                                                             np.inf).clip(max=1e6),
               "failure_criterion_eligible": eligible.astype(np.uint8)})
    from ..io.vtk import write_vtu
    write_vtu(d / "model" / "mesh.vtu", P, mesh.cells, mesh.cell_type, point_data=fields, cell_data=cd,
              point_sets={"trochanter_support": held, "head_cap": moved, "neck_ring": ring["nodes"]})
    s_curve, v_curve = failure_curve(risk, vol, eligible)
    results = {
        "scenario": "sideways fall onto the greater trochanter (seed 002), displacement-controlled, linear",
        "geometry": g.as_dict(), "femur_frame": frame,
        "boundary_conditions": {
            "trochanter_support": {"nodes": int(len(held)), "radius_mm": f.trochanter_radius_mm,
                                   "normal_cone_deg": f.trochanter_cone_deg, "constraint": "u = 0 (x, y, z)"},
            "head_cap": {"nodes": int(len(moved)), "cap_deg": f.head_cap_deg, "shell_radii": HEAD_SHELL,
                         "constraint": ("u . direction = displacement, tangential free (frictionless plate)"
                                        if f.head_constraint == "along" else
                                        "u = displacement (x, y, z), a bonded rigid plate")},
            "displacement_fraction": f.displacement_fraction, "displacement_mm": delta * 1e3,
            "seed002_displacement_mm": 3.3},
        "reaction": {**bal, "label": "002's fracture-load figure: the reaction at the prescribed displacement"},
        "strain_failure": {**fail, "tension_limit": f.tension_limit, "compression_limit": f.compression_limit,
                           "exclude_near_supports_mm": f.exclude_near_supports_mm,
                           "eligible_volume_mm3": float(vol[eligible].sum() * 1e9),
                           "criterion": (f"load at which the {REGION_WORDS[f.failure_volume_connected]} "
                                         "of elements (centroid strains) whose "
                                         f"risk factor max(e1/{f.tension_limit:g}, -e3/{f.compression_limit:g}) "
                                         f">= 1 reaches {f.failure_volume_mm3:g} mm3, elements within "
                                         f"{f.exclude_near_supports_mm:g} mm of the constrained nodes excluded, "
                                         f"{'surface' if f.failure_region == 'surface' else 'all'} elements "
                                         "(limits: Schileo et al. 2008 after Bayraktar et al. 2004)")},
        "classification": {"strain_failure_load": cls_fail, "reaction_at_displacement": cls_4},
        "neck": neck,
        "published": PUBLISHED,
        "material": {"law": mat.law, "citation": mat.citation,
                     "virtual_density": (ctx.info.get("materials") or {}).get(st.material.law or "", {}).get(
                         "virtual_density") if st.material.law else None},
        "model": {"n_nodes": int(len(P)), "n_elements": int(len(mesh.cells)),
                  "element": {4: "tet4", 10: "tet10"}[mesh.cells.shape[1]], "n_dof": int(3 * len(P)),
                  "mesh": mesh.meta},
        "solver": sol.timings,
        "failure_curve": {"load_kN": (s_curve[:2000] * F_ref / 1e3), "failed_volume_mm3": v_curve[:2000] * 1e9},
    }
    (d / "results").mkdir(exist_ok=True)
    write_json(d / "results" / "fall.json", results)
    _write_summary_csv(d / "results" / "fall_summary.csv", results)
    figs = []
    if st.output.report:
        figs = _write_report(d, results, mesh, fields, s_curve * F_ref, v_curve, f)
    _done(ctx, "outputs", t)
    summary = {"study": {"name": st.study.name, "title": st.study.title, "source": st.source},
               "fall": {k: results[k] for k in ("reaction", "strain_failure", "classification", "neck")},
               "model": results["model"], "material": results["material"],
               "timings_s": dict(ctx.timings), "warnings": list(ctx.warnings)}
    write_json(d / "results" / "summary.json", summary)
    if (d / "loads").is_dir() and not any((d / "loads").iterdir()):
        (d / "loads").rmdir()  # _begin's folder: a fall has no musculoskeletal loads
    outputs = ["model/mesh.vtu", "model/bone.stl", "results/fall.json", "results/fall_summary.csv",
               "results/summary.json"] + figs
    return _manifest(ctx, outputs=outputs, extra={"fall": {k: results[k] for k in (
        "boundary_conditions", "reaction", "strain_failure", "classification")}})


def _failure_mode(strain, risk, eligible, s_fail, f) -> dict:
    """Tensile or compressive: which limit the failed elements reached."""
    from ..fe.recovery import principal_values
    failed = eligible & (risk * s_fail >= 1.0 - 1e-12)
    p = principal_values(strain[failed])
    comp = (-p[:, 2] / f.compression_limit) >= (p[:, 0] / f.tension_limit)
    return {"compressive_elements": int(comp.sum()), "tensile_elements": int((~comp).sum()),
            "mode": "compressive" if comp.sum() >= (~comp).sum() else "tensile"}


def _neck_summary(ring, fields, U, P, cells, axis) -> dict:
    """Peak compressive strains on the mid-neck surface ring: the min principal
    strain and the strain along the neck axis (normal to the section, 002's
    measure), with the aspect where each peaks and the inferior (medial) value."""
    from ..fe.recovery import nodal_strains, voigt_to_tensor
    nodes = ring["nodes"]
    if not len(nodes):
        return {"n_nodes": 0, "note": "no surface nodes in the mid-neck band"}
    e_min = fields["e_min_principal_ue"][nodes]
    eps = voigt_to_tensor(nodal_strains(P, cells, U)[nodes])
    e_ax = np.einsum("i,nij,j->n", axis, eps, axis) * 1e6
    ang = ring["angle_deg"]
    k, j = int(np.argmin(e_min)), int(np.argmin(e_ax))
    inf = int(np.argmin(np.abs(((ang - 180.0) + 180.0) % 360.0 - 180.0)))
    return {"n_nodes": int(len(nodes)), "axis": axis, "section_from_head_centre_radii": NECK_SECTION_RADII,
            "min_principal_ue": float(e_min[k]), "min_principal_aspect": aspect_name(float(ang[k])),
            "min_principal_angle_deg": float(ang[k]),
            "min_axial_ue": float(e_ax[j]), "min_axial_aspect": aspect_name(float(ang[j])),
            "max_axial_ue": float(e_ax.max()),
            "inferior_axial_ue": float(e_ax[inf]), "inferior_min_principal_ue": float(e_min[inf]),
            "seed002_medial_neck_ue": PUBLISHED["seed002_medial_neck_ue"]["value"],
            "label_seed002": PUBLISHED["seed002_medial_neck_ue"]["label"],
            "ring_angles_deg": ang, "ring_axial_ue": e_ax, "ring_min_principal_ue": e_min}


def _write_summary_csv(path: Path, r: dict) -> None:
    rea, fl, cl, nk = r["reaction"], r["strain_failure"], r["classification"], r["neck"]
    rows = [
        ("head displacement", r["boundary_conditions"]["displacement_mm"], "mm", "ours (4 % of head tip - GT)"),
        ("head displacement", 3.3, "mm", PUBLISHED["seed002_reaction_kN"]["label"]),
        ("reaction at the displacement (magnitude)", rea["moved_force_magnitude_N"] / 1e3, "kN", "ours"),
        ("reaction along the displacement", rea["moved_force_along_displacement_N"] / 1e3, "kN", "ours"),
        ("reaction at 4 % displacement", 14.6, "kN", PUBLISHED["seed002_reaction_kN"]["label"]),
        ("stiffness", rea["stiffness_N_per_mm"], "N/mm", "ours"),
        ("reaction imbalance head vs trochanter (force)", rea["force_imbalance_rel"], "relative", "check"),
        ("strain-based failure load", fl["failure_load_N"] / 1e3, "kN", fl["criterion"]),
        ("first-element failure load", fl["first_element_load_N"] / 1e3, "kN", "Schileo 2008's first-point rule"),
    ]
    if "summed_volume_criterion" in fl:
        rows.append(("strain-based failure load, failed volume summed anywhere",
                     fl["summed_volume_criterion"]["failure_load_N"] / 1e3, "kN",
                     f"the same volume over scattered elements ({fl['n_regions']} regions at the connected load)"))
    rows += [
        ("failure mode", fl["mode"]["mode"], "", "ours"),
        ("classification (strain-based load)", cl["strain_failure_load"]["classification"], "", "ours"),
        ("Eckstein 2004 z-score (strain-based load)", cl["strain_failure_load"]["eckstein2004_z"], "SD",
         PUBLISHED["eckstein2004_side_fall_kN"]["label"]),
        ("cadaver side-fall strength", 3.9, "kN", PUBLISHED["eckstein2004_side_fall_kN"]["label"] + ", SD 1.7"),
        ("fragile threshold, women", 3.0, "kN", PUBLISHED["keaveny2020_fragile_kN"]["label"]),
        ("fragile threshold, men", 3.5, "kN", PUBLISHED["keaveny2020_fragile_kN"]["label"]),
    ]
    if nk.get("n_nodes"):
        rows += [("mid-neck min principal strain", nk["min_principal_ue"], "µε",
                  f"ours, {nk['min_principal_aspect']}"),
                 ("mid-neck axial strain, most compressive", nk["min_axial_ue"], "µε",
                  f"ours, {nk['min_axial_aspect']}"),
                 ("mid-neck axial strain, inferior (medial) aspect", nk["inferior_axial_ue"], "µε", "ours"),
                 ("medial-neck compressive strain", -10467, "µε", PUBLISHED["seed002_medial_neck_ue"]["label"])]
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["quantity", "value", "unit", "source"])
        for q, v, u, s in rows:
            w.writerow([q, f"{v:.6g}" if isinstance(v, float) else v, u, s])


def _write_report(d: Path, r: dict, mesh, fields, load_N, vol_m3, f) -> list[str]:
    import html
    from ..report import _plt
    plt = _plt()
    rep = d / "report"
    rep.mkdir(exist_ok=True)
    fig, ax = plt.subplots(1, 2, figsize=(12, 4.6))
    ax[0].plot(load_N / 1e3, vol_m3 * 1e9, color="k", lw=1.5)
    ax[0].axhline(f.failure_volume_mm3, color="0.5", ls=":", lw=1)
    fl = r["strain_failure"]["failure_load_N"] / 1e3
    ax[0].axvline(fl, color="tab:red", lw=1.5, label=f"ours: strain-based {fl:.2f} kN"
                  + (" (one connected region)" if "summed_volume_criterion" in r["strain_failure"] else ""))
    if "summed_volume_criterion" in r["strain_failure"]:
        fs = r["strain_failure"]["summed_volume_criterion"]["failure_load_N"] / 1e3
        ax[0].axvline(fs, color="tab:red", ls=":", lw=1, label=f"volume summed anywhere: {fs:.2f} kN")
    ax[0].axvline(r["reaction"]["moved_force_magnitude_N"] / 1e3, color="tab:blue", lw=1.5,
                  label=f"ours: reaction at 4 % ({r['reaction']['moved_force_magnitude_N'] / 1e3:.1f} kN)")
    ax[0].axvspan(3.9 - 1.7, 3.9 + 1.7, color="tab:green", alpha=0.15, label="Eckstein 2004: 3.9 ± 1.7 kN")
    ax[0].axvline(3.0, color="tab:purple", ls="--", lw=1, label="Keaveny 2020 fragile: 3.0 kN (F)")
    ax[0].axvline(3.5, color="tab:purple", ls=":", lw=1, label="Keaveny 2020 fragile: 3.5 kN (M)")
    ax[0].axvline(14.6, color="0.4", ls="-.", lw=1, label="002: 14.6 kN (another subject, 002's method)")
    ax[0].set_xlabel("load (kN), the linear model scaled")
    ax[0].set_ylabel("failed volume (mm³)")
    ax[0].set_ylim(0, max(5 * f.failure_volume_mm3, 1.0))
    ax[0].set_xlim(0, max(16.0, 1.1 * r["reaction"]["moved_force_magnitude_N"] / 1e3))
    ax[0].legend(fontsize=7)
    ax[0].grid(alpha=0.3)
    # strain map: surface nodes seen along the head-trochanter direction's normal (frontal view)
    g = r["geometry"]
    u = np.asarray(g["direction"])
    y = np.asarray(r["femur_frame"]["axes_rows_x_y_z"])[1]
    up = y - (y @ u) * u
    up /= np.linalg.norm(up)
    nodes = np.unique(mesh.surface_faces)
    h = np.asarray(g["head_centre_m"])
    nodes = nodes[np.linalg.norm(mesh.points[nodes] - h, axis=1) < 1.6 * g["head_tip_to_trochanter_mm"] * 1e-3]
    p = mesh.points[nodes] - h
    view = np.cross(u, up)
    order = np.argsort(p @ view)  # far side first: the near surface drawn on top
    s_fail = r["strain_failure"]["load_factor"]  # linear: the field at the failure load
    val = s_fail * fields["e_min_principal_ue"][nodes][order]
    sc = ax[1].scatter((p @ u)[order] * 1e3, (p @ up)[order] * 1e3, c=val, s=3, cmap="inferno",
                       vmin=-1e6 * f.compression_limit, vmax=0)
    ax[1].set_aspect("equal")
    ax[1].set_xlabel("from the head centre towards the trochanter (mm)")
    ax[1].set_ylabel("proximal (mm)")
    ax[1].set_title(f"min principal strain at the strain-based failure load ({fl:.2f} kN), µε")
    fig.colorbar(sc, ax=ax[1], shrink=0.8)
    fig.tight_layout()
    fig.savefig(rep / "fall.png", dpi=110)
    plt.close(fig)
    rea, cl, nk = r["reaction"], r["classification"], r["neck"]
    rows = [("reaction at the prescribed displacement", f"{rea['moved_force_magnitude_N'] / 1e3:.2f} kN "
             f"({r['boundary_conditions']['displacement_mm']:.2f} mm)", "14.6 kN (3.3 mm): another subject, 002's "
             "method"),
            ("strain-based failure load", f"{fl:.2f} kN ({r['strain_failure']['mode']['mode']})",
             "3.9 ± 1.7 kN: Eckstein 2004 cadaver side fall"),
            ("classification", cl["strain_failure_load"]["classification"],
             "fragile ≤ 3.0 kN women / 3.5 kN men: Keaveny 2020"),
            ("mid-neck most compressive axial strain", f"{nk.get('min_axial_ue', float('nan')):.0f} µε "
             f"({nk.get('min_axial_aspect', '')})", "-10467 µε medial neck: another subject, 002's method")]
    table = "".join(f"<tr><td>{html.escape(a)}</td><td>{html.escape(b)}</td><td>{html.escape(c)}</td></tr>"
                    for a, b, c in rows)
    mat_note = (r["material"].get("virtual_density") or {}).get("note", "")
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>sideways fall</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:2em auto}}td,th{{border:1px solid #ccc;padding:4px}}
table{{border-collapse:collapse}}</style></head><body>
<h1>Femur in a sideways fall (seed 002)</h1>
<p>{html.escape(r['scenario'])}. {html.escape(r['strain_failure']['criterion'])}.</p>
<p>Material: {html.escape(r['material']['law'])}. {html.escape(mat_note)}</p>
<table><tr><th>quantity</th><th>ours</th><th>published (labelled)</th></tr>{table}</table>
<p><img src="fall.png" width="100%"></p>
<p>Checks: reaction imbalance head vs trochanter {rea['force_imbalance_rel']:.1e} (force),
{rea['moment_imbalance_rel']:.1e} (moment).</p></body></html>"""
    (rep / "index.html").write_text(page)
    return ["report/index.html", "report/fall.png"]


__all__ = ["FallGeometry", "fall_geometry", "femur_fall_geometry", "trochanter_nodes", "head_cap_nodes",
           "displacement_controlled_solve", "reaction_balance", "element_risk_factor", "failure_curve",
           "strain_failure_load", "classify_fall_strength", "neck_axis", "neck_ring", "run_fall", "PUBLISHED"]
