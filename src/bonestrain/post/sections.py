"""Section forces of a long bone from the free body of its proximal part.

The internal force and moment at a transverse section, acting on the distal
part, equal the resultant of all loads applied to the proximal part (static
equilibrium of the proximal part); with the FE's own nodal loads this is exact
for the FE model. Reported at the section's area centroid in the section frame
(e1 anterior, e2 = e3 x e1, e3 along the bone towards proximal): N = axial
(+ tension), Vx, Vy shear along e1, e2, Mx, My bending about e1, e2, T torsion
about e3. SI units.
"""
from __future__ import annotations

import numpy as np

from ..fe.static import resultant
from .sites import SectionFrame


def section_operator(points: np.ndarray, unit_loads: np.ndarray, frame: SectionFrame) -> np.ndarray:
    """(6, k) section resultant [N Vx Vy T Mx My reordered below] per unit case."""
    above = np.flatnonzero((points - frame.centre) @ frame.e3 > 0)
    dofs = (3 * above[:, None] + np.arange(3)).ravel()
    R = resultant(points[above], unit_loads[dofs], about=frame.centre)  # (6, k) body axes
    E = np.stack([frame.e1, frame.e2, frame.e3])
    f, m = E @ R[:3], E @ R[3:]
    return np.vstack([f[2], f[0], f[1], m[0], m[1], m[2]])  # N, Vx, Vy, Mx, My, T


SECTION_COLUMNS = ("N", "Vx", "Vy", "Mx", "My", "T")
