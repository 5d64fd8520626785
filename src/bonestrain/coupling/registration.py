"""Registration of an FE bone (CT frame) into its musculoskeletal body frame.

Two steps, both reported:
1. Anatomical landmarks from the geometry alone: the long axis (principal axis of
   the surface, area weighted), the tibial plateau (proximal faces whose normals
   point proximally), the plafond (distal faces whose normals point distally) and
   the medial malleolus (the most distal point of the tibia). They give the
   ISB/OpenSim axes (y proximal, z lateral for a right bone, x = y x z anterior;
   Wu et al. 2002, J Biomech 35:543) and the plateau-plafond length.
2. A similarity ICP (rotation, translation, one scale; Besl & McKay 1992 with the
   closed form of Umeyama 1991) of the FE surface onto the model's own bone
   geometry (OpenSim's VTP scaled by the model's scale factors), started from
   the landmark frame. The residual is the RMS surface distance after the fit.
The transform maps CT coordinates to the body frame: x_body = s R x_ct + t.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from ..errors import GeometryError
from ..mesh.surface import TriangleSurface


@dataclass(frozen=True)
class Landmarks:
    long_axis: np.ndarray  # unit, pointing proximally
    plateau_centre: np.ndarray
    plafond_centre: np.ndarray
    medial_malleolus: np.ndarray
    medial: np.ndarray  # unit, perpendicular to the long axis

    @property
    def length(self) -> float:
        return float(np.linalg.norm(self.plateau_centre - self.plafond_centre))

    def frame(self, side: str = "r") -> np.ndarray:
        """Rows: body x (anterior), y (proximal), z (right) in CT coordinates."""
        y = self.long_axis
        z = -self.medial if side == "r" else self.medial  # right bone: lateral = +z
        z = z - (z @ y) * y
        z /= np.linalg.norm(z)
        x = np.cross(y, z)
        return np.stack([x, y, z])


@dataclass(frozen=True)
class Registration:
    rotation: np.ndarray  # (3, 3)
    translation: np.ndarray  # (3,)
    scale: float
    rms_residual_m: float
    landmarks: Landmarks
    landmark_scale: float
    iterations: int
    meta: dict = field(default_factory=dict)

    def apply(self, x: np.ndarray) -> np.ndarray:
        return self.scale * np.asarray(x) @ self.rotation.T + self.translation

    def as_dict(self) -> dict:
        return {"x_body = s R x_ct + t": True, "rotation": self.rotation.tolist(),
                "translation_m": self.translation.tolist(), "scale": self.scale,
                "landmark_scale": self.landmark_scale, "rms_surface_residual_m": self.rms_residual_m,
                "icp_iterations": self.iterations,
                "landmarks_ct_m": {"plateau_centre": self.landmarks.plateau_centre.tolist(),
                                   "plafond_centre": self.landmarks.plafond_centre.tolist(),
                                   "medial_malleolus": self.landmarks.medial_malleolus.tolist(),
                                   "long_axis": self.landmarks.long_axis.tolist()},
                **self.meta}


def tibia_landmarks(surface: TriangleSurface, *, end_fraction: float = 0.06) -> Landmarks:
    """Landmarks of a tibia surface (see module docstring)."""
    c = surface.face_centroids
    a = surface.face_areas
    n = surface.face_normals
    mean = (a[:, None] * c).sum(0) / a.sum()
    d = c - mean
    cov = (a[:, None, None] * d[:, :, None] * d[:, None, :]).sum(0) / a.sum()
    w, v = np.linalg.eigh(cov)
    axis = v[:, -1]
    h = d @ axis
    lo, hi = h.min(), h.max()
    L = hi - lo
    # the proximal end is the wider one (the plateau is ~2x the plafond's width)
    def width(sel):
        p = d[sel] - np.outer(h[sel], axis)
        return np.linalg.norm(p, axis=1).max()
    if width(h > hi - end_fraction * L) < width(h < lo + end_fraction * L):
        axis, h = -axis, -h
        lo, hi = -hi, -lo
    top = (h > hi - end_fraction * L) & (n @ axis > 0.5)
    bottom = (h < lo + 2 * end_fraction * L) & (n @ axis < -0.7)
    if top.sum() < 10 or bottom.sum() < 10:
        raise GeometryError(f"{surface.source}: cannot find plateau/plafond faces "
                            f"({top.sum()} / {bottom.sum()} found)")
    plateau = (a[top, None] * c[top]).sum(0) / a[top].sum()
    plafond = (a[bottom, None] * c[bottom]).sum(0) / a[bottom].sum()
    k = int(np.argmin(surface.points @ axis))
    mall = surface.points[k]
    side = mall - plafond
    side -= (side @ axis) * axis
    if np.linalg.norm(side) < 1e-4:
        raise GeometryError(f"{surface.source}: medial malleolus not distinct from the plafond")
    # The medial malleolus lies medial of the plafond centre: it gives the
    # medio-lateral direction (the ICP then refines the axial rotation; from
    # this start and from one 40 degrees away it reaches the same optimum).
    med = side / np.linalg.norm(side)
    return Landmarks(axis, plateau, plafond, mall, med)


def sample_surface(points: np.ndarray, tris: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """Area-uniform random points on a triangle surface (fixed seed: reproducible)."""
    rng = np.random.default_rng(seed)
    p = points[tris]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    k = rng.choice(len(tris), size=n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    return p[k, 0] + u[:, None] * (p[k, 1] - p[k, 0]) + v[:, None] * (p[k, 2] - p[k, 0])


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = True):
    """Least-squares similarity dst ~ s R src + t (Umeyama 1991, IEEE PAMI 13:376)."""
    ms, md = src.mean(0), dst.mean(0)
    S, D = src - ms, dst - md
    C = D.T @ S / len(src)
    U, sig, Vt = np.linalg.svd(C)
    E = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        E[2, 2] = -1
    R = U @ E @ Vt
    s = (sig * np.diag(E)).sum() / (S ** 2).sum(1).mean() if with_scale else 1.0
    return R, md - s * R @ ms, s


def register_tibia(surface: TriangleSurface, target_points: np.ndarray, target_tris: np.ndarray, *,
                   side: str = "r", iterations: int = 100, n_samples: int = 20000,
                   tol: float = 1e-7) -> Registration:
    """Register a CT tibia surface onto the model's tibia geometry (body frame)."""
    lm = tibia_landmarks(surface)
    F = lm.frame(side)  # rows = body axes in CT coordinates
    tgt = sample_surface(target_points, target_tris, n_samples)
    tree = cKDTree(tgt)
    # Initial similarity: landmark axes, centroid to centroid, scale from the
    # extent along the long axis.
    src_all = surface.points
    ext_src = np.ptp(src_all @ lm.long_axis)
    ext_tgt = np.ptp(tgt[:, 1])
    s = ext_tgt / ext_src
    R = F
    t = tgt.mean(0) - s * R @ sample_surface(surface.points, surface.faces, n_samples).mean(0)
    src = sample_surface(surface.points, surface.faces, n_samples, seed=1)
    prev = np.inf
    it = 0
    for it in range(1, iterations + 1):
        moved = s * src @ R.T + t
        dist, j = tree.query(moved)
        # symmetric correspondences: also target -> source, so that the fit is not
        # pulled by the parts of one surface that the other lacks
        tree_s = cKDTree(moved)
        dist2, i2 = tree_s.query(tgt)
        A = np.vstack([src, src[i2]])
        B = np.vstack([tgt[j], tgt])
        R, t, s = umeyama(A, B)
        err = np.sqrt(0.5 * (np.mean(dist ** 2) + np.mean(dist2 ** 2)))
        if abs(prev - err) < tol:
            break
        prev = err
    moved = s * src @ R.T + t
    dist, _ = tree.query(moved)
    rms = float(np.sqrt(np.mean(dist ** 2)))
    landmark_scale = float(np.linalg.norm(np.ptp(tgt, axis=0)[1]) / lm.length)
    dR = R @ F.T
    angle = float(np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1))))
    return Registration(R, t, float(s), rms, lm, landmark_scale, it,
                        {"method": "landmark frame + similarity ICP onto model geometry",
                         "target_samples": n_samples,
                         "icp_rotation_from_landmark_frame_deg": angle})
