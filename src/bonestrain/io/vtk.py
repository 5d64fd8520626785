"""VTK files: VTU meshes with cell/point data (through meshio) and the ascii VTP
polydata of the OpenSim geometry folder."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..errors import InputError


def write_vtu(path, points, cells, cell_type: str, *, point_data=None, cell_data=None) -> Path:
    import meshio
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    mesh = meshio.Mesh(points, [(cell_type, cells)], point_data=point_data or {},
                       cell_data={k: [v] for k, v in (cell_data or {}).items()})
    mesh.write(path)
    return path


def read_vtu(path):
    import meshio
    m = meshio.read(Path(path))
    cb = m.cells[0]
    return m.points, cb.data, cb.type, m.point_data, {k: v[0] for k, v in m.cell_data.items()}


def read_vtp_ascii(path) -> tuple[np.ndarray, np.ndarray]:
    """Points (n, 3) and triangles (m, 3) of an ascii VTK PolyData file (OpenSim
    geometry). Polygons with more than three vertices are fanned into triangles."""
    path = Path(path)
    text = path.read_text()

    m = re.search(r"<Points>.*?<DataArray[^>]*>(.*?)</DataArray>", text, re.S)
    if not m:
        raise InputError(f"{path}: no ascii <Points> data array")
    pts = np.array(m.group(1).split(), dtype=float).reshape(-1, 3)
    polys = re.search(r"<Polys>(.*?)</Polys>", text, re.S)
    if not polys:
        raise InputError(f"{path}: no <Polys> section")
    block = polys.group(1)
    conn = np.array(re.search(r'Name="connectivity"[^>]*>(.*?)</DataArray>', block, re.S).group(1).split(), int)
    offs = np.array(re.search(r'Name="offsets"[^>]*>(.*?)</DataArray>', block, re.S).group(1).split(), int)
    tris, start = [], 0
    for end in offs:
        poly = conn[start:end]
        for k in range(1, len(poly) - 1):
            tris.append((poly[0], poly[k], poly[k + 1]))
        start = end
    return pts, np.array(tris, dtype=np.int64)
