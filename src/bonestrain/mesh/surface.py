"""Closed triangle surfaces of bones: reading, checks, geometric measures.

A :class:`TriangleSurface` is the artifact between segmentation and volume
meshing. It is only accepted for meshing when it is *watertight*: every edge is
shared by exactly two triangles, with opposite orientations (a closed, oriented
2-manifold), and the enclosed volume is positive (normals point outwards).
"""
from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import GeometryError, InputError


@dataclass(frozen=True)
class TriangleSurface:
    points: np.ndarray  # (n, 3) float, SI metres once converted
    faces: np.ndarray  # (m, 3) int, 0-based
    units: str = "m"
    source: str = ""

    def scaled(self, factor: float, units: str) -> "TriangleSurface":
        return TriangleSurface(self.points * factor, self.faces, units, self.source)

    @property
    def face_normals(self) -> np.ndarray:
        p = self.points[self.faces]
        n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    @property
    def face_areas(self) -> np.ndarray:
        p = self.points[self.faces]
        return 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)

    @property
    def face_centroids(self) -> np.ndarray:
        return self.points[self.faces].mean(axis=1)

    def volume(self) -> float:
        """Enclosed volume by the divergence theorem (positive for outward normals)."""
        p = self.points[self.faces]
        return float(np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0)


def read_matlab_triangulation(path: str | Path, *, units: str = "mm") -> TriangleSurface:
    """Read a MATLAB ``triangulation`` object saved in a .mat file (LHDL bones).

    ``scipy.io.loadmat`` returns such objects as opaque MCOS references; their data
    sit in the file's hidden ``__function_workspace__``, itself a MAT-5 stream. We
    parse that stream and take the (n, 3) float array of points and the (m, 3)
    integer-valued array of 1-based connectivity from the object's properties.
    """
    import scipy.io as sio
    from scipy.io.matlab._mio5 import MatFile5Reader

    path = Path(path)
    try:
        top = sio.loadmat(str(path))
        ws = top["__function_workspace__"].tobytes()
    except (OSError, ValueError, KeyError) as exc:
        raise InputError(f"{path}: not a MATLAB file holding a triangulation object ({exc})") from None
    # The workspace stream starts with a 4-byte version/endian tag and 4 bytes of
    # padding; prepending a standard 128-byte MAT header makes it a readable file.
    header = b"MATLAB 5.0 MAT-file".ljust(116, b" ") + b"\x00" * 8 + ws[:4]
    rdr = MatFile5Reader(io.BytesIO(header + ws[8:]), struct_as_record=True, squeeze_me=False)
    rdr.mat_stream.seek(128)
    rdr.initialize_read()
    hdr, _ = rdr.read_var_header()
    obj = rdr.read_var_array(hdr, process=False)
    arrays = []

    def walk(x, depth=0):
        if depth > 12 or not isinstance(x, np.ndarray):
            return
        if x.dtype == object:
            for e in x.flat:
                walk(e, depth + 1)
        elif x.dtype.names:
            for n in x.dtype.names:
                for e in x[n].flat:
                    walk(e, depth + 1)
        elif x.ndim == 2 and x.shape[1] == 3 and x.shape[0] >= 4 and x.dtype.kind == "f":
            arrays.append(np.asarray(x))

    walk(obj)
    conn = [a for a in arrays if np.all(a == np.round(a)) and a.min() >= 1]
    pts = [a for a in arrays if not np.all(a == np.round(a))]
    if not conn or not pts:
        raise InputError(f"{path}: no (n, 3) points and (m, 3) connectivity found in the "
                         "triangulation object")
    points = max(pts, key=len)
    faces = max(conn, key=len).astype(np.int64) - 1
    if faces.max() >= len(points):
        raise InputError(f"{path}: connectivity refers to point {faces.max() + 1} of {len(points)}")
    factor = {"mm": 1e-3, "m": 1.0, "cm": 1e-2}[units]
    return TriangleSurface(points * factor, faces, "m", str(path))


def read_surface(path: str | Path, *, units: str = "mm") -> TriangleSurface:
    """Read a bone surface: MATLAB triangulation (.mat) or any triangle format
    meshio reads (.stl, .ply, .obj, .off, .vtk...). Coordinates in ``units``."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: surface file not found")
    if path.suffix.lower() == ".mat":
        return read_matlab_triangulation(path, units=units)
    import meshio
    try:
        m = meshio.read(path)
    except Exception as exc:  # meshio raises several types for unreadable files
        raise InputError(f"{path}: cannot read surface ({exc})") from None
    tris = [c.data for c in m.cells if c.type == "triangle"]
    if not tris:
        raise InputError(f"{path}: no triangles (cell types: {', '.join(c.type for c in m.cells)})")
    factor = {"mm": 1e-3, "m": 1.0, "cm": 1e-2}[units]
    pts, faces = np.asarray(m.points, float), np.vstack(tris).astype(np.int64)
    # STL stores each triangle's vertices separately: merge coincident points
    key, inv = np.unique(np.round(pts, 9), axis=0, return_inverse=True)
    return TriangleSurface(key * factor, inv.ravel()[faces], "m", str(path))


def check_watertight(surface: TriangleSurface, *, name: str | None = None) -> None:
    """Raise GeometryError unless the surface is closed, manifold and consistently
    oriented with outward normals. The message names the file and what fails."""
    name = name or surface.source or "surface"
    f = surface.faces
    if f.ndim != 2 or f.shape[1] != 3 or len(f) < 4:
        raise GeometryError(f"{name}: expected (m, 3) triangles, got shape {f.shape}")
    if not np.all(np.isfinite(surface.points)):
        raise GeometryError(f"{name}: point coordinates contain NaN or inf")
    degenerate = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
    if degenerate.any():
        raise GeometryError(f"{name}: {int(degenerate.sum())} degenerate triangles (repeated vertex)")
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    undirected = np.sort(directed, axis=1)
    _, counts = np.unique(undirected, axis=0, return_counts=True)
    open_edges = int((counts == 1).sum())
    nonmanifold = int((counts > 2).sum())
    if open_edges:
        raise GeometryError(f"{name}: not watertight: {open_edges} boundary edges (holes) "
                            "where every edge must be shared by two triangles")
    if nonmanifold:
        raise GeometryError(f"{name}: not watertight: {nonmanifold} non-manifold edges "
                            "shared by more than two triangles")
    _, dcounts = np.unique(directed, axis=0, return_counts=True)
    if (dcounts > 1).any():
        raise GeometryError(f"{name}: inconsistent triangle orientation on "
                            f"{int((dcounts > 1).sum())} edges")
    if surface.volume() <= 0:
        raise GeometryError(f"{name}: enclosed volume is not positive: normals point inwards")


def connected_components(faces: np.ndarray) -> np.ndarray:
    """Component label per face (faces sharing a vertex are connected)."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components as cc

    m = len(faces)
    rows = np.repeat(np.arange(m), 3)
    inc = sp.csr_matrix((np.ones(3 * m), (rows, faces.ravel())))
    _, lab = cc(inc @ inc.T, directed=False)
    return lab
