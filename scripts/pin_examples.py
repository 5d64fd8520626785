"""Pin (record) or check the numbers of the shipped example studies.

    python scripts/pin_examples.py record --pins DIR [--only NAME ...] [--set table.key=value ...]
    python scripts/pin_examples.py check  --pins DIR [--only NAME ...] [--rtol 1e-9]
    python scripts/pin_examples.py compare RUN_DIR_A RUN_DIR_B [--rtol 1e-9]

``record`` runs every shipped example (``bonestrain run example:NAME``) and keeps
the numbers a user reads: every number of ``results/*.json``, ``loads/summary.json``
and of the CSV tables in ``results/`` and ``loads/``, except timings, paths, cache
states and versions (``pinned_numbers``). ``check`` runs them again and compares
number by number, relative to the largest magnitude of the same quantity (a
column of a table, or one JSON value), so a refactor that must leave the numbers
unchanged can be shown to. Only the CLI is used: the script runs on any version.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# keys whose values change from run to run or machine to machine, not with the science
VOLATILE = re.compile(r"(timing|_time_s$|^time_s$|elapsed|wall|seconds|cache|version|platform|python|path|"
                      r"^source$|^study$|^model$|^grf$|^file$|^ct$|^ct_path$|^figure|^out|dir$|host|cpu|"
                      r"^command$|^inputs$|^packages$|^rss|memory|^started|^finished|^date|steal|threads|"
                      r"^(assembly|factor|solve)_s$)",
                      re.IGNORECASE)


def examples() -> list[str]:
    out = subprocess.run([sys.executable, "-m", "bonestrain.cli", "examples"], capture_output=True, text=True,
                         check=True).stdout
    names = []
    for line in out.splitlines():
        if "(cohort" in line:
            continue
        m = re.match(r"\s*(?:example:)?([A-Za-z0-9_]+)\b", line)
        if m and m.group(1) not in ("Shipped", "shipped", "run", "bonestrain", "example"):
            names.append(m.group(1))
    return names


def _walk_json(obj, prefix: str, out: dict) -> None:
    if isinstance(obj, dict):
        for k, v in obj.items():
            if VOLATILE.search(str(k)):
                continue
            _walk_json(v, f"{prefix}/{k}", out)
    elif isinstance(obj, list):
        if obj and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in obj):
            out[prefix] = [float(v) for v in obj]
        else:
            for i, v in enumerate(obj):
                _walk_json(v, f"{prefix}[{i}]", out)
    elif isinstance(obj, bool):
        out[prefix] = obj
    elif isinstance(obj, (int, float)):
        out[prefix] = float(obj)


def _csv_columns(path: Path) -> dict:
    with open(path, newline="") as fh:
        rows = [r for r in csv.reader(fh) if r and not r[0].startswith("#")]
    if not rows:
        return {}
    head, body = rows[0], rows[1:]
    cols = {}
    for j, name in enumerate(head):
        vals = []
        ok = True
        for r in body:
            try:
                vals.append(float(r[j]))
            except (ValueError, IndexError):
                ok = False
                break
        if ok and vals:
            cols[name] = vals
        elif body:
            cols[name] = [r[j] if j < len(r) else "" for r in body]
    return cols


def pinned_numbers(run: Path) -> dict:
    """The numbers of a run directory a refactor must keep."""
    out: dict = {}
    for sub in ("results", "loads"):
        d = run / sub
        if not d.is_dir():
            continue
        for f in sorted(d.glob("*.json")):
            try:
                _walk_json(json.loads(f.read_text()), f"{sub}/{f.name}", out)
            except json.JSONDecodeError:
                continue
        for f in sorted(d.glob("*.csv")):
            for k, v in _csv_columns(f).items():
                if not VOLATILE.search(k):
                    out[f"{sub}/{f.name}:{k}"] = v
    return out


# round-off diagnostics: a solver's or equilibrium residual, and the percent
# change between two near-equal answers, are round-off themselves; a change of
# the solver's summation order (issue 22: wider right-hand-side blocks) moves
# them by their own size while every answer stays within 1e-9. They are judged
# on the scale of what they are relative to: a residual (already relative to
# the load, or in N and N m against loads of newtons) within rtol absolute, a
# percent change within 200 * rtol percent (each of the two answers within rtol)
# (inertia relief's determinate support carries no load by construction: its
# reaction, ~1e-8 N against loads of kN, is a residual too)
ROUNDOFF_RESIDUAL = re.compile(r"residual|inertia_relief/support_reaction", re.IGNORECASE)
# the linear solver's own residual: since issue 22 judged on random combinations
# of the load cases (fe.static.residual_probe), an estimate of the same
# quantity; what it pins is that the solve was accurate, i.e. below the
# refinement threshold (fe.static.REFINE_ABOVE) before and after
SOLVER_RESIDUAL = re.compile(r"(^|/)max_relative_residual$")
SOLVER_RESIDUAL_LIMIT = 1e-6
ROUNDOFF_PERCENT = re.compile(r"(change.*(percent|pct))", re.IGNORECASE)


# a check's error already divided by its scale (sections_vs_statics: the FE
# resultant's difference from the statics over the trial's peak resultant): a
# change of rtol in it is a change of rtol of that peak, so judged absolutely
SCALED_ERROR = re.compile(r"_error_rel(_each_time_point)?$")


# a residual or a difference in newtons (newton metres) of the loads of a record
# (the FE equilibrium's residual of a 4 kN load, 3e-8 N; the FE ankle support
# against OpenSim's after the segment's inertia, 0.003 N) is round-off of those
# loads: judged within rtol of the largest force (moment) of its own record, not
# of itself (a summation order moves 3e-8 N by 6e-9 N, 1.5e-12 of the load)
FORCE_ROUNDOFF = re.compile(r"(residual|minus_inertia)_(N|Nm)$")


def record_scale(key: str, numbers: dict) -> float:
    """The largest magnitude among ``key``'s siblings in the same unit (``_N`` or ``_Nm``)."""
    prefix, _, name = key.rpartition("/")
    unit = "_Nm" if name.endswith("_Nm") else "_N"
    vals = [abs(v) for k, v in numbers.items() if k.rpartition("/")[0] == prefix and k.endswith(unit)
            and isinstance(v, float) and math.isfinite(v)]
    return max(vals, default=0.0)


def roundoff_tolerance(key: str, rtol: float, numbers: dict | None = None) -> float:
    """The absolute tolerance of a round-off diagnostic or scaled error ``key`` (0: none, judged relative)."""
    if numbers is not None and FORCE_ROUNDOFF.search(key):
        return max(rtol, rtol * record_scale(key, numbers))
    if ROUNDOFF_RESIDUAL.search(key) or SCALED_ERROR.search(key):
        return rtol
    if ROUNDOFF_PERCENT.search(key):
        return 200.0 * rtol
    return 0.0


def compare(a: dict, b: dict, rtol: float) -> list[str]:
    """Differences of b from a: a quantity relative to its largest magnitude
    (a round-off diagnostic, see :func:`roundoff_tolerance`, absolutely)."""
    bad = []
    for k in sorted(set(a) | set(b)):
        if k not in b:
            bad.append(f"{k}: missing from the new run")
            continue
        if k not in a:  # a new output (a file or key added since the pins) is not a change of numbers
            continue
        x, y = a[k], b[k]
        if isinstance(x, list) != isinstance(y, list):
            bad.append(f"{k}: {type(x).__name__} vs {type(y).__name__}")
            continue
        xs, ys = (x, y) if isinstance(x, list) else ([x], [y])
        if len(xs) != len(ys):
            bad.append(f"{k}: {len(xs)} vs {len(ys)} values")
            continue
        if xs and isinstance(xs[0], str):
            if xs != ys:
                bad.append(f"{k}: text differs")
            continue
        scale = max((abs(v) for v in xs if isinstance(v, float) and math.isfinite(v)), default=0.0)
        atol = roundoff_tolerance(k, rtol, a)
        if SOLVER_RESIDUAL.search(k) and all(isinstance(v, float) and 0 <= v <= SOLVER_RESIDUAL_LIMIT
                                             for v in xs + ys):
            continue
        worst = 0.0
        for u, v in zip(xs, ys):
            if isinstance(u, bool) or isinstance(v, bool):
                if u != v:
                    worst = math.inf
                continue
            if math.isnan(u) and math.isnan(v):
                continue
            d = abs(u - v)
            if d <= atol:
                continue
            worst = max(worst, d / scale if scale > 0 else d)
        if worst > rtol:
            bad.append(f"{k}: relative difference {worst:.3g}")
    return bad


def run_example(name: str, out: Path, sets: list[str]) -> float:
    cmd = [sys.executable, "-m", "bonestrain.cli", "run", f"example:{name}", "--out", str(out), "--quiet"]
    for s in sets:
        cmd += ["--set", s]
    t = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ))
    if r.returncode != 0:
        raise RuntimeError(f"{name}: exit {r.returncode}: {r.stderr.strip().splitlines()[-1:]}")
    return time.perf_counter() - t


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("mode", choices=["record", "check", "compare"])
    p.add_argument("dirs", nargs="*", help="compare: two run directories")
    p.add_argument("--pins", type=Path, help="folder of NAME.json pins")
    p.add_argument("--only", nargs="*", default=None, help="examples to run (default: all shipped)")
    p.add_argument("--skip", nargs="*", default=[], help="examples to leave out")
    p.add_argument("--set", action="append", default=[], help="override passed to every run")
    p.add_argument("--keep", type=Path, default=None, help="keep the run directories here")
    p.add_argument("--rtol", type=float, default=1e-9)
    a = p.parse_args(argv)
    if a.mode == "compare":
        bad = compare(pinned_numbers(Path(a.dirs[0])), pinned_numbers(Path(a.dirs[1])), a.rtol)
        print("\n".join(bad) or "same numbers")
        return 1 if bad else 0
    names = a.only or [n for n in examples() if n not in a.skip]
    a.pins.mkdir(parents=True, exist_ok=True)
    failed = 0
    for name in names:
        base = a.keep or Path(tempfile.mkdtemp(prefix="pin_"))
        out = base / name
        try:
            dt = run_example(name, out, a.set)
        except RuntimeError as exc:
            print(f"{name}: FAILED {exc}", flush=True)
            failed += 1
            continue
        nums = pinned_numbers(out)
        f = a.pins / f"{name}.json"
        if a.mode == "record":
            f.write_text(json.dumps({"example": name, "set": a.set, "numbers": nums}))
            print(f"{name}: {len(nums)} quantities pinned ({dt:.0f} s)", flush=True)
        else:
            pin = json.loads(f.read_text())
            bad = compare(pin["numbers"], nums, a.rtol)
            print(f"{name}: {'same numbers' if not bad else f'{len(bad)} differ'} ({dt:.0f} s)", flush=True)
            for b in bad[:40]:
                print("   ", b)
            failed += bool(bad)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
