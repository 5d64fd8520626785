"""Throughput of `bonestrain cohort` with one and with two local Dask workers.

Two kinds of unit, one thread each (issue 12 asks >= 1.8x on this 2-core machine):
- "fe": walk1's short window on the LHDL tibia at eight mesh sizes close together
  (units of similar cost, so the last round is not one long unit alone); the
  loads are computed once into a stage cache that both runs copy, so a unit is
  mesh + registration + sparse factorization + post: memory-bandwidth bound;
- "msk": the loads of eight windows of walk1 (fast SO, JRA, load history):
  OpenSim, compute bound.
Prints, per run, the whole command's wall time (cluster start and the cohort
report included: serial work that is the same for one or two workers) and the
units' span (first unit start to last unit end, from cohort_status.json: the
throughput of units), and the speed-ups of both. Then the machine's own ceiling
for two processes at once: the same unit command run alone and then two copies
side by side without Dask, and two copies of a pure compute loop (what two
cores give when nothing is shared): the Dask figure is read against those.
Run: BONESTRAIN_DATA=../shared/data .venv/bin/python benchmarks/cohort_scaling.py [fe|msk]
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import steal_percent  # noqa: E402  (benchmarks/ on the path)

SETS = ['output.fields="none"', "output.report=false", "boundary.compare=[]", "mesh.order=2",
        "trial.time=[1.0, 1.2]", "post.sections=[0.3, 0.5, 0.7]"]
SIZES = [4.0, 4.1, 4.2, 4.3, 4.4, 4.5, 4.6, 4.7]  # tet10 near the studies' size: units of ~30-40 s
WINDOWS = [[0.62, 1.22], [0.92, 1.52], [1.22, 1.82], [0.77, 1.37],
           [0.67, 1.27], [0.97, 1.57], [1.17, 1.77], [0.82, 1.42]]
SPIN = "import time\nt=time.perf_counter()\nx=0\nfor i in range(60_000_000): x += i\nprint(time.perf_counter()-t)"


def cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "bonestrain.cli", *args], capture_output=True, text=True, **kw)


def side_by_side(cmds: list[list[str]], env=None) -> float:
    """Wall time of the commands started together."""
    t = time.perf_counter()
    ps = [subprocess.Popen(c, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env) for c in cmds]
    for p in ps:
        if p.wait():
            raise SystemExit(f"{' '.join(cmds[0])}: exit {p.returncode}")
    return time.perf_counter() - t


def unit_span(store: Path) -> tuple[float, float]:
    """(first start to last end, sum of unit times) of a cohort store's units."""
    u = json.loads((store / "cohort_status.json").read_text())["units"]
    return max(x["ended"] for x in u) - min(x["started"] for x in u), sum(x["seconds"] for x in u)


def main(kind: str) -> None:
    work = Path(tempfile.mkdtemp(prefix="cohort_bench_"))
    try:
        cohort = work / "c.toml"
        if kind == "fe":
            axis = f'[[axis]]\nname = "mesh"\nkey = "mesh.size_mm"\nvalues = {SIZES}\n'
            sets = SETS
        else:
            axis = f'[[axis]]\nname = "window"\nkey = "trial.time"\nvalues = {WINDOWS}\n'
            sets = ['run.stop_after="loads"']
        cohort.write_text(f'[cohort]\nname = "bench"\nstudy = "example:walk1_lhdl_tibia"\nset = {json.dumps(sets)}\n'
                          f'threads_per_worker = 1\n{axis}')
        warm = work / "cache0"
        if kind == "fe":
            r = cli("msk", "example:walk1_lhdl_tibia", "--out", str(work / "msk"), "--cache", str(warm), "--quiet",
                    *sum((["--set", s] for s in SETS), []))
            if r.returncode:
                raise SystemExit(r.stderr[-2000:])
        else:
            warm.mkdir()
        print(f"host steal {steal_percent():.0f} %, load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
        wall, span = {}, {}
        n_units = len(SIZES if kind == "fe" else WINDOWS)
        for n in (1, 2):
            cache = work / f"cache{n}"
            shutil.copytree(warm, cache)
            t = time.perf_counter()
            r = cli("cohort", str(cohort), "--out", str(work / f"store{n}"), "--workers", str(n), "--cache", str(cache))
            wall[n] = time.perf_counter() - t
            if r.returncode:
                raise SystemExit(r.stderr[-2000:])
            span[n], busy = unit_span(work / f"store{n}")
            print(f"{kind}: {n} worker{'s' if n > 1 else ' '}: {n_units} units: command {wall[n]:6.1f} s, units' span "
                  f"{span[n]:6.1f} s ({busy / n_units:.1f} s per unit)")
        print(f"{kind}: speed-up with 2 workers: units' throughput {span[1] / span[2]:.2f}x; "
              f"whole command {wall[1] / wall[2]:.2f}x")
        # the ceiling: one unit's command alone, then two copies side by side (no Dask, separate caches)
        env = dict(os.environ, MKL_NUM_THREADS="1", OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1",
                   BONESTRAIN_THREADS="1")
        sets_one = sets + ([f"mesh.size_mm={SIZES[0]}"] if kind == "fe" else [f"trial.time={WINDOWS[0]}"])

        def unit_cmd(i):
            c = work / f"ceil{i}"
            if c.exists():
                shutil.rmtree(c)
            shutil.copytree(warm, c)
            return [sys.executable, "-m", "bonestrain.cli", "run", "example:walk1_lhdl_tibia", "--quiet",
                    "--out", str(work / f"ceil_out{i}_{time.monotonic_ns()}"), "--cache", str(c),
                    *[f"--set={s}" for s in sets_one]]
        one = side_by_side([unit_cmd(0)], env)
        two = side_by_side([unit_cmd(1), unit_cmd(2)], env)
        print(f"ceiling, one unit command: alone {one:.1f} s, two side by side {two:.1f} s: "
              f"{2 * one / two:.2f}x the throughput")
        spin = [sys.executable, "-c", SPIN]
        s1 = side_by_side([spin])
        s2 = side_by_side([spin, spin])
        print(f"ceiling, pure compute loop: alone {s1:.1f} s, two side by side {s2:.1f} s: {2 * s1 / s2:.2f}x")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "fe")
