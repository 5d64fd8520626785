"""The ``bonestrain`` command."""
from __future__ import annotations

import argparse
import sys

from .errors import BonestrainError


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="bonestrain", description="Bone strain during movement")
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demo", help="gait2392 subject01 walking -> LHDL tibia strains")
    d.add_argument("--out", default="demo_out", help="output directory (must not exist or be empty)")
    d.add_argument("--mesh-size", type=float, default=4.0, help="target tet edge length, mm (default 4)")
    d.add_argument("--order", type=int, default=2, choices=[1, 2], help="element order: 1 tet4, 2 tet10 (default)")
    d.add_argument("--t-start", type=float, default=None, help="start time, s (default: right heel strike)")
    d.add_argument("--t-end", type=float, default=None, help="end time, s (default: next right heel strike)")
    d.add_argument("--so", default="fast", choices=["fast", "opensim"],
                   help="static optimisation: fast (default, same formulation) or OpenSim's AnalyzeTool")
    d.add_argument("--solver", default=None, choices=["pardiso", "cholmod", "superlu"])
    d.add_argument("--muscles", default=None, help="comma-separated muscles (default: all on tibia_r)")
    d.add_argument("--surface", default=None, help="bone surface file (.mat/.stl, mm) instead of the LHDL tibia")
    d.add_argument("--no-report", action="store_true")
    d.add_argument("--quiet", action="store_true")
    m = sub.add_parser("msk", help="musculoskeletal loads on one bone from a TOML study")
    m.add_argument("study", help="study file (TOML, [msk] table; see bonestrain.study)")
    m.add_argument("--out", default="msk_out")
    args = p.parse_args(argv)
    try:
        if args.command == "demo":
            from .pipeline import DemoConfig, run_demo
            extra = {"surface_file": args.surface} if args.surface else {}
            cfg = DemoConfig(mesh_size_m=args.mesh_size * 1e-3, element_order=args.order, t_start=args.t_start, t_end=args.t_end,
                             solver=args.solver, so_method=args.so, **extra,
                             muscles=tuple(m.strip() for m in args.muscles.split(",")) if args.muscles else None)
            out = run_demo(args.out, cfg, quiet=args.quiet, make_report=not args.no_report)
            print(out)
        elif args.command == "msk":
            from .study import load_msk_study, run_msk_study
            out = run_msk_study(load_msk_study(args.study), args.out,
                                progress=lambda msg: print(f"msk: {msg}", file=sys.stderr, flush=True))
            print(out)
    except BonestrainError as exc:
        print(f"bonestrain: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
