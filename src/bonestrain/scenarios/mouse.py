"""Seed 004 at mouse scale: a voxel (hex8) tibia in stance, knee reaction
through a coupling to the plateau, the distal 10 % of nodes fixed, sections at
37 % and 50 % of the length with S11 ... E33 in bone axes, Mx, My, MT and the
normal force, and 004's sensitivity runs in one table.

No mouse micro-CT or hindlimb model is reachable here. The geometry is a
documented substitute: a *human* tibia surface (the LHDL right tibia) scaled
uniformly to a mouse tibia length, voxelised at micro-CT-like resolution, with
a marrow cavity carved below a stated cortical thickness and a soft-tissue slab
(10 MPa) at the proximal growth plate. It is a scaled human shape, not a mouse
tibia: no tibiofibular junction, no mouse curvature. A user with a real
micro-CT gives its label image instead ([mouse] label_image; docs/mouse.md).

Frames. The *model frame* is 004's FE frame as Table 6.1 gives it: x
posterior, y lateral, z proximal (the bone axes 1, 2, 3 of 004's section
output; 004 names the Mx axis "pointing posteriorly" and the My axis
"pointing laterally", and its ICP matrix A maps the musculoskeletal tibia's
x (cranial) to -x, z (lateral) to y and y (proximal) to z). For a right tibia
(posterior, lateral, proximal) is right-handed. The substitute is placed with
its origin on the long axis at its distal end. The JSON's knee location is in
004's micro-CT frame, whose origin relative to that bone is not given, so it
cannot be carried to another bone: by default the knee reference point sits
above our plateau centre (``knee_point = "above_plateau"``; 004: "located
proximally slightly ... outside the bone"); ``"json"`` uses it literally (a
label image in 004's frame). Forces and moments keep their components (the
axes are the same by the assumption above).

Sections on a voxel mesh: the plane is snapped to the mid-plane of the voxel
layer at the level, and the stresses of the cut elements (hex8 with Wilson's
incompatible modes recovered element by element, as they were condensed in
the stiffness) are integrated with 2 x 2 Gauss points on that mid-plane: exact
for the element's stress field on a rectangular voxel (bilinear displacement
gradients, linear incompatible-mode gradients; the moment integrand is
quadratic). The resultants differ from the statics of the loads above the
plane only by the discretisation error of the stress field, which every run
reports (issue 11: within 1 %).
"""
from __future__ import annotations

import csv
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from ..errors import GeometryError, InputError

# --- defaults, each with where it comes from ---------------------------------
#: C57BL/6 adult mouse tibia ~16-18 mm (the issue's range; mesh.surface's
#: plausibility table widens it to 14-20 mm): the middle.
MOUSE_TIBIA_LENGTH_MM = 17.0
#: voxel edge: micro-CT of mouse bones is scanned at 5-20 um and FE models are
#: often coarsened; 60 um keeps the run to a few minutes here (87k hex8, 346k
#: DOF; 50 um: 152k hex8, 580k DOF, 222 s per factorization on this shared
#: machine) and leaves 3 voxels across the cortex (``cortex_mm``).
VOXEL_MM = 0.06
#: mid-diaphyseal cortical thickness of an adult mouse tibia, order 0.2 mm
#: (0.18 = 3 voxels: a stated default of this substitute, not a measurement;
#: the scaled human tibia's own cortex, ~5 mm x 0.045, is of the same size).
CORTEX_MM = 0.18
#: proximal growth plate: a flat slab this far below the most proximal point
#: and this thick (mouse growth plates are ~0.1-0.15 mm thick at 12-16 weeks;
#: the epiphysis above it under 1 mm high): stated defaults, not 004's numbers
#: (004 segments the plates from its micro-CT).
GROWTH_PLATE_BELOW_TOP_MM = 0.8
GROWTH_PLATE_MM = 0.15
#: 004: bone E 17 GPa (sensitivity 21 GPa), soft tissue 10 MPa, nu 0.3.
E_BONE_PA, E_BONE_COMPARE_PA, E_SOFT_PA, NU = 17e9, 21e9, 10e6, 0.3
#: 004: the most distal 10 % of nodes fixed; the smaller support of the
#: sensitivity table: 5 % (the brief's choice; 004 varied the plateau area).
FIXED_FRACTION, FIXED_FRACTION_COMPARE = 0.10, 0.05
#: knee reference point this far above the plateau centre (004 Fig 2.13 shows
#: it just outside the bone; ~ a mouse femoral condyle radius): stated default.
KNEE_ABOVE_PLATEAU_MM = 0.5
#: plateau contact areas: a disc on each compartment (centres at +-1/4 of the
#: plateau's medio-lateral width from its centre), radius this fraction of the
#: width; the smaller area of the sensitivity table halves it (area / 4; 004
#: Fig 2.16 shows a smaller area without its size).
PATCH_RADIUS_FRACTION, PATCH_RADIUS_COMPARE_FRACTION = 0.2, 0.1
#: the plateau is looked for in the top 10 % of the length.
PLATEAU_DEPTH_FRACTION = 0.10
#: 004: muscle forces at their attachment node, spread over the nodes within
#: ~0.07 mm; at least 1.5 voxel edges here so that a flat face has >= 3 nodes.
MUSCLE_PATCH_RADIUS_MM = 0.07
#: 004: "muscles that at one point during the stance phase produced forces
#: above 0.05 N".
MIN_MUSCLE_FORCE_N = 0.05
#: 004's single-muscle sensitivity removed M. semitendinosus.
REMOVE_MUSCLE = "ST"
#: 004's sections (% of the length from the proximal end).
SECTIONS = (0.37, 0.50)
#: a muscle attachment snapped farther than this to the surface is reported.
MAX_SNAP_MM = 0.5

REGION_BONE, REGION_SOFT = 0, 1
SECTION_COLUMNS = ("N", "Vx", "Vy", "Mx", "My", "T")
VOIGT = ("11", "22", "33", "23", "13", "12")  # fe.assembly's order xx yy zz yz xz xy


# ---------------------------------------------------------------------------
# loads: 004's Table 6.1 (knee) and an optional muscle table
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class KneeLoads:
    """The knee reaction on the tibia per time point, 004's FE frame, SI."""
    time_points: tuple
    force: np.ndarray  # (t, 3) N
    moment: np.ndarray  # (t, 3) N m, about ``location``
    location: np.ndarray  # (3,) m
    meta: dict = field(default_factory=dict)


def read_knee_loads(path) -> KneeLoads:
    """The JSON of reference/mouse_fe_inputs.json: ``knee_joint_location`` (m),
    ``knee_reaction`` {TP: {F: [3], M: [3]}}, ``units`` {length m, force N,
    moment N m}. Errors name the file and the key."""
    p = Path(path)
    try:
        doc = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(f"{p}: cannot read the knee-load JSON ({exc})") from None
    units = doc.get("units", {})
    want = {"length": "m", "force": "N", "moment": "N m"}
    for k, u in want.items():
        if units.get(k, u) != u:
            raise InputError(f"{p}: units.{k} = {units[k]!r}: expected {u!r} (SI, as 004's Table 6.1)")
    loc = np.asarray(doc.get("knee_joint_location", []), float)
    if loc.shape != (3,) or not np.isfinite(loc).all():
        raise InputError(f"{p}: knee_joint_location: expected [x, y, z] in m, got {doc.get('knee_joint_location')!r}")
    if np.abs(loc).max() > 0.1:
        raise InputError(f"{p}: knee_joint_location {loc.tolist()} is more than 0.1 m from the origin: "
                         "millimetres given as metres?")
    kr = doc.get("knee_reaction")
    if not isinstance(kr, dict) or not kr:
        raise InputError(f"{p}: knee_reaction: expected {{TP: {{F: [3], M: [3]}}}}")
    F, M = [], []
    for tp, v in kr.items():
        for key, out in (("F", F), ("M", M)):
            a = np.asarray((v or {}).get(key, []), float) if isinstance(v, dict) else np.array([])
            if a.shape != (3,) or not np.isfinite(a).all():
                raise InputError(f"{p}: knee_reaction.{tp}.{key}: expected three numbers, got "
                                 f"{(v or {}).get(key) if isinstance(v, dict) else v!r}")
            out.append(a)
    F, M = np.array(F), np.array(M)
    if np.abs(F).max() > 100:
        raise InputError(f"{p}: knee_reaction forces up to {np.abs(F).max():.3g} N: a mouse (~0.25 N body "
                         "weight) does not load its knee with more than ~20 N; forces in mN?")
    return KneeLoads(tuple(kr), F, M, loc, {"source": str(p), "frame": doc.get("frame", ""),
                                           "reported_section_moments": doc.get("reported_section_moments_E17GPa_Nm"),
                                           "reported_section_normal_force": doc.get("reported_section_normal_force_N")})


@dataclass(frozen=True)
class MuscleLoads:
    """Muscle forces on the tibia: attachment (m, 3) m and force (m, t, 3) N
    in the JSON's frame, per muscle name."""
    names: tuple
    attachment: np.ndarray
    force: np.ndarray


MUSCLE_COLUMNS = ("muscle", "time_point", "x_m", "y_m", "z_m", "fx_n", "fy_n", "fz_n")


def read_muscle_table(path, time_points) -> MuscleLoads:
    """A CSV with the columns ``muscle,time_point,x_m,y_m,z_m,fx_n,fy_n,fz_n``
    (004's Table 6.2 layout, one row per muscle and time point, the frame of
    the knee-load JSON): the attachment must be the same in every row of a
    muscle and every muscle needs every time point."""
    p = Path(path)
    try:
        rows = list(csv.DictReader(p.read_text().splitlines()))
    except OSError as exc:
        raise InputError(f"{p}: cannot read the muscle table ({exc})") from None
    if not rows or set(MUSCLE_COLUMNS) - set(rows[0]):
        have = ", ".join(rows[0]) if rows else "no rows"
        raise InputError(f"{p}: the muscle table needs the columns {', '.join(MUSCLE_COLUMNS)} (has {have})")
    names = list(dict.fromkeys(r["muscle"] for r in rows))
    tps = list(time_points)
    att = np.full((len(names), 3), np.nan)
    force = np.full((len(names), len(tps), 3), np.nan)
    for line, r in enumerate(rows, start=2):
        try:
            x = np.array([float(r[c]) for c in MUSCLE_COLUMNS[2:5]])
            f = np.array([float(r[c]) for c in MUSCLE_COLUMNS[5:]])
        except ValueError:
            raise InputError(f"{p}: line {line}: not a number in {dict(r)}") from None
        if r["time_point"] not in tps:
            raise InputError(f"{p}: line {line}: time_point {r['time_point']!r} is not one of the knee loads' "
                             f"({', '.join(tps)})")
        i, t = names.index(r["muscle"]), tps.index(r["time_point"])
        if np.isfinite(att[i]).all() and np.abs(att[i] - x).max() > 1e-9:
            raise InputError(f"{p}: line {line}: muscle {r['muscle']} attaches at {x.tolist()} here but at "
                             f"{att[i].tolist()} in an earlier row (one attachment per muscle)")
        att[i] = x
        force[i, t] = f
    missing = [(names[i], tps[t]) for i, t in zip(*np.nonzero(np.isnan(force[..., 0])))]
    if missing:
        raise InputError(f"{p}: no row for {', '.join(f'{m} at {t}' for m, t in missing[:4])}"
                         f"{' ...' if len(missing) > 4 else ''}")
    if np.abs(att).max() > 0.1:
        raise InputError(f"{p}: attachments up to {np.abs(att).max():.3g} m from the origin: mm as m?")
    return MuscleLoads(tuple(names), att, force)


def select_muscles(muscles: MuscleLoads, *, remove: str | None = None,
                   min_force_n: float | None = None) -> np.ndarray:
    """Indices of the muscles kept: without ``remove`` and, with
    ``min_force_n``, only those whose force exceeds it at some time point
    (004's two muscle sensitivities)."""
    keep = np.ones(len(muscles.names), bool)
    if remove is not None:
        if remove not in muscles.names:
            raise InputError(f"[mouse] remove_muscle = {remove!r}: not in the muscle table "
                             f"({', '.join(muscles.names)})")
        keep[muscles.names.index(remove)] = False
    if min_force_n is not None:
        keep &= np.linalg.norm(muscles.force, axis=2).max(axis=1) > min_force_n
    return np.flatnonzero(keep)


# ---------------------------------------------------------------------------
# geometry: the substitute (a scaled surface) or a label image, as voxel hex8
# ---------------------------------------------------------------------------
def model_frame_rotation(anat_axes: np.ndarray) -> np.ndarray:
    """Rows (posterior, lateral, proximal) of a right tibia from the
    anatomical frame's rows (x anterior, y proximal, z right = lateral)."""
    a = np.asarray(anat_axes, float)
    return np.stack([-a[0], a[2], a[1]])


def substitute_points(points_m: np.ndarray, anat_axes: np.ndarray, distal_centre, *,
                      length_mm: float) -> tuple[np.ndarray, float]:
    """Surface points (m, any frame) -> model frame in mm, uniformly scaled so
    that the extent along the long axis is ``length_mm``; origin on the long
    axis (through the distal articular centre) at the distal end. Returns the
    points and the scale factor."""
    R = model_frame_rotation(anat_axes)
    x = (np.asarray(points_m, float) - np.asarray(distal_centre, float)) @ R.T
    extent = float(np.ptp(x[:, 2]))
    if not extent > 0:
        raise GeometryError("substitute tibia: the surface has no extent along its long axis")
    s = length_mm * 1e-3 / extent
    x = x * s * 1e3
    x[:, 2] -= x[:, 2].min()
    return x, s


@dataclass(frozen=True)
class VoxelBone:
    points: np.ndarray  # (n, 3) m, model frame
    cells: np.ndarray  # (m, 8) hex8, VTK order
    region: np.ndarray  # (m,) REGION_BONE | REGION_SOFT
    voxel_m: float
    z_top: float  # m, most proximal node
    z_bottom: float  # m, most distal node
    info: dict

    @property
    def length(self) -> float:
        return self.z_top - self.z_bottom


def voxel_bone_from_grids(bone: np.ndarray, soft: np.ndarray, geom, info: dict) -> VoxelBone:
    """Hex8 from the bone and soft-tissue voxels (bool [k, j, i] on ``geom``,
    mm, axis-aligned with the model frame)."""
    from ..ct.surface import voxel_hex_mesh
    from ..ct.volume import Mask
    if not np.allclose(geom.direction, np.eye(3), atol=1e-6):
        raise InputError("voxel bone: the image axes must be the model frame's (direction = identity: "
                         "x posterior, y lateral, z proximal); resample the label image")
    solid = bone | soft
    pts, cells = voxel_hex_mesh(Mask(solid, geom))
    kji = np.argwhere(solid)  # voxel_hex_mesh's cell order
    region = np.where(soft[tuple(kji.T)], REGION_SOFT, REGION_BONE).astype(np.int8)
    pts, (cells, region) = _largest_connected(pts, cells, region, info)
    return VoxelBone(pts, cells, region, float(geom.spacing[2]) * 1e-3, float(pts[:, 2].max()),
                     float(pts[:, 2].min()), info)


def _largest_connected(pts, cells, region, info):
    """Keep the largest node-connected piece (a voxelised thin wall can leave
    islands that would be unsupported)."""
    from scipy.sparse.csgraph import connected_components
    m = len(cells)
    rows = np.repeat(np.arange(m), 8)
    G = sp.csr_matrix((np.ones(8 * m), (rows, cells.ravel())), shape=(m, len(pts)))
    n, lab = connected_components(G @ G.T, directed=False)
    if n > 1:
        big = np.bincount(lab).argmax()
        keep = lab == big
        info["islands_dropped_voxels"] = int((~keep).sum())
        cells, region = cells[keep], region[keep]
    used, inv = np.unique(cells, return_inverse=True)
    return pts[used], (inv.reshape(-1, 8), region)


def substitute_voxel_bone(points_mm: np.ndarray, faces: np.ndarray, *, voxel_mm: float = VOXEL_MM,
                          cortex_mm: float = CORTEX_MM, growth_plate_below_top_mm: float = GROWTH_PLATE_BELOW_TOP_MM,
                          growth_plate_mm: float = GROWTH_PLATE_MM, solid_epiphysis: bool = True) -> VoxelBone:
    """Voxelise a closed surface (model frame, mm): voxel centres inside the
    surface (ct.virtual.inside_surface), a marrow cavity where the depth below
    the surface exceeds ``cortex_mm`` (the LHDL surface is one closed shell,
    solid; micro-CT models have no marrow elements), kept solid above the
    growth plate when ``solid_epiphysis``; the growth-plate slab (every voxel
    of those layers, cortex included) is soft tissue."""
    from scipy import ndimage
    from ..ct.virtual import inside_surface
    from ..ct.volume import ImageGeometry
    h = float(voxel_mm)
    if cortex_mm < 2 * h:
        raise InputError(f"[mouse] cortex_mm = {cortex_mm:g} is less than two voxels ({2 * h:g} mm): refine "
                         "voxel_mm or thicken the cortex")
    lo = points_mm.min(axis=0) - 1.5 * h
    hi = points_mm.max(axis=0) + 1.5 * h
    ni, nj, nk = (int(v) for v in np.ceil((hi - lo) / h) + 1)
    geom = ImageGeometry((nk, nj, ni), np.full(3, h), lo, np.eye(3))
    inside = inside_surface(points_mm, faces, geom)
    depth = ndimage.distance_transform_edt(inside) * h  # mm to the nearest outside voxel centre
    zc = lo[2] + h * np.arange(nk)
    below_top = points_mm[:, 2].max() - zc
    slab = (below_top >= growth_plate_below_top_mm) & (below_top < growth_plate_below_top_mm + growth_plate_mm)
    if not slab.any():
        raise InputError(f"[mouse] growth_plate_mm = {growth_plate_mm:g} is thinner than a voxel layer ({h:g} mm)")
    hollow_ok = ~slab & ((below_top > growth_plate_below_top_mm) if solid_epiphysis else True)
    marrow = inside & (depth > cortex_mm + 0.5 * h) & hollow_ok[:, None, None]
    soft = inside & slab[:, None, None]
    bone = inside & ~marrow & ~soft
    info = {"voxel_mm": h, "cortex_mm": cortex_mm, "growth_plate_below_top_mm": growth_plate_below_top_mm,
            "growth_plate_mm": float(slab.sum() * h), "growth_plate_layers": int(slab.sum()),
            "solid_epiphysis": solid_epiphysis, "grid_shape_kji": list(geom.shape),
            "solid_voxels": int(inside.sum()), "marrow_voxels": int(marrow.sum()),
            "cortex_voxels_across": cortex_mm / h}
    return voxel_bone_from_grids(bone, soft, geom, info)


def label_image_voxel_bone(path, *, bone_label: int = 1, soft_label: int = 2) -> VoxelBone:
    """A real micro-CT's segmentation: labels ``bone_label`` (bone) and
    ``soft_label`` (growth plates, tibiofibular interface), world frame = the
    model frame (mm; the knee-load JSON's frame), axes aligned."""
    from ..ct.io import read_mask
    bone = read_mask(path, label=bone_label)
    soft = read_mask(path, label=soft_label, like=bone.geometry, allow_empty=True)
    return voxel_bone_from_grids(bone.data, soft.data & ~bone.data, bone.geometry,
                                 {"label_image": str(path), "voxel_mm": bone.geometry.spacing.tolist(),
                                  "bone_voxels": int(bone.data.sum()), "soft_voxels": int(soft.data.sum())})


# ---------------------------------------------------------------------------
# supports and couplings
# ---------------------------------------------------------------------------
def distal_fixed_nodes(points: np.ndarray, fraction: float) -> np.ndarray:
    """004: the most distal ``fraction`` of the length (z from the distal end)."""
    if not 0.0 < fraction < 0.5:
        raise InputError(f"[mouse] fixed_fraction = {fraction}: expected a fraction in (0, 0.5), e.g. 0.10")
    z = points[:, 2]
    return np.flatnonzero(z <= z.min() + fraction * np.ptp(z))


def upward_surface_nodes(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Nodes of the hex faces that face +z (proximally) on the boundary."""
    top = cells[:, 4:]  # VTK hex: nodes 4-7 are the +k face
    bottom = cells[:, :4]
    key = lambda f: np.sort(f, axis=1)  # noqa: E731
    tops, bots = key(top), key(bottom)
    allf = np.vstack([tops, bots])
    _, inv, cnt = np.unique(allf, axis=0, return_inverse=True, return_counts=True)
    exposed_top = cnt[inv.ravel()[:len(tops)]] == 1
    return np.unique(top[exposed_top])


def plateau_patches(points: np.ndarray, cells: np.ndarray, *, radius_fraction: float,
                    depth_fraction: float = PLATEAU_DEPTH_FRACTION) -> tuple[np.ndarray, dict]:
    """The femoral condyles' contact areas (004 Fig 2.13): upward-facing
    boundary nodes in the top ``depth_fraction`` of the length, within a disc
    (radius ``radius_fraction`` x the plateau's medio-lateral width, in the
    transverse plane) about each compartment centre at +-1/4 of that width
    from the plateau centre along y (lateral)."""
    z = points[:, 2]
    L = float(np.ptp(z))
    up = upward_surface_nodes(points, cells)
    up = up[z[up] >= z.max() - depth_fraction * L]
    if len(up) < 6:
        raise GeometryError(f"plateau: only {len(up)} upward-facing nodes in the top {100 * depth_fraction:g} %")
    xy = points[up, :2]
    centre = xy.mean(axis=0)
    width = float(np.ptp(xy[:, 1]))
    r = radius_fraction * width
    out, info = [], {"plateau_centre_m": [*centre.tolist(), float(z[up].max())], "ml_width_m": width,
                     "radius_m": r}
    for name, sgn in (("lateral", 1.0), ("medial", -1.0)):
        c = centre + np.array([0.0, sgn * 0.25 * width])
        sel = up[np.linalg.norm(xy - c, axis=1) <= r]
        if len(sel) < 3:
            raise GeometryError(f"plateau: the {name} contact area (radius {1e3 * r:.2f} mm) holds {len(sel)} "
                                "nodes; raise [mouse] patch_radius_fraction or refine the voxels")
        info[f"{name}_nodes"] = int(len(sel))
        out.append(sel)
    return np.unique(np.concatenate(out)), info


def surface_nodes(cells: np.ndarray) -> np.ndarray:
    """Nodes on the boundary of a hex8 mesh (faces used by one element)."""
    faces = cells[:, [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]]]
    f = np.sort(faces.reshape(-1, 4), axis=1)
    _, inv, cnt = np.unique(f, axis=0, return_inverse=True, return_counts=True)
    return np.unique(faces.reshape(-1, 4)[cnt[inv.ravel()] == 1])


def muscle_load_matrix(points: np.ndarray, cells: np.ndarray, attachments: np.ndarray, *,
                       radius_m: float) -> tuple[np.ndarray, np.ndarray, list]:
    """(3n, 3 m) unit loads: each attachment snapped to its nearest surface
    node, its force spread (RBE3, force only) over the surface nodes within
    ``radius_m`` of that node (004: MPC to the neighbours within ~0.07 mm).
    Returns the loads, the snapping distances (m) and the node sets."""
    from scipy.spatial import cKDTree
    from ..fe.couplings import rbe3_load_matrix
    surf = surface_nodes(cells)
    tree = cKDTree(points[surf])
    F = np.zeros((3 * len(points), 3 * len(attachments)))
    snap, sets = [], []
    for i, a in enumerate(attachments):
        d, j = tree.query(a)
        node = points[surf[j]]
        near = surf[tree.query_ball_point(node, radius_m)]
        F[:, 3 * i:3 * i + 3] = rbe3_load_matrix(points, near, node)[:, :3]
        snap.append(float(d))
        sets.append(near)
    return F, np.array(snap), sets


# ---------------------------------------------------------------------------
# stiffness (two regions: K = E_bone K_bone(1) + E_soft K_soft(1))
# ---------------------------------------------------------------------------
def region_stiffness(points: np.ndarray, cells: np.ndarray, region: np.ndarray, nu: float = NU) -> dict:
    """Unit-modulus stiffness of each region (hex8, incompatible modes): any
    pair of moduli is a weighted sum, without a second assembly. Voxels are
    congruent: when every element is a translate of the first (a regular
    grid), its element matrix is computed once and scattered for all
    (fe.assembly's own scatter), else each element is integrated."""
    from ..fe.assembly import stiffness_matrix
    from ..fe.materials import isotropic_D
    D1 = isotropic_D(1.0, nu).reshape(6, 6)
    out = {}
    for reg in (REGION_BONE, REGION_SOFT):
        sel = region == reg
        if not sel.any():
            out[reg] = sp.csr_matrix((3 * len(points), 3 * len(points)))
        elif congruent_voxels(points, cells[sel]):
            out[reg] = translated_stiffness(points, cells[sel], D1)
        else:
            out[reg] = stiffness_matrix(points, cells[sel], D1, incompatible_modes=True)
    return out


def congruent_voxels(points: np.ndarray, cells: np.ndarray, rtol: float = 1e-9) -> bool:
    """Every element's corners minus its first corner equal the first element's."""
    X = points[cells]
    rel = X - X[:, :1]
    return bool(np.abs(rel - rel[:1]).max() <= rtol * np.abs(rel[0]).max())


def translated_stiffness(points: np.ndarray, cells: np.ndarray, D: np.ndarray) -> sp.csr_matrix:
    """K of congruent hex8 (incompatible modes) from one element matrix."""
    from ..fe.assembly import CHUNK, _hex8_incompatible_blocks, _scatter
    Ke = next(_hex8_incompatible_blocks(points, cells[:1], np.broadcast_to(D, (1, 6, 6))))[1][0]

    def blocks():
        for s0 in range(0, len(cells), CHUNK):
            sl = slice(s0, min(len(cells), s0 + CHUNK))
            yield sl, np.broadcast_to(Ke, (sl.stop - sl.start, 24, 24))
    return _scatter(cells, blocks(), 3 * len(points))


def combined_stiffness(Kr: dict, e_bone: float, e_soft: float) -> sp.csr_matrix:
    return (e_bone * Kr[REGION_BONE] + e_soft * Kr[REGION_SOFT]).tocsr()


def element_D(region: np.ndarray, e_bone: float, e_soft: float, nu: float = NU) -> np.ndarray:
    from ..fe.materials import isotropic_D
    E = np.where(region == REGION_SOFT, e_soft, e_bone)
    return isotropic_D(E, nu).reshape(-1, 6, 6)


# ---------------------------------------------------------------------------
# sections of a voxel mesh
# ---------------------------------------------------------------------------
def hex8_strain_operator(points: np.ndarray, cells: np.ndarray, D: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """(c, q, 6, 24) strain operators at natural points ``xi`` (q, 3) of hex8
    elements with the incompatible modes of fe.assembly (Wilson et al. 1973,
    Taylor et al. 1976 correction) recovered from the element's displacements
    as they were condensed: alpha = -K_aa^-1 K_au u, eps = B u + G alpha.
    At the centre G = 0 (dP/dxi = -2 xi), so centroid strains need no recovery."""
    from ..fe.assembly import hex8_incompatible_modes, shape_gradients, strain_displacement
    from ..fe.elements import HEX8 as el
    D = np.broadcast_to(D, (len(cells), 6, 6))
    _, Kua, Kaa, G_at = hex8_incompatible_modes(points, cells, D)
    H = np.linalg.solve(Kaa, Kua.transpose(0, 2, 1))  # (m, 9, 24): alpha = -H u
    dNdx_x, det_x = shape_gradients(points, cells, el, np.asarray(xi, float))
    Bx = strain_displacement(dNdx_x)
    out = np.empty_like(Bx)
    for q, x in enumerate(np.asarray(xi, float)):
        out[:, q] = Bx[:, q] - np.matmul(G_at(x, det_x[:, q]), H)
    return out


@dataclass(frozen=True)
class VoxelSection:
    """A transverse cut through the mid-plane of one voxel layer."""
    level: float  # requested, fraction of the length from the proximal end
    level_snapped: float
    z: float  # m, the plane
    elements: np.ndarray  # (c,) cut elements
    area: float
    centroid: np.ndarray  # (3,) m
    frame: object  # post.sites.SectionFrame (e1 x posterior, e2 y lateral, e3 z proximal)
    resultant_op: sp.csr_matrix  # (6, n_dof): U -> N, Vx, Vy, Mx, My, T about the centroid
    centre_strain_op: np.ndarray  # (c, 6, 24) element-centre strain operators
    centre_points: np.ndarray  # (c, 3)


def voxel_section(points: np.ndarray, cells: np.ndarray, D: np.ndarray, level: float) -> VoxelSection:
    """The section at ``level`` (0 = most proximal node, 1 = most distal),
    snapped to the mid-plane of the voxel layer that holds it. Resultants of
    the traction sigma e3 on the distal part's face (N > 0 tension, the
    convention of post.sections), 2 x 2 Gauss points per cut element."""
    from ..fe.assembly import element_dofs
    from ..post.sites import SectionFrame
    z = points[:, 2]
    zt, zb = float(z.max()), float(z.min())
    L = zt - zb
    zc = z[cells].mean(axis=1)
    zlo = z[cells].min(axis=1)
    zhi = z[cells].max(axis=1)
    target = zt - level * L
    layer = np.flatnonzero((zlo <= target) & (zhi > target))
    if len(layer) == 0:
        raise GeometryError(f"section at {100 * level:g} % does not cut the mesh")
    zp = float(np.median(zc[layer]))
    el = np.flatnonzero(np.abs(zc - zp) < 1e-3 * (zhi - zlo).max())
    c = cells[el]
    g = 1 / np.sqrt(3)
    xi = np.array([[-g, -g, 0], [g, -g, 0], [g, g, 0], [-g, g, 0]], float)
    Bq = hex8_strain_operator(points, c, D[el] if D.ndim == 3 else D, xi)  # (c, 4, 6, 24)
    from ..fe.elements import HEX8
    N, dN = HEX8.shape(xi)
    X = points[c]
    xq = np.einsum("qn,enj->eqj", N, X)  # (c, 4, 3)
    dx_dxi = np.einsum("qn,enj->eqj", dN[:, :, 0], X)
    dx_deta = np.einsum("qn,enj->eqj", dN[:, :, 1], X)
    w = np.linalg.norm(np.cross(dx_dxi, dx_deta), axis=-1)  # (c, 4) Gauss weights are 1
    area = float(w.sum())
    cen = (w[..., None] * xq).sum(axis=(0, 1)) / area
    Dq = np.broadcast_to(D[el] if D.ndim == 3 else D, (len(el), 6, 6))
    S = np.matmul(Dq[:, None], Bq)  # (c, 4, 6, 24) stress operators, Voigt xx yy zz yz xz xy
    # traction on the plane normal e3 = z: (sxz, syz, szz)
    T = S[:, :, [4, 3, 2]]  # (c, 4, 3, 24)
    r = xq - cen
    M = np.cross(r[:, :, :, None], T, axis=2)  # (c, 4, 3, 24): r x t per DOF column
    W = np.concatenate([T[:, :, [2, 0, 1]], M], axis=2) * w[:, :, None, None]  # N, Vx, Vy, Mx, My, T
    blocks = W.sum(axis=1)  # (c, 6, 24)
    dofs = element_dofs(c)
    rows = np.broadcast_to(np.arange(6)[None, :, None], blocks.shape)
    cols = np.broadcast_to(dofs[:, None, :], blocks.shape)
    op = sp.csr_matrix((blocks.ravel(), (rows.ravel(), cols.ravel())), shape=(6, 3 * len(points)))
    Bc = hex8_strain_operator(points, c, D[el] if D.ndim == 3 else D, np.zeros((1, 3)))[:, 0]
    frame = SectionFrame(cen, np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([0, 0, 1.0]), level)
    return VoxelSection(level, (zt - zp) / L, zp, el, area, cen, frame, op, Bc, X.mean(axis=1))


def section_strains_stresses(sec: VoxelSection, cells: np.ndarray, D: np.ndarray, U: np.ndarray) -> dict:
    """Element-centre strains E11 ... E33 and stresses S11 ... S33 (shears:
    engineering strains, as Abaqus reports them; C3D8R's one value per element)
    in bone axes = model axes, each (c, k) for U (n_dof, k)."""
    from ..fe.assembly import element_dofs
    dofs = element_dofs(cells[sec.elements])
    Ue = U[dofs]  # (c, 24, k)
    eps = np.matmul(sec.centre_strain_op, Ue)  # (c, 6, k)
    Dq = np.broadcast_to(D[sec.elements] if D.ndim == 3 else D, (len(sec.elements), 6, 6))
    sig = np.matmul(Dq, eps)
    out = {}
    for i, v in enumerate(VOIGT):
        out[f"E{v}"] = eps[:, i]
        out[f"S{v}"] = sig[:, i]
    return out


def section_check(fe: np.ndarray, statics: np.ndarray) -> dict:
    """Worst relative difference of the stress resultants from the statics
    (6, t): forces by the largest |F| over the time points and moments by the
    largest |M| (as runner.sections_stage), and per time point by its own
    (floored at 1e-3 of the largest: a time point without force has none to compare)."""
    f_peak = np.linalg.norm(statics[:3], axis=0).max()
    m_peak = np.linalg.norm(statics[3:], axis=0).max()
    err = np.abs(fe - statics)
    per_f = err[:3] / np.maximum(np.linalg.norm(statics[:3], axis=0), max(1e-3 * f_peak, 1e-300))
    per_m = err[3:] / np.maximum(np.linalg.norm(statics[3:], axis=0), max(1e-3 * m_peak, 1e-300))
    return {"max_force_error_rel": float(err[:3].max() / max(f_peak, 1e-300)),
            "max_moment_error_rel": float(err[3:].max() / max(m_peak, 1e-300)),
            "max_force_error_rel_each_time_point": float(per_f.max()),
            "max_moment_error_rel_each_time_point": float(per_m.max())}


# ---------------------------------------------------------------------------
# the study: bonestrain run example:mouse_tibia_substitute
# ---------------------------------------------------------------------------
@dataclass
class MouseModel:
    """What the FE variants share: mesh, supports, couplings, unit loads."""
    bone: VoxelBone
    knee: KneeLoads
    knee_point: np.ndarray
    json_to_model: np.ndarray  # translation (m) added to the JSON's points
    patch: np.ndarray
    patch_small: np.ndarray
    patch_info: dict
    muscles: MuscleLoads | None
    muscle_sets: list
    unit_loads: np.ndarray  # (n_dof, 12 + 3 m): knee wrench (patch), knee wrench (small patch), muscles
    case_names: list


def knee_coefficients(knee: KneeLoads) -> np.ndarray:
    """(6, t) wrench [Fx Fy Fz Mx My Mz] per time point."""
    return np.vstack([knee.force.T, knee.moment.T])


def case_coefficients(mm: MouseModel, *, small_patch: bool = False, muscles: np.ndarray | None = None) -> np.ndarray:
    """(k, t) coefficients of the unit load cases for one load set: the knee
    wrench on the (small) patch and the forces of the muscles ``muscles``."""
    t = len(mm.knee.time_points)
    C = np.zeros((mm.unit_loads.shape[1], t))
    C[(6 if small_patch else 0):(12 if small_patch else 6)] = knee_coefficients(mm.knee)
    if mm.muscles is not None and muscles is not None:
        for i in muscles:
            C[12 + 3 * i:15 + 3 * i] = mm.muscles.force[i].T
    return C


def build_mouse_model(ctx, bone: VoxelBone, knee: KneeLoads, muscles: MuscleLoads | None) -> MouseModel:
    m = ctx.study.mouse
    from ..fe.couplings import rbe3_load_matrix
    pts, cells = bone.points, bone.cells
    patch, pinfo = plateau_patches(pts, cells, radius_fraction=m.patch_radius_fraction)
    small, sinfo = plateau_patches(pts, cells, radius_fraction=m.compare_patch_radius_fraction)
    pinfo["small_patch"] = {k: v for k, v in sinfo.items() if k != "plateau_centre_m"}
    if m.knee_point == "json":
        kp = knee.location.copy()
    else:
        kp = np.asarray(pinfo["plateau_centre_m"]) + np.array([0.0, 0.0, m.knee_above_plateau_mm * 1e-3])
    shift = kp - knee.location
    top = float(pts[:, 2].max())
    pinfo["knee_point_m"] = kp.tolist()
    pinfo["knee_above_top_mm"] = 1e3 * (kp[2] - top)
    pinfo["knee_from_patch_centroid_mm"] = 1e3 * float(np.linalg.norm(kp - pts[patch].mean(axis=0)))
    F = [rbe3_load_matrix(pts, patch, kp), rbe3_load_matrix(pts, small, kp)]
    names = [f"knee {c} (patch)" for c in ("Fx", "Fy", "Fz", "Mx", "My", "Mz")]
    names += [f"knee {c} (small patch)" for c in ("Fx", "Fy", "Fz", "Mx", "My", "Mz")]
    sets = []
    if muscles is not None:
        radius = max(m.muscle_patch_radius_mm * 1e-3, 1.5 * bone.voxel_m)
        Fm, snap, sets = muscle_load_matrix(pts, cells, muscles.attachment + shift, radius_m=radius)
        F.append(Fm)
        names += [f"{n} F{c}" for n in muscles.names for c in "xyz"]
        far = [f"{n} {1e3 * d:.2f} mm" for n, d in zip(muscles.names, snap) if d > MAX_SNAP_MM * 1e-3]
        if far:
            ctx.warn(f"muscle attachments far from the bone surface after the frame mapping: {', '.join(far)} "
                     f"(snapped to the nearest surface node; > {MAX_SNAP_MM:g} mm)")
        pinfo["muscle_snap_mm"] = {n: 1e3 * d for n, d in zip(muscles.names, snap)}
        pinfo["muscle_patch_radius_mm"] = 1e3 * radius
    return MouseModel(bone, knee, kp, shift, patch, small, pinfo, muscles, sets, np.hstack(F), names)


def solve_variant(ctx, mm: MouseModel, Kr: dict, *, e_bone: float, e_soft: float, fixed_fraction: float,
                  columns: np.ndarray, name: str, reuse=None):
    """Unit solutions (n_dof, len(columns)) of one material/support variant:
    one factorization (a numerical refactorization when ``reuse`` holds the
    model of the same supports), cached by content."""
    from ..cache import digest
    from ..fe.static import StaticModel
    b = mm.bone
    fixed = distal_fixed_nodes(b.points, fixed_fraction)
    dofs = (3 * fixed[:, None] + np.arange(3)).ravel()
    F = mm.unit_loads[:, columns]
    key = digest({"points": b.points, "cells": b.cells, "region": b.region, "E": [e_bone, e_soft],
                  "nu": ctx.study.mouse.nu, "fixed": fixed, "F": F, "solver": ctx.study.run.solver,
                  "element": "hex8 incompatible"})
    hit = ctx.cache.get(f"mouse_{name}", key)
    if hit is not None:
        ctx.progress(f"{name}: unit solutions from the cache")
        return np.load(hit / "U.npy"), json.loads((hit / "info.json").read_text()), None
    K = combined_stiffness(Kr, e_bone, e_soft)
    if reuse is not None and np.array_equal(reuse.fixed_dofs, np.unique(dofs)):
        secs = reuse.refactor(K)
        sm = reuse
        how = "numerical refactorization"
    else:
        sm = StaticModel.build(K, b.points, dofs, backend=ctx.study.run.solver)
        secs = sm.factor.factor_seconds
        how = "factorization"
    sol = sm.solve(F)
    info = {"factor_s": secs, "how": how, "solve_s": sol.timings["solve_s"], "n_fixed_nodes": int(len(fixed)),
            "max_relative_residual": sol.timings["max_relative_residual"], "backend": sol.timings["backend"],
            "reaction_force_N_per_unit_case": np.abs(sol.reactions.reshape(-1, 3, F.shape[1]).sum(axis=0)).max()}
    ctx.progress(f"{name}: {how} {secs:.1f} s, {F.shape[1]} load cases {sol.timings['solve_s']:.1f} s")
    U = sol.U

    def write(folder):
        np.save(folder / "U.npy", U)
        (folder / "info.json").write_text(json.dumps(info, default=float))
    ctx.cache.put(f"mouse_{name}", key, write)
    return U, info, sm


def section_results(mm: MouseModel, sec: VoxelSection, D: np.ndarray, U: np.ndarray, Fcols: np.ndarray,
                    C: np.ndarray) -> dict:
    """Stress resultants vs statics and the element-centre S/E ranges of one
    section for load coefficients C (k, t) of the unit solutions U (n, k)."""
    from ..post.sections import section_statics
    Ut = U @ C
    fe = np.asarray(sec.resultant_op @ Ut)
    statics = section_statics(mm.bone.points, Fcols @ C, sec.frame)
    ss = section_strains_stresses(sec, mm.bone.cells, D, Ut)
    return {"fe": fe, "statics": statics, "check": section_check(fe, statics),
            "min": {k: v.min(axis=0) for k, v in ss.items()}, "max": {k: v.max(axis=0) for k, v in ss.items()},
            # robust extremes: a section's min/max sit on single voxels of the staircase surface and
            # move 10-20 % between 60 and 50 um voxels (docs/mouse.md); the 2nd/98th percentiles of
            # the (equal-area) voxel values do not hang on one voxel
            "p2": {k: np.percentile(v, ROBUST_PERCENTILES[0], axis=0) for k, v in ss.items()},
            "p98": {k: np.percentile(v, ROBUST_PERCENTILES[1], axis=0) for k, v in ss.items()},
            "E33": ss["E33"], "area_mm2": sec.area * 1e6, "level_snapped": sec.level_snapped,
            "centroid_m": sec.centroid}


def _published_mouse_peaks() -> list[dict]:
    from importlib import resources
    text = resources.files("bonestrain").joinpath("data/reference/published_peak_strains.csv").read_text()
    return [r for r in csv.DictReader(text.splitlines()) if "mouse" in r.get("bone", "")]


def run_mouse(ctx) -> dict:
    """The whole seed-004 study (called by runner._run for a [mouse] table)."""
    from ..runner import _done, _manifest, _stage, bone_surface_stage, write_json
    st, d = ctx.study, ctx.out
    m = st.mouse
    for sub in ("model", "results", "report"):
        (d / sub).mkdir(exist_ok=True)
    notes = []
    # 1. geometry
    if m.label_image is None:
        from ..coupling.anatomy import tibia_frame
        surf = bone_surface_stage(ctx)
        t = _stage(ctx, "voxels")
        frame = tibia_frame(surf, st.bone.body_side)
        if st.bone.body_side != "r":
            raise InputError(f"{st.source}: [bone] side = 'l': 004's frame (x posterior, y lateral, z proximal) is "
                             "a right tibia's; mirror the surface ([bone] mirror = true with body tibia_r)")
        pts_mm, scale = substitute_points(surf.points, frame.axes, frame.landmarks["distal_articular_centre"],
                                          length_mm=m.length_mm)
        bone = substitute_voxel_bone(pts_mm, surf.faces, voxel_mm=m.voxel_mm, cortex_mm=m.cortex_mm,
                                     growth_plate_below_top_mm=m.growth_plate_below_top_mm,
                                     growth_plate_mm=m.growth_plate_mm, solid_epiphysis=m.solid_epiphysis)
        bone.info.update({"substitute": True, "surface": st.bone.source_name, "uniform_scale": scale,
                          "source_length_mm": m.length_mm / scale, "length_mm": m.length_mm})
        notes.append(f"Substitute geometry: the {Path(st.bone.source_name).name} surface (a HUMAN tibia, "
                     f"{m.length_mm / scale:.0f} mm long) scaled uniformly by {scale:.4f} to {m.length_mm:g} mm: a "
                     "scaled human shape, not a mouse tibia (no tibiofibular junction, no mouse curvature, "
                     "no fibula).")
        notes.append(f"The source surface is one closed shell (solid): a marrow cavity was carved where the depth "
                     f"exceeds the cortex ({m.cortex_mm:g} mm = {m.cortex_mm / m.voxel_mm:.1f} voxels of "
                     f"{1e3 * m.voxel_mm:g} um)" + (", the epiphysis above the growth plate kept solid"
                                                   if m.solid_epiphysis else "") + ".")
    else:
        t = _stage(ctx, "voxels")
        p = st.path("mouse", "label_image")
        ctx.input_file("label_image", p)
        bone = label_image_voxel_bone(p, bone_label=m.bone_label, soft_label=m.soft_label)
    from ..mesh.surface import BONE_LENGTH_RANGE_M
    lo, hi = BONE_LENGTH_RANGE_M[("mouse", "tibia")]
    if not lo <= bone.length <= hi:
        ctx.gate(f"the voxel tibia is {1e3 * bone.length:.1f} mm long (mouse tibia {1e3 * lo:g}-{1e3 * hi:g} mm): "
                 "label image in um or m? ([mouse] label_image spacing must be mm)")
    n_soft = int((bone.region == REGION_SOFT).sum())
    ctx.progress(f"{len(bone.cells)} hex8 ({n_soft} soft tissue), {len(bone.points)} nodes, "
                 f"{3 * len(bone.points)} DOF, length {1e3 * bone.length:.2f} mm")
    _done(ctx, "voxels", t)

    # 2. loads
    t = _stage(ctx, "loads")
    kpath = st.path("mouse", "knee_loads")
    ctx.input_file("knee_loads", kpath)
    knee = read_knee_loads(kpath)
    muscles = None
    if m.muscle_table is not None:
        mp = st.path("mouse", "muscle_table")
        ctx.input_file("muscle_table", mp)
        muscles = read_muscle_table(mp, knee.time_points)
        select_muscles(muscles, remove=m.remove_muscle)  # the name exists: before the solves
    else:
        notes.append("Muscle forces: 004's Table 6.2 (attachments and per-time-point forces) is partly garbled in the "
                     "seed and is not in the reference: only the knee reaction is applied. Give the muscles as "
                     "[mouse] muscle_table (CSV muscle,time_point,x_m,y_m,z_m,fx_n,fy_n,fz_n) to include them "
                     "and to run the two muscle sensitivities.")
    mm = build_mouse_model(ctx, bone, knee, muscles)
    mapping = {"rotation": "identity: the JSON's x, y, z are the model's x posterior, y lateral, z proximal "
                           "(004's FE frame; its ICP matrix A maps the musculoskeletal tibia's cranial x to -x, "
                           "lateral z to y, proximal y to z)",
               "knee_point": m.knee_point, "knee_point_m": mm.knee_point.tolist(),
               "json_knee_location_m": knee.location.tolist(), "translation_json_to_model_m": mm.json_to_model.tolist(),
               "assumption": ("the JSON's knee location is in 004's micro-CT frame (origin not given relative to "
                              "that bone): the reference point is placed at the plateau centre + "
                              f"{m.knee_above_plateau_mm:g} mm proximally; forces and moments (about the reference "
                              "point) keep their components") if m.knee_point == "above_plateau" else
               "the JSON's knee location used as it is: the geometry must be in the JSON's frame"}
    _done(ctx, "loads", t)

    # 3. stiffness, supports, solves
    t = _stage(ctx, "solve")
    e_b, e_b2, e_s = m.e_bone_gpa * 1e9, m.compare_e_bone_gpa * 1e9, m.e_soft_mpa * 1e6
    Kr = region_stiffness(bone.points, bone.cells, bone.region, nu=m.nu)
    ctx.progress(f"stiffness assembled (bone and soft tissue at unit modulus) {time.perf_counter() - t:.1f} s")
    n_all = mm.unit_loads.shape[1]
    base_cols = np.r_[0:6, 12:n_all]  # knee on the patch + muscles
    U0, info0, sm0 = solve_variant(ctx, mm, Kr, e_bone=e_b, e_soft=e_s, fixed_fraction=m.fixed_fraction,
                                   columns=np.arange(n_all), name="baseline")
    U1, info1, _ = solve_variant(ctx, mm, Kr, e_bone=e_b2, e_soft=e_s, fixed_fraction=m.fixed_fraction,
                                 columns=base_cols, name="E_compare", reuse=sm0)
    del sm0
    U2, info2, _ = solve_variant(ctx, mm, Kr, e_bone=e_b, e_soft=e_s, fixed_fraction=m.compare_fixed_fraction,
                                 columns=base_cols, name="support_compare")
    _done(ctx, "solve", t)

    # 4. sections and the sensitivity table
    t = _stage(ctx, "post")
    D0, D1 = element_D(bone.region, e_b, e_s, m.nu), element_D(bone.region, e_b2, e_s, m.nu)
    secs0 = {lev: voxel_section(bone.points, bone.cells, D0, lev) for lev in m.sections}
    secs1 = {lev: voxel_section(bone.points, bone.cells, D1, lev) for lev in m.sections}
    all_muscles = None if muscles is None else np.arange(len(muscles.names))
    C_all = case_coefficients(mm, muscles=all_muscles)
    F_all = mm.unit_loads
    variants = {"baseline": (U0, C_all, F_all, secs0, D0)}

    def sub(C):  # coefficients of the columns solved in the compare variants
        return C[base_cols]
    variants[f"E bone {m.compare_e_bone_gpa:g} GPa"] = (U1, sub(C_all), F_all[:, base_cols], secs1, D1)
    variants[f"fixed distal {100 * m.compare_fixed_fraction:g} %"] = (U2, sub(C_all), F_all[:, base_cols], secs0, D0)
    variants[f"small plateau area (radius x {m.compare_patch_radius_fraction / m.patch_radius_fraction:g})"] = (
        U0, case_coefficients(mm, small_patch=True, muscles=all_muscles), F_all, secs0, D0)
    not_run = {}
    if muscles is not None:
        keep_rm = select_muscles(muscles, remove=m.remove_muscle)
        keep_min = select_muscles(muscles, min_force_n=m.min_muscle_force_n)
        variants[f"without {m.remove_muscle}"] = (U0, case_coefficients(mm, muscles=keep_rm), F_all, secs0, D0)
        variants[f"muscles > {m.min_muscle_force_n:g} N only"] = (U0, case_coefficients(mm, muscles=keep_min),
                                                                   F_all, secs0, D0)
    else:
        for v in (f"without {m.remove_muscle}", f"muscles > {m.min_muscle_force_n:g} N only"):
            not_run[v] = "not run: needs the muscle table ([mouse] muscle_table)"
    results = {name: {lev: section_results(mm, secs[lev], D, U, F, C) for lev in m.sections}
               for name, (U, C, F, secs, D) in variants.items()}
    checks = {}
    for name, r in results.items():
        for lev, x in r.items():
            ok = max(x["check"]["max_force_error_rel"], x["check"]["max_moment_error_rel"]) <= m.section_tolerance
            checks[f"{name} / {100 * lev:g} %"] = {**x["check"], "pass": bool(ok)}
            if not ok:
                ctx.warn(f"{name}, section {100 * lev:g} %: stress resultants differ from the statics by "
                         f"{100 * max(x['check']['max_force_error_rel'], x['check']['max_moment_error_rel']):.2f} % "
                         f"(tolerance {100 * m.section_tolerance:g} %)")
    _done(ctx, "post", t)

    # 5. outputs
    t = _stage(ctx, "outputs")
    tps = list(knee.time_points)
    rep_m = knee.meta.get("reported_section_moments") or {}
    rep_n = knee.meta.get("reported_section_normal_force") or {}
    write_sections_csv(d / "results" / "sections.csv", results["baseline"], tps, rep_m, rep_n)
    sens = sensitivity_rows(results, tps, not_run)
    write_rows(d / "results" / "sensitivity.csv", sens)
    write_mesh(d / "model" / "mesh.vtu", mm, D0, U0 @ C_all, tps, m.fixed_fraction)
    figs = [figure_section_strains(d / "report" / "sections_E33.png", secs0, results["baseline"], tps),
            figure_section_moments(d / "report" / "section_moments.png", results["baseline"], tps, rep_m)]
    summary = mouse_summary(ctx, mm, results, checks, sens, not_run, mapping, notes,
                            {"baseline": info0, "E_compare": info1, "support_compare": info2}, tps)
    summary["timings_s"] = dict(ctx.timings)
    summary["warnings"] = list(ctx.warnings)
    write_json(d / "results" / "mouse.json", summary)
    if st.output.report:
        write_mouse_report(d / "report" / "index.html", summary, sens, [f.name for f in figs])
    _done(ctx, "outputs", t)
    outputs = ["model/mesh.vtu", "results/mouse.json", "results/sections.csv", "results/sensitivity.csv"]
    if st.output.report:
        outputs.append("report/index.html")
    return _manifest(ctx, outputs=outputs, extra={"mouse": {"checks": checks, "frame_mapping": mapping,
                                                             "notes": notes}})


# ---------------------------------------------------------------------------
# tables, mesh, figures, report
# ---------------------------------------------------------------------------
# robust section extremes (section_results): the 2nd and 98th percentiles of the voxel values, a
# choice of this module (one voxel of a ~200-voxel cortical section is 0.5 %)
ROBUST_PERCENTILES = (2.0, 98.0)
STRAIN_KEYS = ("E11", "E22", "E33", "E12", "E13", "E23")
STRESS_KEYS = ("S11", "S22", "S33", "S12", "S13", "S23")


def write_rows(path: Path, rows: list[dict]) -> None:
    cols = list(dict.fromkeys(k for r in rows for k in r))
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})


def write_sections_csv(path: Path, res: dict, tps: list, rep_m: dict, rep_n: dict) -> None:
    rows = []
    for lev, x in res.items():
        tag = f"{100 * lev:g}%"
        for k, tp in enumerate(tps):
            r = {"section": tag, "level_snapped": x["level_snapped"], "time_point": tp, "area_mm2": x["area_mm2"]}
            r.update({f"{c}_fe": float(x["fe"][i, k]) for i, c in enumerate(SECTION_COLUMNS)})
            r.update({f"{c}_statics": float(x["statics"][i, k]) for i, c in enumerate(SECTION_COLUMNS)})
            for key in STRESS_KEYS:
                r[f"{key}_min_MPa"], r[f"{key}_max_MPa"] = 1e-6 * float(x["min"][key][k]), 1e-6 * float(x["max"][key][k])
            for key in STRAIN_KEYS:
                r[f"{key}_min_ue"], r[f"{key}_max_ue"] = 1e6 * float(x["min"][key][k]), 1e6 * float(x["max"][key][k])
            for key, unit, f in (("E33", "ue", 1e6), ("S33", "MPa", 1e-6)):
                if "p2" in x:
                    r[f"{key}_p2_{unit}"], r[f"{key}_p98_{unit}"] = f * float(x["p2"][key][k]), f * float(x["p98"][key][k])
            rm = rep_m.get(tag, {})
            for c, src in (("Mx", "Mx"), ("My", "My"), ("T", "MT")):
                v = rm.get(src)
                r[f"seed004_reported_{src}_Nm"] = float(v[k]) if v and k < len(v) else ""
            v = rep_n.get(tag)
            r["seed004_reported_N"] = float(v[k]) if v and k < len(v) else ""
            rows.append(r)
    write_rows(path, rows)


def sensitivity_rows(results: dict, tps: list, not_run: dict) -> list[dict]:
    base = results["baseline"]
    rows = []
    for name, res in results.items():
        for lev, x in res.items():
            b = base[lev]
            for k, tp in enumerate(tps):
                r = {"variant": name, "status": "run", "section": f"{100 * lev:g}%", "time_point": tp,
                     "E33_min_ue": 1e6 * float(x["min"]["E33"][k]), "E33_max_ue": 1e6 * float(x["max"]["E33"][k]),
                     "S33_min_MPa": 1e-6 * float(x["min"]["S33"][k]), "S33_max_MPa": 1e-6 * float(x["max"]["S33"][k]),
                     **{f"{c}": float(x["fe"][i, k]) for i, c in enumerate(SECTION_COLUMNS)}}
                for key in ("E33_min", "E33_max"):
                    ref = float(b["min" if key.endswith("min") else "max"]["E33"][k])
                    val = float(x["min" if key.endswith("min") else "max"]["E33"][k])
                    r[f"{key}_change_pct"] = 100 * (val / ref - 1) if ref != 0 else float("nan")
                rows.append(r)
    for name, why in not_run.items():
        rows.append({"variant": name, "status": why})
    return rows


def write_mesh(path: Path, mm: MouseModel, D: np.ndarray, Ut: np.ndarray, tps: list,
               fixed_fraction: float = FIXED_FRACTION) -> None:
    """model/mesh.vtu: hex8 with the region, the centroid E33 (µε) of every
    time point (exact centroid strain: the incompatible modes vanish there)
    and the displacement (mm) of the time point with the largest |E33|."""
    from ..fe.assembly import element_strains
    from ..fe.recovery import principal
    from ..io.vtk import write_vtu
    b = mm.bone
    eps = element_strains(b.points, b.cells, Ut)  # (m, 6, t)
    cd = {"region_soft": b.region.astype(np.int32)}
    for k, tp in enumerate(tps):
        cd[f"E33_ue_{tp}"] = 1e6 * eps[:, 2, k]
    kpk = int(np.argmax(np.abs(eps[:, 2]).max(axis=0)))
    p = principal(eps[:, :, kpk])
    cd[f"e_max_principal_ue_{tps[kpk]}"], cd[f"e_min_principal_ue_{tps[kpk]}"] = 1e6 * p[:, 0], 1e6 * p[:, 2]
    pdat = {f"displacement_mm_{tps[kpk]}": 1e3 * Ut[:, kpk].reshape(-1, 3)}
    sets = {"plateau_patch": mm.patch, "plateau_patch_small": mm.patch_small,
            "fixed_distal": distal_fixed_nodes(b.points, fixed_fraction)}
    for i, s in enumerate(mm.muscle_sets):
        sets[f"muscle_{mm.muscles.names[i]}"] = s
    write_vtu(path, b.points, b.cells, "hexahedron", point_data=pdat, cell_data=cd, point_sets=sets)


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def figure_section_strains(path: Path, secs: dict, res: dict, tps: list) -> Path:
    """E33 (µε) at the element centres of each section (rows) and time point
    (columns), in section axes (x posterior, y lateral)."""
    plt = _plt()
    levs = list(secs)
    fig, axes = plt.subplots(len(levs), len(tps), figsize=(3.1 * len(tps), 3.0 * len(levs)), squeeze=False)
    for i, lev in enumerate(levs):
        s, x = secs[lev], res[lev]
        xy = 1e3 * (s.centre_points[:, :2] - s.centroid[:2])
        lim = 1e6 * np.abs(x["E33"]).max()
        for k, tp in enumerate(tps):
            ax = axes[i, k]
            sc = ax.scatter(xy[:, 0], xy[:, 1], c=1e6 * x["E33"][:, k], cmap="coolwarm", vmin=-lim, vmax=lim,
                            s=6, marker="s")
            ax.set_aspect("equal")
            ax.set_title(f"{100 * lev:g} %  {tp}", fontsize=9)
            ax.set_xlabel("posterior (mm)", fontsize=8)
            ax.set_ylabel("lateral (mm)", fontsize=8)
            ax.tick_params(labelsize=7)
        fig.colorbar(sc, ax=axes[i].tolist(), label="E33 (µε)", shrink=0.85)
    fig.suptitle("Longitudinal strain E33 over the sections (substitute geometry, knee reaction only)")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def figure_section_moments(path: Path, res: dict, tps: list, rep_m: dict) -> Path:
    plt = _plt()
    levs = list(res)
    fig, axes = plt.subplots(1, len(levs), figsize=(6.5 * len(levs), 4), squeeze=False)
    x0 = np.arange(len(tps))
    for ax, lev in zip(axes[0], levs):
        x = res[lev]
        tag = f"{100 * lev:g}%"
        for j, (c, i, src) in enumerate((("Mx", 3, "Mx"), ("My", 4, "My"), ("MT", 5, "MT"))):
            off = (j - 1) * 0.27
            ax.bar(x0 + off, 1e3 * np.abs(x["fe"][i]), 0.25, label=f"|{c}| this run (stress integration)")
            ax.plot(x0 + off, 1e3 * np.abs(x["statics"][i]), "k_", ms=14, mew=2,
                    label="statics of the applied loads" if j == 0 else None)
            v = rep_m.get(tag, {}).get(src)
            if v:
                ax.plot(x0 + off, 1e3 * np.abs(np.asarray(v, float)), "o", mfc="none", mec="0.3",
                        label="004 reported (another bone and model, with muscles)" if j == 0 else None)
        ax.set_xticks(x0, tps)
        ax.set_ylabel("moment (N mm)")
        ax.set_title(f"section {tag} from proximal")
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def mouse_summary(ctx, mm: MouseModel, results: dict, checks: dict, sens: list, not_run: dict, mapping: dict,
                  notes: list, solves: dict, tps: list) -> dict:
    st = ctx.study
    m = st.mouse
    b = mm.bone
    base = results["baseline"]
    peaks = {}
    for lev, x in base.items():
        peaks[f"{100 * lev:g}%"] = {
            "E33_max_ue": {tp: 1e6 * float(x["max"]["E33"][k]) for k, tp in enumerate(tps)},
            "E33_min_ue": {tp: 1e6 * float(x["min"]["E33"][k]) for k, tp in enumerate(tps)},
            "S33_max_MPa": {tp: 1e-6 * float(x["max"]["S33"][k]) for k, tp in enumerate(tps)},
            "S33_min_MPa": {tp: 1e-6 * float(x["min"]["S33"][k]) for k, tp in enumerate(tps)},
            "resultants_fe": {c: x["fe"][i].tolist() for i, c in enumerate(SECTION_COLUMNS)},
            "resultants_statics": {c: x["statics"][i].tolist() for i, c in enumerate(SECTION_COLUMNS)},
            "area_mm2": x["area_mm2"], "level_snapped": x["level_snapped"], "centroid_m": x["centroid_m"]}
    ratio = {}
    e2 = f"E bone {m.compare_e_bone_gpa:g} GPa"
    for lev in base:
        a, c = base[lev]["max"]["E33"], results[e2][lev]["max"]["E33"]
        ratio[f"{100 * lev:g}%"] = (c / a).tolist()
    return {
        "study": {"name": st.study.name, "title": st.study.title, "source": st.source},
        "notes": notes,
        "model": {"element": "hex8 (voxel, Wilson incompatible modes with Taylor's correction; 004: C3D8R)",
                  "n_elements": int(len(b.cells)), "n_soft_tissue_elements": int((b.region == REGION_SOFT).sum()),
                  "n_nodes": int(len(b.points)), "n_dof": int(3 * len(b.points)), "length_mm": 1e3 * b.length,
                  "voxel_mm": 1e3 * b.voxel_m, "geometry": b.info,
                  "materials": {"bone_GPa": m.e_bone_gpa, "soft_tissue_MPa": m.e_soft_mpa, "nu": m.nu,
                                "citation": "seed 004: bone 17 GPa (sensitivity 21 GPa), soft tissue 10 MPa, nu 0.3"},
                  "frame": "x posterior, y lateral, z proximal (004's bone axes 1, 2, 3), origin on the long axis "
                           "at the distal end"},
        "frame_mapping": mapping,
        "loads": {"time_points": tps, "knee_force_N": mm.knee.force.tolist(), "knee_moment_Nm": mm.knee.moment.tolist(),
                  "coupling": ("RBE3 (distributing: adds no stiffness) from the knee reference point to the two "
                               "plateau contact areas; 004 used rigid beam MPCs (the sections lie > 6 mm away: "
                               "St Venant)"),
                  "patches": mm.patch_info, "muscles": None if mm.muscles is None else list(mm.muscles.names)},
        "supports": {"fixed_fraction": m.fixed_fraction, "compare_fixed_fraction": m.compare_fixed_fraction,
                     "note": "the fixed distal nodes only absorb: every section above them carries exactly the "
                             "applied loads above it (statics), whatever the support"},
        "solves": solves,
        "checks": {"sections_vs_statics": checks, "tolerance": m.section_tolerance,
                   "all_pass": bool(all(c["pass"] for c in checks.values()))},
        "sections": peaks,
        "E33_max_ratio_E_compare_over_baseline": ratio,
        "E33_ratio_expected_if_statically_determinate": m.e_bone_gpa / m.compare_e_bone_gpa,
        "sensitivity": {"rows": len(sens), "not_run": not_run},
        "published": {"seed004_E33_peaks_ue": _published_mouse_peaks(),
                      "seed004_section_moments_Nm": mm.knee.meta.get("reported_section_moments"),
                      "seed004_section_normal_force_N": mm.knee.meta.get("reported_section_normal_force"),
                      "label": "seed 004: another bone (a real mouse micro-CT) and model, with muscles: context, "
                               "not a target"},
    }


def write_mouse_report(path: Path, s: dict, sens: list, figs: list) -> Path:
    import html
    from ..report import _table
    esc = html.escape
    mdl = s["model"]
    ck = s["checks"]["sections_vs_statics"]
    ck_rows = [(k, f"{100 * v['max_force_error_rel']:.2e} %", f"{100 * v['max_moment_error_rel']:.2e} %",
                "yes" if v["pass"] else "NO") for k, v in ck.items()]
    sec_rows = []
    tps = s["loads"]["time_points"]
    for tag, x in s["sections"].items():
        for tp in tps:
            k = tps.index(tp)
            fe = x["resultants_fe"]
            sec_rows.append((tag, tp, *(f"{1e3 * fe[c][k]:.3f}" for c in ("Mx", "My", "T")), f"{fe['N'][k]:.3f}",
                             f"{x['E33_min_ue'][tp]:.0f} / {x['E33_max_ue'][tp]:.0f}",
                             f"{x['S33_min_MPa'][tp]:.1f} / {x['S33_max_MPa'][tp]:.1f}"))
    pub = s["published"]
    rm = pub.get("seed004_section_moments_Nm") or {}
    rn = pub.get("seed004_section_normal_force_N") or {}
    pub_rows = []
    for tag in rm:
        for k, tp in enumerate(tps):
            ours = s["sections"].get(tag)
            o = "" if ours is None else (f"{1e3 * ours['resultants_fe']['Mx'][k]:.2f} / "
                                          f"{1e3 * ours['resultants_fe']['My'][k]:.2f} / "
                                          f"{1e3 * ours['resultants_fe']['T'][k]:.2f} / {ours['resultants_fe']['N'][k]:.3f}")
            pub_rows.append((tag, tp, f"{1e3 * rm[tag]['Mx'][k]:.2f} / {1e3 * rm[tag]['My'][k]:.2f} / "
                                      f"{1e3 * rm[tag]['MT'][k]:.2f} / {rn.get(tag, [np.nan] * 4)[k]:.3f}", o))
    strain_rows = []
    for r in pub["seed004_E33_peaks_ue"]:
        tag = r["site"].split()[0]
        ours = s["sections"].get(tag)
        mine = ""
        if ours is not None and r["measure"].startswith("E33"):
            key = "E33_max_ue" if "tensile" in r["measure"] else "E33_min_ue"
            vals = ours[key]
            mine = f"{(max if key == 'E33_max_ue' else min)(vals.values()):.0f}"
        strain_rows.append((r["study"], r["kind"], r["site"], r["measure"], r["value_microstrain"], r.get("note", ""), mine))
    sens_rows = [(r["variant"], r.get("section", ""), r.get("time_point", ""),
                  *(f"{r[k]:.0f}" if isinstance(r.get(k), float) else "" for k in ("E33_min_ue", "E33_max_ue")),
                  *(f"{r[k]:+.2f} %" if isinstance(r.get(k), float) and np.isfinite(r[k]) else ""
                    for k in ("E33_min_change_pct", "E33_max_change_pct")),
                  *(f"{1e3 * r[k]:.3f}" if isinstance(r.get(k), float) else "" for k in ("Mx", "My", "T")),
                  r["status"]) for r in sens]
    notes = "".join(f"<li>{esc(n)}</li>" for n in s["notes"])
    warn = "".join(f"<li>{esc(w)}</li>" for w in s.get("warnings", []))
    fm = s["frame_mapping"]
    ratio = s["E33_max_ratio_E_compare_over_baseline"]
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>bonestrain: {esc(s['study']['title'] or s['study']['name'])}</title>
<style>body{{font-family:sans-serif;max-width:1150px;margin:auto}}table{{border-collapse:collapse;margin:8px 0}}
td,th{{border:1px solid #bbb;padding:3px 8px;font-size:13px}}img{{max-width:100%}}.warn{{color:#a40}}</style></head><body>
<h1>{esc(s['study']['title'] or s['study']['name'])}</h1>
<p><b>Seed 004 at mouse scale on a documented substitute.</b></p><ul>{notes}</ul>
{'<h2 class="warn">Warnings</h2><ul class="warn">' + warn + '</ul>' if warn else ''}
<h2>Model</h2><p>{mdl['n_elements']} {esc(mdl['element'])}; {mdl['n_soft_tissue_elements']} soft-tissue elements
(growth plate); {mdl['n_dof']} DOF; length {mdl['length_mm']:.2f} mm, voxel {mdl['voxel_mm']:.3g} mm.
Materials: bone {mdl['materials']['bone_GPa']:g} GPa, soft tissue {mdl['materials']['soft_tissue_MPa']:g} MPa,
nu {mdl['materials']['nu']:g} (seed 004). Frame: {esc(mdl['frame'])}. Distal {100 * s['supports']['fixed_fraction']:g} %
of the nodes fixed (004); {esc(s['loads']['coupling'])}.</p>
<p>Frame mapping: {esc(fm['rotation'])}. {esc(fm['assumption'])}.</p>
<h2>Check: section resultants (stress integration over the cut) against the statics of the applied loads</h2>
<p>{esc(s['supports']['note'])}. Largest difference over the time points, relative to the largest resultant.</p>
{_table(['variant / section', 'force', 'moment', f"within {100 * s['checks']['tolerance']:g} %"], ck_rows)}
<h2>Sections (bone axes: 1 posterior, 2 lateral, 3 proximal)</h2>
{_table(['section', 'time point', 'Mx (N mm)', 'My (N mm)', 'MT (N mm)', 'N (N)', 'E33 min / max (µε)', 'S33 min / max (MPa)'], sec_rows)}
<p>All components (S11 ... S23 and E11 ... E23, min and max, element centres as C3D8R reports them) are in
results/sections.csv.</p>
<img src="{figs[0]}"><img src="{figs[1]}">
<h2>Published (seed 004: another bone, a real mouse micro-CT, and its model WITH muscles: context, not targets)</h2>
{_table(['section', 'time point', '004 Mx / My / MT (N mm) / N (N)', 'this run Mx / My / MT / N (signed)'], pub_rows)}
{_table(['study', 'kind', 'site', 'measure', 'published (µε)', 'note', 'this run (µε, peak over TPs)'], strain_rows)}
<h2>Sensitivity (004's variations, one run, superposition on one factorization per material/support)</h2>
<p>E33 max ratio {esc(list(s['E33_max_ratio_E_compare_over_baseline'])[0])} E compare / baseline:
{', '.join(f'{v:.4f}' for v in list(ratio.values())[0])} (a statically determinate section: the stresses stay, the
strains scale by {s['E33_ratio_expected_if_statically_determinate']:.4f}; what 004 found "not expected").</p>
{_table(['variant', 'section', 'TP', 'E33 min (µε)', 'E33 max (µε)', 'Δ min', 'Δ max', 'Mx (N mm)', 'My (N mm)', 'MT (N mm)', 'status'], sens_rows)}
</body></html>"""
    Path(path).write_text(page)
    return Path(path)
