"""How wide the solver's right-hand-side blocks should be (issue 22): the time of
150 unit solves as a ratio to the factorization, and the memory they add, for
several ``fe.static.RHS_BLOCK_BYTES``, on one factorization of a tet10 tube
near the demo's size (~180k DOF). Each block size runs in its own process, so
that its peak RSS is its own. Prints figures; asserts nothing.

    .venv/bin/python benchmarks/solve_blocks.py [--size-mm 3.2] [--blocks 100 50 25]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys

from _common import steal_percent  # noqa: E402  (benchmarks/ on the path)

CHILD = r"""
import json, resource, sys
import numpy as np
from bonestrain.core.memory import release_free_memory, tune_allocator
tune_allocator()
import bonestrain.fe.static as fs
from bonestrain.fe.assembly import stiffness_matrix
from bonestrain.fe.materials import isotropic_D
from bonestrain.mesh.primitives import tube_mesh
size, block = float(sys.argv[1]), float(sys.argv[2])
m = tube_mesh(0.012, 0.006, 0.36, size * 1e-3, order=2)
K = stiffness_matrix(m.points, m.cells, isotropic_D(np.full(len(m.cells), 17e9), 0.3))
base = np.flatnonzero(m.points[:, 2] < 1e-9)
sm = fs.StaticModel.build(K, m.points, (3 * base[:, None] + np.arange(3)).ravel())
F = np.zeros((K.shape[0], 150))
F[np.random.default_rng(0).integers(0, K.shape[0], 150), np.arange(150)] = 1.0
F[sm.fixed_dofs] = 0.0
release_free_memory()
rss = lambda: int([ln for ln in open('/proc/self/status') if ln.startswith('VmRSS')][0].split()[1]) / 1024
before, peak0 = rss(), resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
fs.RHS_BLOCK_BYTES = block * 1e6
times = [sm.solve(F).timings["substitution_s"] for _ in range(3)]
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps({"dof": int(K.shape[0]), "factor_s": sm.factor.factor_seconds, "subst_s": sorted(times)[1],
                  "before_mb": before, "factor_peak_mb": peak0, "peak_mb": peak}))
"""


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--size-mm", type=float, default=3.2)
    ap.add_argument("--blocks", type=float, nargs="+", default=[100, 50, 25])
    a = ap.parse_args()
    print(f"host steal {steal_percent():.0f} %")
    for b in a.blocks:
        r = json.loads(subprocess.run([sys.executable, "-c", CHILD, str(a.size_mm), str(b)], check=True,
                                      capture_output=True, text=True).stdout.strip().splitlines()[-1])
        added = r["peak_mb"] - r["before_mb"]
        note = "" if r["peak_mb"] > r["factor_peak_mb"] else " (below the factorization's own peak)"
        print(f"{b:5.0f} MB blocks, {r['dof']} DOF: 150 solves {r['subst_s'] / r['factor_s']:.2f} x factorization "
              f"({r['subst_s']:.2f} s of {r['factor_s']:.2f} s), peak +{added:.0f} MB over the factor{note}")


if __name__ == "__main__":
    main()
