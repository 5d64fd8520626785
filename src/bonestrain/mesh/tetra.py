"""Tetrahedral volume meshing of a closed bone surface with gmsh (HXT).

The segmented surface is over-resolved for a whole-bone FE model (the LHDL tibia
has ~1.4 mm triangles, which would give ~1M tetrahedra). gmsh re-parametrises it
(``classifySurfaces`` at 40 degrees: at pi the "Invalid exterior boundary mesh"
failure of MACHINE_NOTES.md appears) and re-meshes it at the target size, then
fills the volume with HXT (Marot, Pellerin & Remacle 2019, IJNME 117:967).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import GeometryError
from .surface import TriangleSurface, check_watertight


@dataclass(frozen=True)
class TetMesh:
    """A tetrahedral mesh: ``points`` (n, 3) in metres, ``cells`` (m, 4) or (m, 10)
    in VTK node order, ``surface_faces`` (k, 3) boundary triangles (corner nodes)."""

    points: np.ndarray
    cells: np.ndarray
    surface_faces: np.ndarray
    meta: dict = field(default_factory=dict)

    @property
    def cell_type(self) -> str:
        return {4: "tetra", 10: "tetra10"}[self.cells.shape[1]]

    @property
    def surface_nodes(self) -> np.ndarray:
        return np.unique(self.surface_faces)

    def transformed(self, rotation: np.ndarray, translation: np.ndarray, scale: float = 1.0) -> "TetMesh":
        """x' = scale * R x + t (a similarity; keeps the node order)."""
        pts = scale * self.points @ np.asarray(rotation).T + np.asarray(translation)
        return TetMesh(pts, self.cells, self.surface_faces, dict(self.meta))


def boundary_faces(cells: np.ndarray) -> np.ndarray:
    """Triangles of the mesh boundary (faces belonging to one tetrahedron only),
    oriented outwards, from the corner nodes of tet4/tet10 cells."""
    c = cells[:, :4]
    # Faces opposite each vertex, ordered so that the normal points away from it
    # for a positively oriented tetrahedron.
    faces = np.concatenate([c[:, [1, 2, 3]], c[:, [0, 3, 2]], c[:, [0, 1, 3]], c[:, [0, 2, 1]]])
    key = np.sort(faces, axis=1)
    _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    return faces[counts[inv.ravel()] == 1]


def tet_volumes(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    p = points[cells[:, :4]]
    return np.einsum("ij,ij->i", p[:, 1] - p[:, 0], np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0])) / 6.0


def tets_from_gmsh(order: int) -> tuple[np.ndarray, np.ndarray]:
    """Points (n, 3) and tetrahedra (m, 4|10, VTK order) of the current gmsh
    model, with nodes used by no tetrahedron dropped (they would be free DOFs)."""
    import gmsh
    node_tags, coords, _ = gmsh.model.mesh.getNodes()
    _, enodes = gmsh.model.mesh.getElementsByType(4 if order == 1 else 11)
    if len(enodes) == 0:
        raise GeometryError("gmsh produced no tetrahedra")
    npe = 4 if order == 1 else 10
    index = np.full(int(node_tags.max()) + 1, -1, dtype=np.int64)
    index[node_tags.astype(np.int64)] = np.arange(len(node_tags))
    cells = index[enodes.astype(np.int64).reshape(-1, npe)]
    if order == 2:
        cells = cells[:, [0, 1, 2, 3, 4, 5, 6, 7, 9, 8]]  # gmsh -> VTK edge order
    points = coords.reshape(-1, 3)
    used = np.unique(cells)
    remap = np.full(len(points), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return points[used], remap[cells]


def mesh_surface(surface: TriangleSurface, *, size: float = 2.5e-3, order: int = 1,
                 feature_angle_deg: float = 40.0, threads: int = 1, name: str | None = None) -> TetMesh:
    """Tetrahedral mesh of the solid bounded by a watertight surface.

    ``size`` is the target element edge length in metres (2.5 mm gives ~140k tets
    on the LHDL tibia); ``order`` 1 (tet4) or 2 (tet10). ``threads`` 1 keeps the
    mesh reproducible: multi-threaded HXT gives a different mesh on every run.
    """
    import gmsh

    check_watertight(surface, name=name)
    scale = 1e3  # gmsh works in mm here: its tolerances are absolute
    gmsh.initialize(["-noenv"]) if not gmsh.isInitialized() else None
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.option.setNumber("General.NumThreads", threads)
        gmsh.model.add("bone")
        tag = gmsh.model.addDiscreteEntity(2)
        gmsh.model.mesh.addNodes(2, tag, np.arange(1, len(surface.points) + 1),
                                 (surface.points * scale).ravel())
        gmsh.model.mesh.addElementsByType(tag, 2, [], (surface.faces + 1).ravel())
        gmsh.model.mesh.classifySurfaces(np.deg2rad(feature_angle_deg), True, True, np.pi)
        gmsh.model.mesh.createGeometry()
        surfs = [e[1] for e in gmsh.model.getEntities(2)]
        loop = gmsh.model.geo.addSurfaceLoop(surfs)
        gmsh.model.geo.addVolume([loop])
        gmsh.model.geo.synchronize()
        gmsh.option.setNumber("Mesh.MeshSizeMax", size * scale)
        gmsh.option.setNumber("Mesh.MeshSizeMin", 0.5 * size * scale)
        gmsh.option.setNumber("Mesh.Algorithm", 6)     # Frontal-Delaunay surfaces
        gmsh.option.setNumber("Mesh.Algorithm3D", 10)  # HXT
        gmsh.option.setNumber("Mesh.Optimize", 1)
        gmsh.model.mesh.generate(3)
        if order == 2:
            # straight-sided tet10 (mid-edge nodes at edge midpoints): snapping
            # them onto the re-parametrised bone surface inverts elements on
            # coarse meshes, and the surface is only piecewise flat anyway
            gmsh.option.setNumber("Mesh.SecondOrderLinear", 1)
            gmsh.model.mesh.setOrder(2)
        points, cells = tets_from_gmsh(order)
    except Exception as exc:  # gmsh raises plain Exception with its message
        raise GeometryError(f"{name or surface.source}: gmsh failed to mesh the volume: {exc}") from None
    finally:
        gmsh.finalize()
    points = points / scale
    vol = tet_volumes(points, cells)
    if (vol <= 0).any():
        bad = vol <= 0
        cells[bad, :4] = cells[bad][:, [0, 2, 1, 3]]  # not expected from gmsh; guard anyway
        if order == 2:
            cells[bad, 4:] = cells[bad][:, [6, 5, 4, 7, 9, 8]]
    meta = {"mesher": "gmsh HXT", "gmsh_version": gmsh.__version__, "target_size_m": size,
            "order": order, "n_nodes": int(len(points)), "n_cells": int(len(cells)),
            "volume_m3": float(tet_volumes(points, cells).sum())}
    return TetMesh(points, cells, boundary_faces(cells), meta)
