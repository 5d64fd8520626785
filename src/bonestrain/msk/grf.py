"""Ground reaction force files: unit and consistency checks before OpenSim sees
them. A plate exported in mm or N mm, or a GRF that does not cover the motion,
gives a clear error naming the file and the column, instead of silently wrong
joint loads."""
from __future__ import annotations

import numpy as np

from ..errors import InputError
from .storage import Storage

# Plausibility bounds in SI: centres of pressure within a 5 m laboratory, free
# moments below 100 N m (walking ~5-20 N m, landing < 50 N m), vertical forces
# below 15 body weights (landing peaks 3-8 BW; seed 000, Milgrom).
MAX_COP_M = 5.0
MAX_FREE_MOMENT_NM = 100.0
MAX_FORCE_BW = 15.0


def check_grf(grf: Storage, *, body_weight_n: float | None = None,
              coordinates_time: np.ndarray | None = None) -> None:
    """Raise InputError for GRF data in the wrong units or not covering the motion."""
    src = grf.source or grf.name
    for j, lab in enumerate(grf.labels):
        col = np.abs(grf.data[:, j])
        if lab.endswith(("_px", "_py", "_pz")) and col.max() > MAX_COP_M:
            raise InputError(f"{src}: column '{lab}' reaches {col.max():.1f}: centre of pressure "
                             "is expected in m (file in mm?)")
        if ("torque" in lab or lab.endswith(("_mx", "_my", "_mz"))) and col.max() > MAX_FREE_MOMENT_NM:
            raise InputError(f"{src}: column '{lab}' reaches {col.max():.0f}: moments are expected in "
                             "N m (file in N mm?)")
        if body_weight_n and ("force_v" in lab) and col.max() > MAX_FORCE_BW * body_weight_n:
            raise InputError(f"{src}: column '{lab}' reaches {col.max() / body_weight_n:.0f} body "
                             "weights: forces are expected in N")
    if coordinates_time is not None:
        t = np.asarray(coordinates_time)
        if t[0] < grf.time[0] - 1e-6 or t[-1] > grf.time[-1] + 1e-6:
            raise InputError(f"{src}: column 'time' covers {grf.time[0]:.3f}-{grf.time[-1]:.3f} s but the "
                             f"motion covers {t[0]:.3f}-{t[-1]:.3f} s")
