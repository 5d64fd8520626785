"""The end-to-end path: OpenSim loads on the right tibia of gait2392 subject01
walking (walk1), carried by an FE model of the LHDL CT tibia, to mid-shaft
strain histories, sections, tables, figures and a report.

Each stage is a function of artifacts; :func:`run_demo` chains them, times them,
and writes the output directory of DESIGN.md atomically: everything goes to a
temporary sibling folder which is renamed to ``out`` only when every stage has
succeeded, so a failure leaves no partial output directory.
"""
from __future__ import annotations

import json
import platform
import shutil
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from . import __version__
from .coupling.loadmodel import LoadModel, build_load_model
from .coupling.registration import register_tibia
from .data import data_root, fetch, fetch_folder, sha256
from .errors import InputError
from .fe.assembly import stiffness_matrix
from .fe.materials import isotropic_D
from .fe.static import StaticModel, resultant
from .io.vtk import read_vtp_ascii, write_vtu
from .materials import MaterialField, homogeneous
from .mesh.surface import read_surface
from .outdir import atomic_output_dir
from .mesh.tetra import TetMesh, mesh_surface
from .msk import opensim_run as osr
from .msk.events import gait_cycle
from .msk.grf import check_grf
from .msk.signal import lowpass_preset
from .msk.bone_loads import bone_load_history
from .msk.loads import LoadHistory
from .msk.storage import read_storage
from .post.sections import SECTION_COLUMNS, section_operator
from .post.sites import section_frame, select_site_nodes, site_operator, site_strain_history, staple_site

GAIT = "opensim-gait2392"
ELEMENT_NAME = {1: "tet4", 2: "tet10"}


@dataclass(frozen=True)
class DemoConfig:
    """Every setting of the demo run (written whole to manifest.json)."""
    # tet10 at 4 mm (37k elements, 177k DOF): surface strains of tet4 converge
    # slowly (tube test: 2.8% at 4 mm against 0.3% for tet10); site strains
    # measured: tet4 2.5 mm 372-406 ue, tet10 4 mm 515 ue, tet10 3 mm 454 ue at AM
    mesh_size_m: float = 4e-3
    element_order: int = 2
    material: str = "seed000_cortical"
    t_start: float | None = None  # None: right heel strike (from the GRF)
    t_end: float | None = None  # None: next right heel strike
    lowpass_hz: float = 6.0  # coordinates, as the gait2392 setups and seed 001
    patch_nodes: int = 6  # seed 001: muscle RBEs to the 6 nearest nodes
    max_attachment_distance_m: float = 0.03
    # gait2392 has no patella: the quadriceps insert at a moving point where the
    # patella would be, fixed to tibia_r; their force reaches the tibia through
    # the patellar tendon, modelled as a rigid lever to the tuberosity region.
    lever_muscles: tuple[str, ...] = ("rect_fem_r", "vas_med_r", "vas_int_r", "vas_lat_r")
    muscles: tuple[str, ...] | None = None  # None: every muscle with a force on tibia_r
    solver: str | None = None  # None: best available (PARDISO, CHOLMOD, SuperLU)
    so_method: str = "fast"  # "fast" (msk.fast_so, same formulation) or "opensim" (AnalyzeTool)
    section_levels: tuple[float, ...] = (0.1, 0.2, 0.3, 0.37, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
    surface_file: str = "bones-lhdl-ct/tibia_no_fib_r.mat"  # registry name or a path (mm)
    body: str = "tibia_r"


class Progress:
    """Stage-stamped progress lines on stderr."""

    def __init__(self, stream=sys.stderr, quiet: bool = False):
        self.t0 = time.perf_counter()
        self.stream = stream
        self.quiet = quiet
        self.stage = ""

    def __call__(self, msg: str) -> None:
        if not self.quiet:
            print(f"[{time.perf_counter() - self.t0:7.1f} s] {self.stage}: {msg}", file=self.stream, flush=True)


# ---------------------------------------------------------------------------
# Stage 1: musculoskeletal loads
# ---------------------------------------------------------------------------
def gait_inputs() -> dict[str, Path]:
    folder = fetch_folder(GAIT)
    return {
        "folder": folder,
        "model": folder / "subject01_simbody_adjusted.osim",  # RRA mass-adjusted, as the SO/JR setups
        "ik": folder / "subject01_walk1_ik.mot",
        "grf_xml": folder / "subject01_walk1_grf.xml",
        "grf_mot": folder / "subject01_walk1_grf.mot",
        "so_setup": folder / "setup_static_optimization.xml",
        "jr_setup": folder / "setup_JointReaction.xml",
        # the setups name gait2392_SO_weak_Residual_Actuators.xml, absent upstream
        "actuators": folder / "gait2392_SO_Residual_Actuators.xml",
        "geometry": folder / "Geometry",
    }


def msk_stage(cfg: DemoConfig, work: Path, progress: Progress) -> tuple[LoadHistory, dict]:
    """OpenSim SO and JRA over the right gait cycle of walk1 -> LoadHistory of tibia_r."""
    inp = gait_inputs()
    osr.redirect_log(work / "opensim.log")
    grf = read_storage(inp["grf_mot"])
    strike, off, next_strike = gait_cycle(grf.time, grf.column("ground_force_vy"),
                                          source=f"{inp['grf_mot']}:ground_force_vy")
    t0 = strike if cfg.t_start is None else cfg.t_start
    t1 = next_strike if cfg.t_end is None else cfg.t_end
    if not t1 > t0:
        raise InputError(f"time window [{t0}, {t1}] is empty")
    check_grf(grf, coordinates_time=np.array([t0, t1]))
    progress(f"right gait cycle {strike:.3f}-{next_strike:.3f} s (toe off {off:.3f} s); window {t0:.3f}-{t1:.3f} s")
    lh = bone_load_history(inp["model"], inp["ik"], inp["grf_xml"], [inp["actuators"]], t0, t1, work,
                           jr_setup=inp["jr_setup"], so_setup=inp["so_setup"], so_method=cfg.so_method,
                           body=cfg.body, joints=(("knee_r", "child"), ("ankle_r", "parent")),
                           muscles=cfg.muscles, lowpass_hz=cfg.lowpass_hz, progress=progress)
    events = {"right_heel_strike_s": strike, "right_toe_off_s": off, "next_right_heel_strike_s": next_strike}
    return lh, {"events": events, "inputs": {k: str(v) for k, v in inp.items()}}


# ---------------------------------------------------------------------------
# Stage 2-3: FE model and registration
# ---------------------------------------------------------------------------
def model_geometry(model_path: Path, body: str, geometry_dir: Path):
    """The model's own bone surface (first attached mesh), scaled as in the model."""
    import opensim as osim
    model = osim.Model(str(model_path))
    b = model.getBodySet().get(body)
    g = osim.Mesh.safeDownCast(b.get_attached_geometry(0))
    sf = g.get_scale_factors()
    pts, tris = read_vtp_ascii(geometry_dir / g.get_mesh_file())
    return pts * np.array([sf.get(0), sf.get(1), sf.get(2)]), tris, g.get_mesh_file()


def surface_path(cfg: DemoConfig) -> Path:
    """A registry name resolves through the data registry; anything else is a path."""
    from .data import registry
    return fetch(cfg.surface_file) if cfg.surface_file in registry() else Path(cfg.surface_file)


def fe_model_stage(cfg: DemoConfig, progress: Progress) -> tuple[TetMesh, MaterialField, object]:
    path = surface_path(cfg)
    surf = read_surface(path, units="mm")
    progress(f"{path.name}: {len(surf.faces)} triangles, {surf.volume() * 1e6:.0f} cm3; meshing "
             f"(target edge {cfg.mesh_size_m * 1e3:.1f} mm)")
    mesh = mesh_surface(surf, size=cfg.mesh_size_m, order=cfg.element_order, name=str(path))
    progress(f"{mesh.meta['n_cells']} {ELEMENT_NAME[cfg.element_order]}, {mesh.meta['n_nodes']} nodes")
    return mesh, homogeneous(len(mesh.cells), cfg.material), surf


def registration_stage(cfg: DemoConfig, surf, mesh: TetMesh, progress: Progress):
    inp = gait_inputs()
    pts, tris, name = model_geometry(inp["model"], cfg.body, inp["geometry"])
    reg = register_tibia(surf, pts, tris)
    progress(f"registered onto {name}: scale {reg.scale:.3f}, RMS surface residual {reg.rms_residual_m * 1e3:.2f} mm")
    return reg, mesh.transformed(reg.rotation * 1.0, reg.translation, reg.scale)


# ---------------------------------------------------------------------------
# Stage 4: FE solve of the unit load cases
# ---------------------------------------------------------------------------
@dataclass
class UnitSolution:
    U: np.ndarray
    reactions: np.ndarray
    timings: dict = field(default_factory=dict)


def fe_solve_stage(mesh: TetMesh, mat: MaterialField, lm: LoadModel, solver, progress) -> UnitSolution:
    t = time.perf_counter()
    K = stiffness_matrix(mesh.points, mesh.cells, isotropic_D(mat.E, mat.nu))
    t_asm = time.perf_counter() - t
    progress(f"stiffness {K.shape[0]} DOF, {K.nnz} non-zeros assembled in {t_asm:.1f} s; factorizing")
    sm = StaticModel.build(K, mesh.points, lm.fixed_dofs, backend=solver)
    progress(f"{sm.factor.backend} factorization {sm.factor.factor_seconds:.1f} s; "
             f"solving {lm.unit_loads.shape[1]} unit load cases")
    sol = sm.solve(lm.unit_loads)
    timings = {"assembly_s": t_asm, "factorization_s": sm.factor.factor_seconds,
               "solve_all_rhs_s": sol.timings["solve_s"], "n_rhs": lm.unit_loads.shape[1],
               "backend": sm.factor.backend, "n_dof": int(K.shape[0])}
    progress(f"solved in {sol.timings['solve_s']:.1f} s")
    return UnitSolution(sol.U, sol.reactions, timings)


# ---------------------------------------------------------------------------
# Stage 5: post-processing
# ---------------------------------------------------------------------------
def equilibrium_check(mesh: TetMesh, lm: LoadModel, sol: UnitSolution, C: np.ndarray) -> dict:
    """Applied loads vs reactions per frame (global resultants about the held point)."""
    Ra = resultant(mesh.points, lm.unit_loads, about=lm.held_point) @ C  # (6, n)
    Rr = resultant(mesh.points, sol.reactions, about=lm.held_point) @ C
    res = Ra + Rr
    fa = np.linalg.norm(Ra[:3], axis=0)
    rel = np.linalg.norm(res[:3], axis=0) / np.maximum(fa, 1e-30)
    # moments relative to applied force x bone length scale
    return {"max_relative_force_residual": float(rel.max()),
            "max_force_residual_N": float(np.abs(res[:3]).max()),
            "max_moment_residual_Nm": float(np.abs(res[3:]).max()),
            "support_reaction": Rr}


def ankle_comparison(lh: LoadHistory, support: np.ndarray) -> dict:
    """FE support reaction at the held ankle vs OpenSim's ankle reaction on the
    tibia, frame by frame. Their difference should be the tibia's weight and
    inertia, m (g - a_G), which the held-ankle FE model does not apply."""
    j = list(lh.joint_names).index("ankle_r")
    os_f = lh.joint_force[j]
    fe_f = support[:3].T
    diff = fe_f - os_f
    c = lh.mass_center
    w, al = lh.angular_velocity, lh.angular_acceleration
    a_G = lh.origin_acceleration + np.cross(al, c) + np.cross(w, np.cross(w, c))
    inertial = lh.mass * (lh.gravity - a_G)
    bw = lh.body_weight
    return {
        "fe_ankle_force_N": fe_f, "opensim_ankle_force_N": os_f, "difference_N": diff,
        "inertia_gravity_N": inertial,
        "max_difference_BW": float(np.linalg.norm(diff, axis=1).max() / bw),
        "max_difference_N": float(np.linalg.norm(diff, axis=1).max()),
        "max_difference_minus_inertia_N": float(np.linalg.norm(diff - inertial, axis=1).max()),
        "peak_opensim_ankle_BW": float(np.linalg.norm(os_f, axis=1).max() / bw),
    }


def rates(x: np.ndarray, t: np.ndarray) -> np.ndarray:
    return np.gradient(x, t) if len(t) > 2 else np.zeros_like(x)


def run_demo(out: str | Path, cfg: DemoConfig = DemoConfig(), *, quiet: bool = False,
             make_report: bool = True) -> Path:
    """Run the whole chain and write ``out`` (see DESIGN.md output contract)."""
    out = Path(out).resolve()
    data_root()  # fail early and clearly when BONESTRAIN_DATA is unset
    progress = Progress(quiet=quiet)
    with atomic_output_dir(out) as tmp:
        manifest = _run_into(tmp, cfg, progress, make_report)
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=1, default=_json_default))
    progress.stage = "done"
    progress(f"results in {out}")
    return out


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(type(o))


def _run_into(d: Path, cfg: DemoConfig, progress: Progress, make_report: bool) -> dict:
    timings: dict[str, float] = {}
    work = d / "work"
    for sub in ("model", "loads", "results", "report", "work"):
        (d / sub).mkdir(parents=True, exist_ok=True)

    def stage(name):
        progress.stage = name
        return time.perf_counter()

    t = stage("msk")
    lh, msk_info = msk_stage(cfg, work, progress)
    lh.save(d / "loads")
    timings["msk"] = time.perf_counter() - t

    t = stage("fe_model")
    mesh_ct, mat, surf = fe_model_stage(cfg, progress)
    timings["fe_model"] = time.perf_counter() - t

    t = stage("registration")
    reg, mesh = registration_stage(cfg, surf, mesh_ct, progress)
    timings["registration"] = time.perf_counter() - t

    t = stage("loads")
    prox = reg.apply(reg.landmarks.plateau_centre)
    dist = reg.apply(reg.landmarks.plafond_centre)
    lm = build_load_model(mesh, lh, proximal_centre=prox, distal_centre=dist, patch_nodes=cfg.patch_nodes,
                          max_attachment_distance=cfg.max_attachment_distance_m,
                          lever_muscles=cfg.lever_muscles)
    C = lm.coefficients(lh)
    progress(f"{len(lm.case_names)} unit load cases; {len(lm.held_nodes)} held plafond nodes, "
             f"{len(lm.loaded_joint_nodes)} plateau nodes")
    timings["loads"] = time.perf_counter() - t

    t = stage("fe_solve")
    sol = fe_solve_stage(mesh, mat, lm, cfg.solver, progress)
    timings["fe_solve"] = time.perf_counter() - t

    t = stage("post")
    t_sup = time.perf_counter()
    eq = equilibrium_check(mesh, lm, sol, C)
    ankle = ankle_comparison(lh, eq.pop("support_reaction"))
    kp = lh.joint_point[list(lh.joint_names).index("knee_r")]
    ap = lh.joint_point[list(lh.joint_names).index("ankle_r")]
    mid = section_frame(mesh, kp, ap, 0.5)
    sites = select_site_nodes(mesh, mid)
    sites["ST"] = staple_site(mesh, kp, ap)
    op = site_operator(mesh, sites)
    unit_site = op.strains(sol.U)
    hist = site_strain_history(op, unit_site, C)
    sections = {lev: section_operator(mesh.points, lm.unit_loads, section_frame(mesh, kp, ap, lev)) @ C
                for lev in cfg.section_levels}
    timings["superposition_s"] = time.perf_counter() - t_sup
    tables = _write_tables(d, lh, hist, sections)
    peak_frame = int(np.argmax(hist["AM"]["e_max_principal"]))
    field_ = _write_mesh(d, mesh, mat, sol.U @ C[:, peak_frame], lh.time[peak_frame])
    summary = _summary(lh, hist, msk_info["events"], mesh, lm, eq, ankle, reg, sol, timings, cfg)
    (d / "results" / "summary.json").write_text(json.dumps(summary, indent=1, default=_json_default))
    np.savez_compressed(d / "results" / "ankle_reaction_comparison.npz",
                        time=lh.time, **{k: v for k, v in ankle.items() if isinstance(v, np.ndarray)})
    timings["post"] = time.perf_counter() - t

    if make_report:
        t = stage("report")
        from .report import write_report
        write_report(d, lh, hist, sections, summary, ankle, mesh, field_, sites, lm)
        timings["report"] = time.perf_counter() - t
    summary["timings_s"] = timings
    (d / "results" / "summary.json").write_text(json.dumps(summary, indent=1, default=_json_default))
    shutil.rmtree(work / "so" / "tmp", ignore_errors=True)
    return _manifest(cfg, msk_info, timings, eq, reg, lm, sol, tables)


def _write_tables(d: Path, lh: LoadHistory, hist: dict, sections: dict) -> list[str]:
    import csv
    t = lh.time
    with open(d / "results" / "sites.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time", "site", "e_max_principal_ue", "e_min_principal_ue", "gamma_max_ue",
                    "e_max_principal_ue_per_s", "e_min_principal_ue_per_s", "gamma_max_ue_per_s"])
        for site, h in hist.items():
            cols = [h["e_max_principal"] * 1e6, h["e_min_principal"] * 1e6, h["gamma_max"] * 1e6]
            cols += [rates(c, t) for c in cols]
            for k in range(len(t)):
                w.writerow([f"{t[k]:.5f}", site] + [f"{c[k]:.3f}" for c in cols])
    with open(d / "results" / "sections.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time", "section"] + list(SECTION_COLUMNS))
        for lev, S in sections.items():
            for k in range(len(t)):
                w.writerow([f"{t[k]:.5f}", f"{100 * lev:.0f}"] + [f"{v:.6g}" for v in S[:, k]])
    return ["results/sites.csv", "results/sections.csv"]


def _write_mesh(d: Path, mesh: TetMesh, mat: MaterialField, u_peak: np.ndarray, t_peak: float) -> dict:
    """mesh.vtu with E, rho, nu per element and the strain field at the AM peak frame."""
    from .fe.assembly import element_strains, element_volumes
    from .fe.recovery import nodal_average_operator, strain_measures
    eps = element_strains(mesh.points, mesh.cells, u_peak)
    A = nodal_average_operator(mesh.cells, len(mesh.points), element_volumes(mesh.points, mesh.cells))
    nodal = A @ eps
    meas = strain_measures(nodal)
    write_vtu(d / "model" / "mesh.vtu", mesh.points, mesh.cells, mesh.cell_type,
              point_data={"displacement_m": u_peak.reshape(-1, 3),
                          "e_max_principal_ue": meas["e_max_principal"] * 1e6,
                          "e_min_principal_ue": meas["e_min_principal"] * 1e6},
              cell_data={"E_Pa": mat.E, "density_kg_m3": mat.density, "nu": mat.nu})
    return {"time": t_peak, **{k: v * 1e6 for k, v in meas.items()}}


def _peak(x):
    k = int(np.argmax(np.abs(x)))
    return float(x[k]), k


def _summary(lh, hist, events, mesh, lm, eq, ankle, reg, sol, timings, cfg) -> dict:
    t = lh.time
    stance = (t >= events["right_heel_strike_s"]) & (t <= events["right_toe_off_s"])
    sites = {}
    for s, h in hist.items():
        e1, e3, g = h["e_max_principal"] * 1e6, h["e_min_principal"] * 1e6, h["gamma_max"] * 1e6
        rec = {"peak_e_max_principal_ue": float(e1.max()), "time_of_peak_e_max_principal_s": float(t[e1.argmax()]),
               "peak_e_min_principal_ue": float(e3.min()), "peak_gamma_max_ue": float(g.max()),
               "peak_e_max_principal_rate_ue_per_s": float(np.abs(rates(e1, t)).max()),
               "peak_e_min_principal_rate_ue_per_s": float(np.abs(rates(e3, t)).max()),
               "peak_gamma_max_rate_ue_per_s": float(np.abs(rates(g, t)).max())}
        if len(t) > 12:
            # seed 001: strains low-passed (2nd-order zero-lag Butterworth, 7 Hz)
            # before peaks and rates (Turner et al. 1995)
            fs = 1.0 / float(np.median(np.diff(t)))
            f1, f3, fg = (lowpass_preset(x, fs, "strain_seed001") for x in (e1, e3, g))
            rec["filtered_7Hz"] = {
                "peak_e_max_principal_ue": float(f1.max()), "peak_e_min_principal_ue": float(f3.min()),
                "peak_gamma_max_ue": float(fg.max()),
                "peak_e_max_principal_rate_ue_per_s": float(np.abs(rates(f1, t)).max()),
                "peak_e_min_principal_rate_ue_per_s": float(np.abs(rates(f3, t)).max()),
                "peak_gamma_max_rate_ue_per_s": float(np.abs(rates(fg, t)).max())}
        if stance.any():
            rec["stance_peak_e_max_principal_ue"] = float(e1[stance].max())
            rec["stance_peak_e_min_principal_ue"] = float(e3[stance].min())
            rec["stance_peak_gamma_max_ue"] = float(g[stance].max())
        sites[s] = rec
    bw = lh.body_weight
    jr = {}
    for j, name in enumerate(lh.joint_names):
        mag = np.linalg.norm(lh.joint_force[j], axis=1)
        jr[name] = {"peak_BW": float(mag.max() / bw), "time_of_peak_s": float(t[mag.argmax()]),
                    "point_m": lh.joint_point[j].tolist(),
                    "side": f"load on {lh.body} from the {'femur' if name.startswith('knee') else 'talus'}"}
    fbr = lh.free_body_residual()
    return {
        "subject": {"model": "gait2392 subject01 (RRA-adjusted)", "body_weight_N": bw,
                    "total_mass_kg": lh.meta["total_mass_kg"], "trial": "walk1"},
        "events": events, "frames": int(len(t)), "time_window_s": [float(t[0]), float(t[-1])],
        "sites": sites, "site_definition": "AM, AL, LA, PL, PM: mid-shaft (50% knee-ankle), 4 surface nodes each; "
                           "ST: 8-node staple on the AM face 5% distal (seed 001 Fig. 9)",
        "AM_stance_peak_e_max_principal_ue": sites["AM"].get("stance_peak_e_max_principal_ue"),
        "peak_joint_reactions": jr,
        "equilibrium": eq,
        "ankle_reaction_fe_vs_opensim": {k: v for k, v in ankle.items() if not isinstance(v, np.ndarray)},
        "free_body_residual_max": {"force_N": float(np.abs(fbr[:, :3]).max()),
                                   "moment_Nm": float(np.abs(fbr[:, 3:]).max()),
                                   "force_BW": float(np.linalg.norm(fbr[:, :3], axis=1).max() / bw)},
        "model": {"n_nodes": int(len(mesh.points)), "n_elements": int(len(mesh.cells)),
                  "element": ELEMENT_NAME[cfg.element_order],
                  "n_dof": sol.timings["n_dof"], "n_unit_cases": len(lm.case_names),
                  "material": cfg.material, "solver": sol.timings["backend"]},
        "boundary_conditions": lm.description,
        "attachment_distance_to_surface_mm": {k: v * 1e3 for k, v in lm.attachment_distance.items()},
        "registration": {"scale": reg.scale, "rms_surface_residual_mm": reg.rms_residual_m * 1e3,
                         "icp_rotation_from_landmark_frame_deg": reg.meta["icp_rotation_from_landmark_frame_deg"]},
        "fe_timings_s": sol.timings,
    }


def _manifest(cfg, msk_info, timings, eq, reg, lm, sol, tables) -> dict:
    import importlib.metadata as md
    versions = {}
    for pkg in ("numpy", "scipy", "opensim", "gmsh", "pypardiso", "meshio", "matplotlib"):
        try:
            versions[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            versions[pkg] = None
    inputs = {}
    for k, v in msk_info["inputs"].items():
        p = Path(v)
        if p.is_file():
            inputs[k] = {"path": str(p), "sha256": sha256(p)}
    surf = surface_path(cfg)
    inputs["surface"] = {"path": str(surf), "sha256": sha256(surf)}
    return {
        "bonestrain_version": __version__, "python": platform.python_version(),
        "platform": platform.platform(), "packages": versions,
        "config": asdict(cfg), "inputs": inputs, "events": msk_info["events"],
        "timings_s": timings, "equilibrium": eq, "registration": reg.as_dict(),
        "boundary_conditions": lm.description,
        "outputs": ["model/mesh.vtu", "loads/load_history.csv", "loads/load_history.npz",
                    "loads/attachments.json", *tables, "results/summary.json", "report/index.html"],
    }
