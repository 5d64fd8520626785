"""Analytic shapes meshed with gmsh (OpenCASCADE kernel), for verification of
the FE engine against closed-form solutions and for benchmarks."""
from __future__ import annotations

import numpy as np

from .tetra import TetMesh, boundary_faces


def _mesh_occ(build, size, order):
    import gmsh
    gmsh.initialize(["-noenv"])
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("shape")
        build(gmsh.model.occ)
        gmsh.model.occ.synchronize()
        gmsh.option.setNumber("Mesh.MeshSizeMax", size)
        gmsh.option.setNumber("Mesh.MeshSizeMin", 0.5 * size)
        gmsh.option.setNumber("Mesh.Algorithm3D", 10)
        gmsh.model.mesh.generate(3)
        if order == 2:
            gmsh.model.mesh.setOrder(2)
        tags, coords, _ = gmsh.model.mesh.getNodes()
        _, en = gmsh.model.mesh.getElementsByType(4 if order == 1 else 11)
    finally:
        gmsh.finalize()
    npe = 4 if order == 1 else 10
    idx = np.full(int(tags.max()) + 1, -1, dtype=np.int64)
    idx[tags.astype(np.int64)] = np.arange(len(tags))
    cells = idx[en.astype(np.int64).reshape(-1, npe)]
    if order == 2:
        cells = cells[:, [0, 1, 2, 3, 4, 5, 6, 7, 9, 8]]
    pts = coords.reshape(-1, 3)
    used = np.unique(cells)
    remap = np.full(len(pts), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    cells = remap[cells]
    return TetMesh(pts[used], cells, boundary_faces(cells), {"order": order, "size": size})


def tube_mesh(outer_radius: float, inner_radius: float, length: float, size: float,
              order: int = 1) -> TetMesh:
    """Hollow circular tube along +z from z = 0 to z = length."""
    def build(occ):
        o = occ.addCylinder(0, 0, 0, 0, 0, length, outer_radius)
        i = occ.addCylinder(0, 0, -length, 0, 0, 3 * length, inner_radius)
        occ.cut([(3, o)], [(3, i)])
    return _mesh_occ(build, size, order)


def box_mesh(lx: float, ly: float, lz: float, size: float, order: int = 1) -> TetMesh:
    return _mesh_occ(lambda occ: occ.addBox(0, 0, 0, lx, ly, lz), size, order)
