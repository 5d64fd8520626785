"""The static FE artifacts: the load model of a boundary-condition strategy
(unit load cases, couplings, supports), its unit solutions (one factorization,
one solve per case), the coefficient matrix that turns them into every frame,
and the section cuts checked clear of the coupling patches."""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.provenance import write_json


@dataclass(frozen=True)
class StaticSolution:
    """Frame k's displacement is ``solution.U @ coefficients[:, k]`` (superposition)."""
    load_model: object  # bonestrain.coupling.loadmodel.LoadModel
    solution: object  # bonestrain.coupling.boundary.UnitSolution
    coefficients: np.ndarray  # (n_cases, n_frames)
    cuts: dict  # section level -> bonestrain.post.sections cut
    # a femur's neck axis and trochanter for seed 002's sites (stages.post.femur_geometry),
    # found before the solve; None when no output needs it
    femur_geometry: dict | None = None


def save_solution(sol, folder: Path) -> None:
    """A UnitSolution: U.npy (dense), the reactions as their non-zero rows."""
    arrays = {"U": sol.U}
    R = np.asarray(sol.reactions)
    rows = np.flatnonzero(R.any(axis=1))  # the non-zero rows (no |R| copy of a 215 MB matrix)
    arrays["reaction_rows"], arrays["reaction_values"], arrays["n_dof"] = rows, R[rows], np.array(R.shape)
    for k in ("rigid_acceleration", "inertial_forces"):
        v = getattr(sol, k, None)
        if v is not None:
            arrays[k] = v
    np.save(folder / "U.npy", arrays.pop("U"))
    np.savez(folder / "solution.npz", **arrays)
    write_json(folder / "timings.json", sol.timings)


def load_solution(folder: Path):
    from ..coupling.boundary import UnitSolution
    U = np.load(folder / "U.npy", mmap_mode=None)
    z = np.load(folder / "solution.npz")
    R = np.zeros(tuple(z["n_dof"]))
    R[z["reaction_rows"]] = z["reaction_values"]
    timings = json.loads((folder / "timings.json").read_text())
    timings["cached"] = True
    return UnitSolution(U=U, reactions=R, timings=timings,
                        rigid_acceleration=z["rigid_acceleration"] if "rigid_acceleration" in z.files else None,
                        inertial_forces=z["inertial_forces"] if "inertial_forces" in z.files else None)
