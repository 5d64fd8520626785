"""Material fields of the FE bone: per-element Young's modulus, Poisson's ratio
and density. The FE engine takes per-element arrays, so CT-mapped laws (later
issues) plug in here without changing the solver."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class MaterialField:
    E: np.ndarray  # (m,) Pa
    nu: np.ndarray  # (m,)
    density: np.ndarray  # (m,) kg/m^3
    law: str
    citation: str


HOMOGENEOUS_PRESETS = {
    # Seed 000 (JoVE drop landing, flexible tibia): E = 17 GPa, nu = 0.3 and
    # density 1.9 g/cm^3 (the seed writes 1.9E-6 kg/cm^3; kg/mm^3 is meant).
    "seed000_cortical": {"E": 17e9, "nu": 0.3, "density": 1900.0,
                         "citation": "seed 000 (JoVE drop landing, flexible tibia): E 17 GPa, nu 0.3, 1.9 g/cm3"},
    # Seed 004 sensitivity: E = 21 GPa.
    "seed004_stiff": {"E": 21e9, "nu": 0.3, "density": 1900.0,
                      "citation": "seed 004 (mouse tibia) sensitivity case: E 21 GPa, nu 0.3"},
}


def homogeneous(n_elements: int, preset: str = "seed000_cortical") -> MaterialField:
    try:
        p = HOMOGENEOUS_PRESETS[preset]
    except KeyError:
        raise ValueError(f"unknown material preset '{preset}' (have {', '.join(HOMOGENEOUS_PRESETS)})") from None
    return MaterialField(np.full(n_elements, p["E"]), np.full(n_elements, p["nu"]),
                         np.full(n_elements, p["density"]), f"homogeneous:{preset}", p["citation"])
