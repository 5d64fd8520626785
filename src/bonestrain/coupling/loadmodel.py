"""The load model of a long bone: unit load cases, their couplings to the mesh,
the boundary conditions, and the per-frame coefficients that combine them.

Boundary-condition strategy "held distal joint" (seed 000/001 joint-centre
couplings; 004 fixes the distal end):
- distal joint (ankle): the joint centre is a held reference node rigidly (RBE2)
  coupled to the plafond nodes; a rigid coupling to a fixed node is exactly a
  fixed node set, so the plafond nodes are fixed. Its reaction balances every
  applied load; compared with OpenSim's ankle reaction, the difference is the
  bone's inertia and weight (not applied here) and OpenSim's residuals.
- proximal joint (knee): the reaction wrench acts at OpenSim's joint point and
  is spread over the plateau nodes by an RBE3 (distributing) coupling: 6 unit
  cases.
- muscles: each attachment's force acts at its mean location over the movement,
  spread by RBE3 over the ``patch_nodes`` nearest surface nodes (6, as seed 001's
  RBEs to the 6 nearest nodes); 3 unit force cases plus 3 unit moment cases,
  which carry the moment of a moving attachment point (p(t) - p_mean) x f(t).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from ..errors import GeometryError
from ..fe.couplings import rbe3_load_matrix
from ..mesh.tetra import TetMesh
from ..msk.loads import LoadHistory

WRENCH = ("Fx", "Fy", "Fz", "Mx", "My", "Mz")


@dataclass(frozen=True)
class LoadModel:
    case_names: tuple[str, ...]
    unit_loads: np.ndarray  # (3n, k)
    fixed_dofs: np.ndarray
    held_nodes: np.ndarray
    held_point: np.ndarray  # reference point of the held joint, body frame
    loaded_joint_nodes: np.ndarray
    patches: dict  # attachment label -> node ids
    attachment_distance: dict  # attachment label -> distance to the surface, m
    description: dict = field(default_factory=dict)

    def coefficients(self, lh: LoadHistory) -> np.ndarray:
        """(k, n_frames) load-case coefficients for a load history."""
        return load_coefficients(lh, self)


def node_normals(mesh: TetMesh) -> np.ndarray:
    """Area-weighted outward normals at the surface nodes (zero elsewhere)."""
    p = mesh.points[mesh.surface_faces]
    fn = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])  # 2 x area x unit normal
    nn = np.zeros_like(mesh.points)
    for k in range(3):
        np.add.at(nn, mesh.surface_faces[:, k], fn)
    norm = np.linalg.norm(nn, axis=1, keepdims=True)
    return np.divide(nn, norm, out=np.zeros_like(nn), where=norm > 0)


def articular_nodes(mesh: TetMesh, centre, direction, *, depth: float, radius: float,
                    min_cos: float, name: str) -> np.ndarray:
    """Surface nodes of an articular surface: within ``depth`` of its landmark
    along ``direction`` (pointing out of the bone), within ``radius`` of it across,
    and with normals within acos(min_cos) of ``direction``."""
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    sn = mesh.surface_nodes
    x = mesh.points[sn] - centre
    along = x @ d
    across = np.linalg.norm(x - np.outer(along, d), axis=1)
    nrm = node_normals(mesh)[sn] @ d
    sel = sn[(along > -depth) & (across < radius) & (nrm > min_cos)]
    if len(sel) < 6:
        raise GeometryError(f"{name}: only {len(sel)} surface nodes found for the articular "
                            "coupling; check the registration or widen the region")
    return sel


def build_load_model(mesh: TetMesh, lh: LoadHistory, *, proximal_joint: str = "knee_r",
                     distal_joint: str = "ankle_r", proximal_centre=None, distal_centre=None,
                     patch_nodes: int = 6, max_attachment_distance: float = 0.03,
                     lever_muscles: tuple[str, ...] = (), lever_patch_nodes: int = 30,
                     articular_depth: float = 0.012, articular_radius: float = 0.03) -> LoadModel:
    """Unit load cases and supports for a long bone held at its distal joint.

    ``proximal_centre``/``distal_centre`` are the articular landmarks (plateau and
    plafond centres) in the body frame; the couplings take the articular nodes
    around them. Attachments farther than ``max_attachment_distance`` from the FE
    surface are an error naming the muscle (the model's bone and the FE bone
    disagree there), except for ``lever_muscles``: their force acts at the model's
    point through a rigid lever (RBE3 over ``lever_patch_nodes`` nearest nodes),
    which is exactly how OpenSim treats a point fixed to the body. gait2392 needs
    this for the quadriceps, whose insertion is a moving point at the (absent)
    patella, ~6 cm in front of the tibia: their pull reaches the tibia through the
    patellar tendon at the tuberosity.
    """
    jn = list(lh.joint_names)
    for j in (proximal_joint, distal_joint):
        if j not in jn:
            raise GeometryError(f"load history of '{lh.body}' has no joint '{j}' (has {', '.join(jn)})")
    kp = lh.joint_point[jn.index(proximal_joint)]
    ap = lh.joint_point[jn.index(distal_joint)]
    axis = (kp - ap) / np.linalg.norm(kp - ap)
    proximal_centre = kp if proximal_centre is None else np.asarray(proximal_centre)
    distal_centre = ap if distal_centre is None else np.asarray(distal_centre)
    knee_nodes = articular_nodes(mesh, proximal_centre, axis, depth=articular_depth,
                                 radius=articular_radius, min_cos=0.5, name=proximal_joint)
    ankle_nodes = articular_nodes(mesh, distal_centre, -axis, depth=articular_depth,
                                  radius=0.6 * articular_radius, min_cos=0.6, name=distal_joint)
    blocks = [rbe3_load_matrix(mesh.points, knee_nodes, kp)]
    names = [f"{proximal_joint}_{w}" for w in WRENCH]
    sn = mesh.surface_nodes
    tree = cKDTree(mesh.points[sn])
    patches, dists = {}, {}
    for a, label in enumerate(lh.attachment_names):
        muscle = lh.muscle_names[lh.attachment_muscle[a]]
        key = f"{label}"
        p = np.nanmean(lh.attachment_point[a], axis=0)
        lever = muscle in lever_muscles
        dist, idx = tree.query(p, k=lever_patch_nodes if lever else patch_nodes)
        if dist[0] > max_attachment_distance and not lever:
            raise GeometryError(
                f"muscle '{muscle}' attachment '{label}' lies {dist[0] * 1e3:.1f} mm from the FE "
                f"surface of '{lh.body}' (limit {max_attachment_distance * 1e3:.0f} mm): the "
                "registration or the bone geometry does not match the model (list the muscle "
                "as a lever muscle if the model places its point off the bone on purpose)")
        nodes = sn[idx]
        patches[key] = nodes
        dists[key] = float(dist[0])
        blocks.append(rbe3_load_matrix(mesh.points, nodes, p))
        names += [f"{key}_{w}" for w in WRENCH]
    F = np.hstack(blocks)
    fixed = (3 * ankle_nodes[:, None] + np.arange(3)).ravel()
    desc = {"strategy": "distal joint held (RBE2 to a fixed joint centre = fixed plafond nodes); "
                        "proximal joint reaction by RBE3 over the plateau; muscles by RBE3 over "
                        f"the {patch_nodes} nearest surface nodes",
            "held_joint": distal_joint, "held_point_m": ap.tolist(), "n_held_nodes": int(len(ankle_nodes)),
            "loaded_joint": proximal_joint, "loaded_point_m": kp.tolist(),
            "n_loaded_joint_nodes": int(len(knee_nodes)), "patch_nodes": patch_nodes,
            "lever_muscles": list(lever_muscles), "lever_patch_nodes": lever_patch_nodes,
            "n_unit_cases": int(F.shape[1]), "inertia_and_gravity": "not applied (held distal joint absorbs them)"}
    return LoadModel(tuple(names), F, fixed, ankle_nodes, ap, knee_nodes, patches, dists, desc)


def load_coefficients(lh: LoadHistory, lm: LoadModel) -> np.ndarray:
    """Per-frame coefficients (k, n) of the unit cases of ``lm`` for ``lh``."""
    jn = list(lh.joint_names)
    j = jn.index(lm.description["loaded_joint"])
    rows = [lh.joint_force[j].T, lh.joint_moment[j].T]
    fa = lh.attachment_forces()
    for a in range(len(lh.attachment_names)):
        p = lh.attachment_point[a]
        pm = np.nanmean(p, axis=0)
        m = np.cross(np.nan_to_num(p - pm), fa[a])
        rows += [fa[a].T, m.T]
    C = np.vstack(rows)
    if C.shape[0] != len(lm.case_names):
        raise GeometryError(f"load history has {C.shape[0]} load components but the load model "
                            f"{len(lm.case_names)}: build the load model from this history")
    return C
