"""CalculiX (Abaqus-style) input decks of a bone model, and the reader of its
printed results, for cross-checks against an independent solver (ccx).

The deck is in SI units (m, Pa, N). Elements: C3D4 (tet4), C3D10 (tet10: the
CalculiX node order equals VTK's), C3D8 (hex8). Each distinct (E, nu) pair is
one material (CT-mapped models group moduli before export, as 001 and 002 do).
Results are requested with *NODE PRINT (U) and *EL PRINT (E) into the .dat file.
"""
from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np

from ..errors import InputError

CCX_TYPE = {4: "C3D4", 10: "C3D10", 8: "C3D8"}


def write_inp(path, points, cells, E, nu, *, fixed_dofs=(), loads=None, title="bonestrain") -> Path:
    """Write a linear static deck; ``fixed_dofs`` are 0-based global DOFs
    (3 * node + direction), ``loads`` a nodal force vector (3n,)."""
    path = Path(path)
    E = np.broadcast_to(np.asarray(E, float), (len(cells),))
    nu = np.broadcast_to(np.asarray(nu, float), (len(cells),))
    et = CCX_TYPE[cells.shape[1]]
    lines = [f"** {title}", "*HEADING", title, "*NODE, NSET=NALL"]
    lines += [f"{i + 1}, {x:.12e}, {y:.12e}, {z:.12e}" for i, (x, y, z) in enumerate(points)]
    groups, inv = np.unique(np.column_stack([E, nu]), axis=0, return_inverse=True)
    inv = inv.ravel()
    for g, (Eg, nug) in enumerate(groups):
        ids = np.flatnonzero(inv == g)
        lines.append(f"*ELEMENT, TYPE={et}, ELSET=EG{g + 1}")
        for e in ids:
            lines.append(", ".join([str(e + 1)] + [str(n + 1) for n in cells[e]]))
    lines.append("*ELSET, ELSET=EALL")
    lines += [f"EG{g + 1}" for g in range(len(groups))]
    for g, (Eg, nug) in enumerate(groups):
        lines += [f"*MATERIAL, NAME=M{g + 1}", "*ELASTIC", f"{Eg:.10e}, {nug:.10f}",
                  f"*SOLID SECTION, ELSET=EG{g + 1}, MATERIAL=M{g + 1}"]
    fixed = np.asarray(fixed_dofs, dtype=np.int64)
    if len(fixed):
        lines.append("*BOUNDARY")
        lines += [f"{d // 3 + 1}, {d % 3 + 1}, {d % 3 + 1}, 0.0" for d in np.sort(fixed)]
    lines += ["*STEP", "*STATIC"]
    if loads is not None:
        f = np.asarray(loads, float)
        nz = np.flatnonzero(f)
        if len(nz):
            lines.append("*CLOAD")
            lines += [f"{d // 3 + 1}, {d % 3 + 1}, {f[d]:.12e}" for d in nz]
    lines += ["*NODE PRINT, NSET=NALL", "U", "*EL PRINT, ELSET=EALL", "E", "*END STEP"]
    path.write_text("\n".join(lines) + "\n")
    return path


def run_ccx(inp: Path, *, ccx: str = "ccx", timeout: float = 600) -> Path:
    """Run CalculiX on ``inp`` (in its folder); returns the .dat path."""
    inp = Path(inp)
    r = subprocess.run([ccx, inp.stem], cwd=inp.parent, capture_output=True, text=True, timeout=timeout,
                       env={"OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin:/usr/local/bin"})
    dat = inp.with_suffix(".dat")
    if r.returncode != 0 or not dat.is_file() or "ERROR" in r.stdout:
        raise InputError(f"{inp}: ccx failed: {(r.stdout + r.stderr)[-500:]}")
    return dat


def read_dat(path, n_nodes: int, n_elements: int) -> tuple[np.ndarray, np.ndarray]:
    """Displacements (n, 3) and strains per element and integration point
    (m, q, 6) in engineering Voigt order xx yy zz yz xz xy from a ccx .dat file
    (ccx prints tensor strains exx..eyz; shears are doubled here)."""
    text = Path(path).read_text().splitlines()
    U = np.full((n_nodes, 3), np.nan)
    strains: dict[int, list] = {}
    mode = None
    for line in text:
        s = line.strip()
        if not s:
            continue
        low = s.lower()
        if low.startswith("displacements"):
            mode = "u"
            continue
        if low.startswith("strains"):
            mode = "e"
            continue
        if low[0].isalpha():
            mode = None
            continue
        parts = s.split()
        if mode == "u" and len(parts) == 4:
            U[int(parts[0]) - 1] = [float(x) for x in parts[1:]]
        elif mode == "e" and len(parts) == 8:
            e = int(parts[0]) - 1
            exx, eyy, ezz, exy, exz, eyz = (float(x) for x in parts[2:])
            strains.setdefault(e, []).append([exx, eyy, ezz, 2 * eyz, 2 * exz, 2 * exy])
    if np.isnan(U).any():
        raise InputError(f"{path}: displacements missing for {int(np.isnan(U[:, 0]).sum())} nodes")
    if len(strains) != n_elements:
        raise InputError(f"{path}: strains for {len(strains)} of {n_elements} elements")
    q = len(strains[0])
    return U, np.array([strains[e] for e in range(n_elements)]).reshape(n_elements, q, 6)
