"""Strain sites on the bone surface and their strain histories.

Mid-shaft sites after seed 001 (Figure 9): five locations around the tibial
mid-shaft, antero-medial (AM), antero-lateral (AL), lateral (LA),
postero-lateral (PL) and postero-medial (PM), four surface nodes each; a site's
strain is the mean over its nodes. Directions are rays in the transverse plane
at the stated angle from anterior towards medial.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..fe.assembly import centroid_B, element_dofs, element_volumes
from ..fe.recovery import strain_measures
from ..mesh.tetra import TetMesh

# angle from anterior towards medial, degrees (001 Figure 9 layout)
MIDSHAFT_SITE_ANGLES = {"AM": 45.0, "AL": -45.0, "LA": -90.0, "PL": -135.0, "PM": 135.0}


@dataclass(frozen=True)
class SectionFrame:
    """A transverse section: centre, e1 anterior, e2 = e3 x e1, e3 along the
    long axis (proximal)."""
    centre: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    e3: np.ndarray
    level: float  # fraction of length from the proximal joint


def section_frame(mesh: TetMesh, proximal_point, distal_point, level: float,
                  anterior=(1.0, 0.0, 0.0), band: float = 0.002) -> SectionFrame:
    """Section at ``level`` (0 = proximal joint point, 1 = distal) with its area
    centroid from the elements whose centroids lie within ``band`` of the plane."""
    p0, p1 = np.asarray(proximal_point, float), np.asarray(distal_point, float)
    e3 = (p0 - p1) / np.linalg.norm(p0 - p1)
    origin = p0 + level * (p1 - p0)
    cent = mesh.points[mesh.cells[:, :4]].mean(axis=1)
    h = (cent - origin) @ e3
    sel = np.abs(h) < band
    if sel.sum() < 4:
        raise ValueError(f"no elements at section level {level:.2f}")
    vol = element_volumes(mesh.points, mesh.cells[sel])
    c = (vol[:, None] * cent[sel]).sum(0) / vol.sum()
    c = c - ((c - origin) @ e3) * e3
    a = np.asarray(anterior, float)
    e1 = a - (a @ e3) * e3
    e1 /= np.linalg.norm(e1)
    return SectionFrame(c, e1, np.cross(e3, e1), e3, level)


def select_site_nodes(mesh: TetMesh, frame: SectionFrame, *, side: str = "r",
                      nodes_per_site: int = 4, band: float = 0.004,
                      angles: dict = MIDSHAFT_SITE_ANGLES) -> dict[str, np.ndarray]:
    """Surface nodes of each site: the outermost surface node along each site's
    ray, and its nearest neighbours in the mid-shaft band."""
    sn = mesh.surface_nodes
    x = mesh.points[sn] - frame.centre
    h = x @ frame.e3
    inband = np.abs(h) < band
    sn, x = sn[inband], x[inband]
    # medial direction: e2 = e3 x e1 points medially for a right bone
    medial = frame.e2 if side == "r" else -frame.e2
    out = {}
    for name, ang in angles.items():
        t = np.radians(ang)
        ray = np.cos(t) * frame.e1 + np.sin(t) * medial
        along = x @ ray
        perp = np.linalg.norm(x - np.outer(x @ frame.e3, frame.e3) - np.outer(along, ray), axis=1)
        cand = np.flatnonzero((along > 0) & (perp < 0.35 * np.maximum(along, 1e-9)))
        if len(cand) == 0:
            raise ValueError(f"site {name}: no surface node on its ray")
        k = cand[np.argmax(along[cand] - perp[cand])]
        d = np.linalg.norm(x - x[k], axis=1)
        out[name] = sn[np.argsort(d)[:nodes_per_site]]
    return out


# Seed 001: a simulated strain-gauge staple of 8 surface nodes on the
# antero-medial face, distal to the AM site; we place it 5% of the knee-ankle
# length distal to the mid-shaft (the seed's Figure 9 shows it just below AM).
STAPLE_OFFSET = 0.05
STAPLE_NODES = 8


def staple_site(mesh: TetMesh, proximal_point, distal_point, *, side: str = "r",
                level: float = 0.5 + STAPLE_OFFSET) -> np.ndarray:
    """The 8 surface nodes of the simulated staple (seed 001, "ST")."""
    frame = section_frame(mesh, proximal_point, distal_point, level)
    return select_site_nodes(mesh, frame, side=side, nodes_per_site=STAPLE_NODES,
                             angles={"ST": MIDSHAFT_SITE_ANGLES["AM"]})["ST"]


@dataclass(frozen=True)
class SiteOperator:
    """Maps unit-case displacements to nodal-averaged strains at site nodes."""
    site_nodes: dict
    nodes: np.ndarray  # all site nodes, concatenated
    elements: np.ndarray  # elements touching them
    B: np.ndarray  # centroid B of those elements
    average: object  # sparse (len(nodes), len(elements))
    dofs: np.ndarray

    def strains(self, U: np.ndarray) -> np.ndarray:
        """(len(nodes), 6, k) nodal-averaged strain for displacements U (3n, k)."""
        e = np.einsum("eij,ejk->eik", self.B, U[self.dofs])  # (m, 6, k)
        m, _, k = e.shape
        return (self.average @ e.reshape(m, -1)).reshape(len(self.nodes), 6, k)


def site_operator(mesh: TetMesh, site_nodes: dict) -> SiteOperator:
    nodes = np.concatenate(list(site_nodes.values()))
    touch = np.isin(mesh.cells[:, :4], nodes).any(axis=1)
    elems = np.flatnonzero(touch)
    cells = mesh.cells[elems]
    B = centroid_B(mesh.points, cells)
    vol = element_volumes(mesh.points, cells)
    # volume-weighted averaging over the touching elements: entry (i, e) is the
    # volume of element e when site node i is one of its corners
    import scipy.sparse as sp
    hit = cells[:, :4][None, :, :] == nodes[:, None, None]  # (nodes, elems, 4)
    W = hit.any(axis=2) * vol[None, :]
    A = sp.csr_matrix(W / W.sum(axis=1, keepdims=True))
    return SiteOperator(site_nodes, nodes, elems, B, A, element_dofs(cells))


def site_strain_history(op: SiteOperator, unit_strains: np.ndarray, coeffs: np.ndarray) -> dict:
    """Per site: max/min principal and max shear strain (n_frames,), each the
    mean over the site's nodes of the nodal values (seed 001).

    ``unit_strains`` (len(nodes), 6, k) from :meth:`SiteOperator.strains`;
    ``coeffs`` (k, n_frames)."""
    e = np.einsum("nik,kt->nti", unit_strains, coeffs)  # (nodes, frames, 6)
    meas = strain_measures(e)
    out, start = {}, 0
    for name, nd in op.site_nodes.items():
        sl = slice(start, start + len(nd))
        out[name] = {k: v[sl].mean(axis=0) for k, v in meas.items()}
        start += len(nd)
    return out
