"""``bonestrain run STUDY.toml``: a study file to strains, stage by stage.

Stages (each a function of artifacts; the expensive ones cached by the hashes of
their inputs and options, see :mod:`bonestrain.cache`):

1. loads        OpenSim chain (scale, IK, SO/CMC, JRA) -> LoadHistory of the body,
                or a LoadHistory read from a previous run / a load table
2. bone         the surface file: units, closed components, size, side (mirror)
3. mesh         gmsh HXT tetrahedra with a quality gate
4. registration the FE bone into the body frame (rigid by default)
5. solve        load model (boundary-condition strategy) -> unit solutions, one factorization
6. post         strain gauges, sections (stress integration, checked against statics),
                fields of every frame, tables, figures, report

The output directory (DESIGN.md's contract) appears only when every stage has
succeeded. ``[run] stop_after`` ends the run after a stage, writing what exists.
"""
from __future__ import annotations

import dataclasses
import json
import platform
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import __version__
from .cache import StageCache, default_cache_dir, digest
from .data import data_root, sha256
from .errors import InputError, ModelError
from .msk.loads import LoadHistory
from .outdir import atomic_output_dir
from .study import Study


class Progress:
    """Stage-stamped progress lines on stderr."""

    def __init__(self, stream=sys.stderr, quiet: bool = False, sink=None):
        self.t0 = time.perf_counter()
        self.stream, self.quiet, self.sink = stream, quiet, sink
        self.stage = ""

    def __call__(self, msg: str) -> None:
        if self.sink is not None:
            self.sink(f"{self.stage}: {msg}")
        elif not self.quiet:
            print(f"[{time.perf_counter() - self.t0:7.1f} s] {self.stage}: {msg}", file=self.stream, flush=True)


@dataclass
class RunContext:
    study: Study
    out: Path  # the temporary output folder (renamed at the end)
    cache: StageCache
    progress: Progress
    timings: dict = field(default_factory=dict)
    inputs: dict = field(default_factory=dict)  # name -> {path, sha256}
    warnings: list = field(default_factory=list)
    info: dict = field(default_factory=dict)
    ct_bone: object = None  # a [bone] ct's CTBone (bonestrain.ct.pipeline), for the material mapping

    def warn(self, msg: str) -> None:
        self.warnings.append(msg)
        self.progress(f"warning: {msg}")

    def gate(self, msg: str) -> None:
        """A failed plausibility gate: an error, or with [run] force a warning
        that the summary keeps (a forced run says so)."""
        if self.study.run.force:
            self.warn(f"FORCED past a failed check: {msg}")
        else:
            raise InputError(f"{msg} (set [run] force = true to go on anyway)")

    def input_file(self, name: str, path: Path) -> str:
        h = sha256(path) if Path(path).is_file() else _folder_digest(Path(path))
        self.inputs[name] = {"path": str(path), "sha256": h}
        return h


def _folder_digest(p: Path) -> str:
    files = sorted(f for f in p.rglob("*") if f.is_file())
    return digest([(str(f.relative_to(p)), sha256(f)) for f in files])


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    if hasattr(o, "model_dump"):
        return o.model_dump()
    raise TypeError(type(o))


def write_json(path: Path, obj) -> None:
    Path(path).write_text(json.dumps(obj, indent=1, default=_json_default))


# ---------------------------------------------------------------------------
# 1. loads
# ---------------------------------------------------------------------------
def _msk_key_parts(ctx: RunContext) -> dict:
    st = ctx.study
    files = {}
    for table, key in (("subject", "model"), ("trial", "coordinates"), ("trial", "markers"),
                       ("trial", "setup_inverse_kinematics"), ("trial", "external_loads"), ("trial", "grf"),
                       ("msk", "setup_static_optimization"), ("msk", "setup_joint_reaction"), ("msk", "setup_cmc")):
        if getattr(getattr(st, table), key) not in (None, "generate"):  # setup_cmc = "generate": no file
            files[key] = ctx.input_file(key, st.path(table, key))
    if st.trial.external_loads is not None:
        from .msk.grf import external_loads_grf_file
        g = external_loads_grf_file(st.path("trial", "external_loads"))
        files["external_loads_grf"] = ctx.input_file("external_loads_grf", g)
    if isinstance(st.msk.actuators, list):
        files["actuators"] = [ctx.input_file(f"actuators_{i}", p) for i, p in enumerate(st.paths("msk", "actuators"))]
    if st.scale is not None:
        for k in ("setup", "generic_model", "marker_set", "static_markers"):
            files[f"scale_{k}"] = ctx.input_file(f"scale_{k}", st.path("scale", k))
    # a key added with a None default stays out of the dump: older cached stages keep their keys
    new_none = {k for k in ("grf_lowpass_hz",) if getattr(st.trial, k) is None}
    return {"files": files, "trial": st.trial.model_dump(exclude={"coordinates", "markers"} | new_none),
            "msk": st.msk.model_dump(), "scale_mass": st.scale.mass_kg if st.scale else None,
            "body": st.body, "opensim": _version("opensim"), "force": st.run.force}


def _version(pkg: str) -> str | None:
    import importlib.metadata as md
    try:
        return md.version(pkg)
    except md.PackageNotFoundError:
        return None


def loads_stage(ctx: RunContext) -> LoadHistory:
    st = ctx.study
    if st.loads is not None:
        return _loads_from_file(ctx)
    key = digest(_msk_key_parts(ctx))
    hit = ctx.cache.get("loads", key)
    if hit is not None and _parent_joint_points_stale(LoadHistory.load(hit / "loads" / "load_history.npz")):
        hit = None  # cached before parent-side joints moved to their centres (femur_r's knee_r)
    if hit is not None and st.emg is not None and not any((hit / "work" / f).is_file() for f in ACTIVATION_FILES):
        # [emg] needs every muscle's activations: an entry cached before they were kept is
        # replaced (the cache keeps an existing entry rather than a new one of the same key)
        shutil.rmtree(hit, ignore_errors=True)
        hit = None
    if hit is not None:
        lh = LoadHistory.load(hit / "loads" / "load_history.npz")
        ctx.info["msk"] = json.loads((hit / "msk_info.json").read_text())
        for sub in ("scale", "ik"):  # the user's own artifacts of this run
            if (hit / sub).is_dir():
                shutil.copytree(hit / sub, ctx.out / sub)
        for f in ACTIVATION_FILES:  # back where the chain writes them ([emg] reads them there)
            if (hit / "work" / f).is_file():
                (ctx.out / "work" / f).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(hit / "work" / f, ctx.out / "work" / f)
        ctx.progress(f"loads from the cache ({len(lh.time)} frames of {lh.body})")
        return lh
    lh, info = run_msk_chain(ctx)
    ctx.info["msk"] = info

    def write(folder):
        lh.save(folder / "loads")
        write_json(folder / "msk_info.json", info)
        for sub in ("scale", "ik"):
            if (ctx.out / sub).is_dir():
                shutil.copytree(ctx.out / sub, folder / sub)
        for f in ACTIVATION_FILES:  # every muscle's activations, not only the bone's (for [emg])
            if (ctx.out / "work" / f).is_file():
                (folder / "work" / f).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(ctx.out / "work" / f, folder / "work" / f)
    ctx.cache.put("loads", key, write)
    return lh


# the activations of SO (fast or OpenSim) and CMC's states, under a run's work/: cached with the loads
ACTIVATION_FILES = ("so/so_StaticOptimization_activation.sto", "cmc/cmc_states.sto")


def _parent_joint_points_stale(lh: LoadHistory) -> bool:
    """A cached history from before parent-side joints were moved to their
    centres (msk.loads.moving_point_wrench): no ``joint_centres`` in its meta and
    two joints at one point (the only case the move changes: gait2392's femur_r)."""
    if "joint_centres" in lh.meta or len(lh.joint_point) < 2:
        return False
    return float(np.linalg.norm(lh.joint_point[0] - lh.joint_point[1])) < MIN_JOINT_SPAN_M


def _loads_from_file(ctx: RunContext) -> LoadHistory:
    st = ctx.study
    if st.loads.table is not None:
        from .msk.load_table import read_load_table
        p = st.path("loads", "table")
        ctx.input_file("load_table", p)
        lh = read_load_table(p)
    else:
        p = st.path("loads", "from_run")
        cand = [p / "loads" / "load_history.npz", p / "load_history.npz", p]
        p = next((c for c in cand if c.is_file()), None)
        if p is None:
            raise InputError(f"{st.source}: [loads] from_run = '{st.loads.from_run}': no loads/load_history.npz there "
                             "(give a bonestrain run directory or its loads/ folder)")
        ctx.input_file("load_history", p)
        lh = LoadHistory.load(p)
    if lh.body != st.body:
        raise InputError(f"{st.source}: [loads] the load history is of body '{lh.body}' but [bone] body is "
                         f"'{st.body}': use the loads of this body")
    t = lh.time
    ctx.info["msk"] = {"window_s": [float(t[0]), float(t[-1])], "events": {}, "source": str(p)}
    ctx.progress(f"{len(t)} frames of {lh.body} from {p}")
    return lh


def _grf_storage_and_plates(ctx: RunContext):
    """The GRF storage of the trial, its plates and each plate's side."""
    from .msk.grf import external_loads_grf_file, force_plates, plate_sides
    st = ctx.study
    if st.trial.grf is not None:
        path = st.path("trial", "grf")
        from .msk.grf import foot_side
        sides = {prefix: foot_side(body, source=f"{st.source}: [trial] grf_bodies")
                 for prefix, body in st.trial.grf_bodies.items()}
    else:
        xml = st.path("trial", "external_loads")
        path = external_loads_grf_file(xml)
        sides = plate_sides(xml)
    from .msk.checks import read_checked_storage
    g = read_checked_storage(path)
    plates = force_plates(g, source=str(path))
    if st.trial.grf is not None:
        known = {p.prefix for p in plates}
        for prefix in st.trial.grf_bodies:
            if prefix not in known:
                raise InputError(f"{st.source}: [trial] grf_bodies names '{prefix}' but {path.name} has the plates "
                                 f"{', '.join(sorted(known)) or 'none'}")
        plates = [p for p in plates if p.prefix in st.trial.grf_bodies]
    return path, g, plates, sides


def resolve_window(ctx: RunContext, g, plates, sides, grf_path) -> tuple[float, float, dict]:
    st = ctx.study
    tr = st.trial
    if isinstance(tr.time, tuple):
        return float(tr.time[0]), float(tr.time[1]), {}
    from .msk.events import find_window
    side = tr.side or (st.bone.body_side if st.bone is not None else st.body.rsplit("_", 1)[-1])
    if tr.time == "first_contact":
        use = plates
    else:
        use = [p for p in plates if sides.get(p.prefix) == side]
        if not use:
            raise InputError(f"{grf_path}: no force plate is assigned to side '{side}' "
                             f"(plates: {', '.join(f'{p.prefix}->{sides.get(p.prefix)}' for p in plates)}); "
                             "set [trial] time = [start, end] or side")
    t0, t1, events = find_window(g, use, tr.time, side=side, occurrence=tr.occurrence, source=str(grf_path))
    ctx.progress(f"{tr.time} of side '{side}' ({tr.time}): {t0:.3f}-{t1:.3f} s")
    return float(t0), float(t1), {**events, "kind": tr.time, "side": side}


def run_msk_chain(ctx: RunContext) -> tuple[LoadHistory, dict]:
    """Scale, IK, SO/CMC and JRA of the study's subject and trial."""
    from .msk import opensim_run as osr
    from .msk.bone_loads import bone_load_history
    st, say = ctx.study, ctx.progress
    work = ctx.out / "work"
    work.mkdir(exist_ok=True)
    info: dict = {}
    model = st.path("subject", "model") if st.subject.model is not None else None
    if st.scale is not None:
        from .msk.kinematics import run_scale
        say("scaling the generic model to the static trial")
        sc = st.scale
        model = run_scale(st.path("scale", "setup"), st.path("scale", "generic_model"),
                          st.path("scale", "marker_set"), st.path("scale", "static_markers"), ctx.out / "scale",
                          mass_kg=sc.mass_kg)
    osim_model = osr.load_model(model)  # once, for every check of the trial against it
    grf_path, g, plates, sides = _grf_storage_and_plates(ctx)
    bw = float(osim_model.getTotalMass(osim_model.getWorkingState()) * 9.80665)
    from .msk import checks
    if st.trial.external_loads is not None:
        checks.check_external_loads(st.path("trial", "external_loads"), g, checks.model_body_names(osim_model))
    checks.check_plate_forces(g, plates, gate=ctx.gate)
    check_trial_inputs(ctx, g, plates, grf_path, bw)
    t0, t1, events = resolve_window(ctx, g, plates, sides, grf_path)
    from .msk.grf import check_grf
    check_grf(g, body_weight_n=bw, coordinates_time=np.array([t0, t1]))
    external_loads = st.path("trial", "external_loads") if st.trial.external_loads is not None else None
    if st.trial.grf is not None:
        from .msk.setup_files import write_external_loads
        external_loads = write_external_loads(work / "external_loads.xml", grf_path, dict(st.trial.grf_bodies))
    if st.trial.grf_lowpass_hz:
        g, external_loads = _lowpass_external_loads(ctx, g, plates, grf_path, external_loads, work, info)
    actuators = st.paths("msk", "actuators") if isinstance(st.msk.actuators, list) else None
    if actuators is None:
        from .msk.setup_files import write_reserve_actuators
        actuators = (write_reserve_actuators(work / "reserve_actuators.xml", model),)
    coordinates = st.path("trial", "coordinates") if st.trial.coordinates is not None else None
    if st.trial.markers is not None:
        from .msk.kinematics import ik_marker_weights, marker_residuals, run_inverse_kinematics
        from .msk.trc import read_trc
        markers, ik_setup = st.path("trial", "markers"), st.path("trial", "setup_inverse_kinematics")
        mk = read_trc(markers, fill_gaps=st.trial.marker_gap_fill)
        # IK a little beyond the window: the coordinate filter and splines need the margin
        a, b = max(mk.time[0], t0 - 0.1), min(mk.time[-1], t1 + 0.1)
        coordinates = run_inverse_kinematics(ik_setup, model, markers, a, b, ctx.out / "ik",
                                             fill_gaps=st.trial.marker_gap_fill, progress=say)
        r = marker_residuals(model, markers, coordinates, ik_marker_weights(ik_setup))
        info["ik_marker_rms_mm"] = {"mean": float(r.rms.mean() * 1e3), "max": float(r.rms.max() * 1e3),
                                    "weighted_mean": float(r.weighted_rms.mean() * 1e3),
                                    "worst_marker_mm": float(r.max.max() * 1e3)}
    if coordinates is not None and st.trial.markers is None:
        check_coordinates(ctx, coordinates, osim_model, Path(model).name, t0, t1)
    fp = (checks.foot_paths(osim_model, checks.read_checked_storage(coordinates), sides, t0, t1)
          if coordinates is not None else None)
    checks.check_cop(g, plates, sides=sides, foot_paths=fp, body_weight_n=bw, t0=t0, t1=t1, gate=ctx.gate)
    joints = st.msk.joints
    if joints is None:
        prox, dist = osr.default_joints(model, st.body)
        joints = [prox, dist]
        say(f"joints of {st.body} from the model: {prox[0]} (proximal), {dist[0]} (distal)")
    joints = tuple((str(j), str(s)) for j, s in joints)
    osr.check_names(osim_model, bodies=[st.body], joints=[j for j, _ in joints],
                    muscles=st.msk.muscles or (), source=f"{st.source}: model {Path(model).name}")
    if st.msk.load_carriage_bw > 0:
        from .msk.load_carriage import add_carried_load
        model = add_carried_load(model, work / "model_with_load.osim", st.msk.load_carriage_bw, mode="mass")
    cmc_setup = st.path("msk", "setup_cmc") if st.msk.setup_cmc not in (None, "generate") else None
    if st.msk.so == "cmc" and st.msk.setup_cmc == "generate":
        cmc_setup, actuators = _generated_cmc_setup(ctx, model, coordinates, external_loads, g, plates, t0, t1, info)
    lh = bone_load_history(model, coordinates, external_loads, actuators, t0, t1, work,
                           jr_setup=st.path("msk", "setup_joint_reaction"),
                           so_setup=st.path("msk", "setup_static_optimization") if st.msk.setup_static_optimization else None,
                           cmc_setup=cmc_setup,
                           so_method=st.msk.so, activation_exponent=st.msk.activation_exponent,
                           body=st.body, joints=joints, muscles=tuple(st.msk.muscles) if st.msk.muscles else None,
                           lowpass_hz=st.trial.lowpass_hz, progress=say)
    # GRF of the window for the summary (vertical = y in OpenSim's ground frame)
    keep = (g.time >= t0 - 1e-9) & (g.time <= t1 + 1e-9)
    fy = sum(g.column(p.force[1]) for p in plates)
    if keep.any():
        info["peak_vertical_grf_BW"] = float(fy[keep].max() / lh.body_weight)
        info["peak_vertical_grf_time_s"] = float(g.time[keep][np.argmax(fy[keep])])
    info.update({"window_s": [t0, t1], "events": events, "joints": [list(j) for j in joints],
                 "model": str(model), "grf": str(grf_path)})
    shutil.rmtree(work / "so" / "tmp", ignore_errors=True)
    return lh, info


def _lowpass_external_loads(ctx: RunContext, g, plates, grf_path, external_loads, work: Path, info: dict):
    """[trial] grf_lowpass_hz: the plates' forces and free moments low-passed
    (msk.grf.lowpass_grf) into work/grf_lowpass.mot, and the external loads
    pointing at it. Returns (the filtered storage, the external loads XML)."""
    from .msk.grf import lowpass_grf
    from .msk.setup_files import external_loads_with_datafile, write_external_loads
    from .msk.storage import write_storage
    st = ctx.study
    fc = st.trial.grf_lowpass_hz
    gf = lowpass_grf(g, plates, fc)
    mot = write_storage(work / "grf_lowpass.mot", gf.time, gf.data, gf.labels, name="grf_lowpass",
                        in_degrees=g.in_degrees)
    if st.trial.grf is not None:
        xml = write_external_loads(work / "external_loads.xml", mot, dict(st.trial.grf_bodies))
    else:
        xml = external_loads_with_datafile(external_loads, mot, work / "external_loads_lowpass.xml")
    fy0 = sum(g.column(p.force[1]) for p in plates)
    fy1 = sum(gf.column(p.force[1]) for p in plates)
    info["grf_lowpass"] = {"cutoff_hz": fc, "order": 4, "source": str(grf_path),
                           "peak_vertical_N_measured": float(np.abs(fy0).max()),
                           "peak_vertical_N_filtered": float(np.abs(fy1).max()),
                           "citation": "Kristianslund, Krosshaug & van den Bogert 2012, J Biomech 45:666"}
    ctx.progress(f"GRF low-passed at {fc:g} Hz: peak vertical {np.abs(fy0).max():.0f} -> {np.abs(fy1).max():.0f} N")
    return gf, xml


def _generated_cmc_setup(ctx: RunContext, model, coordinates, external_loads, g, plates, t0, t1, info):
    """[msk] setup_cmc = "generate": the CMC setup and its actuators from the model
    and the trial (msk.cmc_setup): residuals sized by the window's peak external
    force and bounded by the trial's own inverse-dynamics pelvis residuals."""
    from .msk import cmc_setup as cs
    from .msk import opensim_run as osr
    from .msk.grf import peak_external_force
    work = ctx.out / "work"
    peak = peak_external_force(g, plates, t0, t1)
    ident = osr.run_inverse_dynamics(model, coordinates, external_loads, t0, t1, work / "cmc_id",
                                     lowpass_hz=ctx.study.trial.lowpass_hz)
    roles = cs.coordinate_roles(osr.load_model(model))
    setup, actuators, desc = cs.write_cmc_setup(work / "cmc_setup", model, peak,
                                                id_peaks=cs.root_id_peaks(ident, roles))
    info["cmc_setup"] = desc
    ctx.progress(f"CMC setup generated: {len(desc['tracked_coordinates'])} tasks, {len(desc['actuators'])} actuators")
    return setup, (actuators,)


# Plausibility limits of a trial's inputs (each a one-line error unless [run] force):
# the summed vertical GRF of a standing, walking, running or landing subject peaks
# at 1-5 BW in walking and running and up to ~12 BW in landings (Dufek & Bates 1991,
# Sports Med 12:326); below 0.5 BW over a whole trial the forces are in other units
# (kN) or the plates are not the feet's. check_grf bounds single columns at 15 BW.
MIN_PEAK_VERTICAL_GRF_BW = 0.5
# The bone's free body from the musculoskeletal loads closes to OpenSim's own
# residual (walk1: 5e-7 BW, DJ1: 1e-4 BW); more than 5 % of body weight means
# forces on the bone that the load history lacks (a joint, a constraint, a muscle
# path point not extracted) - the FE support would absorb them silently.
MAX_FREE_BODY_RESIDUAL_BW = 0.05
# Static optimisation's equality constraint (muscle + reserve moments = the
# inverse-dynamics moments) holds to ~1e-8 N m when SO succeeds (walk1, DJ1);
# 1 N m is the reserve floor of msk.diagnostics (< 2 % of the lower-limb peak
# moments): a larger violation means the muscle forces do not explain the motion.
MAX_SO_CONSTRAINT_VIOLATION = 1.0
# The two joints of a long bone lie a bone length apart (human tibia ~0.35-0.45 m,
# femur ~0.4-0.5 m; a mouse tibia 16-18 mm); closer than 5 mm they are one point:
# both reactions at one frame origin, e.g. a parent-side joint left at its parent
# frame origin when that is the other joint's centre.
MIN_JOINT_SPAN_M = 0.005


def check_trial_inputs(ctx: RunContext, g, plates, grf_path, body_weight_n: float) -> None:
    fy = sum(np.abs(g.column(p.force[1])) for p in plates)
    peak = float(np.max(fy)) / body_weight_n if len(fy) else 0.0
    if peak < MIN_PEAK_VERTICAL_GRF_BW:
        ctx.gate(f"{grf_path}: the vertical GRF of the plates ({', '.join(p.prefix for p in plates)}) peaks at "
                 f"{peak:.3g} body weights over the trial (body weight {body_weight_n:.0f} N from the model): "
                 "forces in kN, or the wrong plates/columns? Expected N")


def check_coordinates(ctx: RunContext, coordinates, model, model_name: str, t0: float, t1: float) -> None:
    """The coordinates file (read by our reader: finite values, increasing time,
    declared rows) covers the window (OpenSim's splines extrapolate silently),
    names the model's free coordinates and stays within (a margin of) their ranges."""
    from .msk.checks import read_checked_storage
    c = read_checked_storage(coordinates)
    tol = 0.5 * float(np.median(np.diff(c.time))) if len(c.time) > 1 else 0.0
    if t0 < c.time[0] - tol or t1 > c.time[-1] + tol:
        raise InputError(f"{coordinates}: the coordinates cover {c.time[0]:.3f}-{c.time[-1]:.3f} s but the time "
                         f"window ([trial] time = {ctx.study.trial.time!r}) is {t0:.3f}-{t1:.3f} s: OpenSim would "
                         "extrapolate the motion; choose a window inside both the coordinates and the GRF")
    _coordinates_vs_model(ctx, c, coordinates, model, model_name)


# A coordinate beyond its range in the model by more than this is not a pose of
# that model: an IK file of another model, or degrees read as radians (gait2392's
# RRA_Kinematics_q.sto says inDegrees=no and holds degrees; MACHINE_NOTES.md).
COORDINATE_RANGE_MARGIN_RAD = np.radians(30.0)
COORDINATE_RANGE_MARGIN_M = 0.5


def _coordinates_vs_model(ctx: RunContext, c, coordinates, model, model_name: str) -> None:
    cs = model.getCoordinateSet()
    labels = {lab.split("/")[-2] if lab.endswith("/value") else lab: k for k, lab in enumerate(c.labels)}
    free, missing, outside = [], [], []
    deg = c.in_degrees
    for i in range(cs.getSize()):
        q = cs.get(i)
        if q.getDefaultLocked() or q.getMotionType() == 3:  # locked or coupled: set by the model
            continue
        free.append(q.getName())
        if q.getName() not in labels:
            missing.append(q.getName())
            continue
        v = c.data[:, labels[q.getName()]]
        rot = q.getMotionType() == 1
        v = np.radians(v) if rot and deg else v
        margin = COORDINATE_RANGE_MARGIN_RAD if rot else COORDINATE_RANGE_MARGIN_M
        lo, hi = q.getRangeMin() - margin, q.getRangeMax() + margin
        if v.min() < lo or v.max() > hi:
            unit, f = ("deg", np.degrees(1.0)) if rot else ("m", 1.0)
            outside.append(f"{q.getName()} {v.min() * f:.3g}..{v.max() * f:.3g} {unit} (range "
                           f"{q.getRangeMin() * f:.3g}..{q.getRangeMax() * f:.3g})")
    if free and len(missing) > 0.2 * len(free):
        raise InputError(f"{coordinates}: {len(missing)} of the {len(free)} free coordinates of "
                         f"{model_name} are not in the file ({', '.join(missing[:5])}"
                         f"{', ...' if len(missing) > 5 else ''}): IK results of another model?")
    if outside:
        ctx.gate(f"{coordinates}: {len(outside)} coordinate(s) far outside their ranges in "
                 f"{model_name}: {'; '.join(outside[:3])}{'; ...' if len(outside) > 3 else ''} "
                 f"(file says inDegrees={'yes' if deg else 'no'}): IK of another model, or degrees as radians?")


def loads_summary(lh: LoadHistory, info: dict, warnings: list) -> dict:
    from .msk.loads import segment_mass_check
    res = lh.free_body_residual()
    bw = lh.body_weight
    out = {"body": lh.body, "frames": int(len(lh.time)),
           "peak_joint_reactions_BW": {j: float(np.linalg.norm(lh.joint_force[k], axis=1).max() / bw)
                                       for k, j in enumerate(lh.joint_names)},
           "free_body_residual_max_BW": float(np.linalg.norm(res[:, :3], axis=1).max() / bw),
           "body_weight_N": bw, **{k: v for k, v in info.items() if k not in ("model", "grf")}}
    w = segment_mass_check(lh.body, lh.mass, bw / 9.80665)
    if w and w not in warnings:
        warnings.append(w)
    if "cmc_tracking" in lh.meta:
        out["cmc_tracking"] = lh.meta["cmc_tracking"]
        out["cmc_window_s"] = lh.meta.get("cmc_window_s")  # CMC records after its first windows
    diag = lh.meta.get("msk_diagnostics")
    if diag:
        out["msk_diagnostics"] = diag
        for d in diag.get("warnings", []):
            if d not in warnings:
                warnings.append(d)
    out["warnings"] = list(warnings)
    return out


# ---------------------------------------------------------------------------
# 2-3. bone surface and mesh
# ---------------------------------------------------------------------------
def bone_stage(ctx: RunContext):
    """The bone's closed surface in metres: one component, plausible size, the
    body's side (mirrored on request)."""
    from .coupling.anatomy import check_side, choose_component
    from .mesh.surface import (check_bone_size, check_triangles, check_watertight, mirror_surface, read_surface,
                               surface_components)
    st = ctx.study
    b = st.bone
    if b.ct is not None:
        return ct_bone_stage(ctx).surface
    path = st.path("bone", "surface")
    ctx.input_file("surface", path)
    whole = read_surface(path, units=b.units)
    check_watertight(whole, name=str(path))
    check_triangles(whole, name=str(path))
    if b.mirror:
        whole = mirror_surface(whole, axis=0)
        ctx.progress(f"{path.name}: mirrored (x -> -x) for {b.body}")
    comps = surface_components(whole)
    choose = None if b.component == "auto" else b.component
    surf, comp_info = choose_component(comps, bone=b.kind, choose=choose, name=str(path))
    if len(comps) > 1:
        ctx.progress(f"{path.name}: {len(comps)} closed components; {comp_info.get('reason', comp_info)}")
        v = comp_info["volumes_cm3"]
        if comp_info["chosen"] != 0 and v[comp_info["chosen"]] < 0.3 * v[0]:
            ctx.warn(f"{path.name}: [bone] component = {comp_info['chosen']} ({v[comp_info['chosen']]:g} cm3) is "
                     f"less than a third of component 0 ({v[0]:g} cm3): a fibula or patella rather than the "
                     f"{b.kind}? component = 'auto' picks the {b.kind}")
    check_bone_size(surf, bone=b.kind, units=b.units, species=b.species, name=str(path))
    # the whole file: a fibula beside the tibia helps to tell left from right
    found = check_side(whole, b.kind, b.body_side, name=str(path), component=comp_info["chosen"])
    comp_info["geometric_side"] = found
    ctx.info["bone"] = {"surface": str(path), "units": b.units, "components": comp_info, "mirrored": b.mirror,
                        "n_triangles": int(len(surf.faces)), "volume_cm3": surf.volume() * 1e6}
    return surf


def ct_bone_stage(ctx: RunContext):
    """``[bone] ct``: the bone segmented from the CT (bonestrain.ct.pipeline),
    cached by the CT's content and the [ct] options; its surface then goes
    through the same size and side checks as a surface file's."""
    from .coupling.anatomy import check_side
    from .ct.pipeline import CTOptions, cached_ct_bone
    from .mesh.surface import check_bone_size
    st = ctx.study
    b = st.bone
    path = st.path("bone", "ct")
    h = ctx.input_file("ct", path)
    opts = CTOptions.from_table(st.ct)
    if opts.mask is not None:
        opts = CTOptions(**{**opts.__dict__, "mask": str(st.path("ct", "mask"))})
        ctx.input_file("mask", Path(opts.mask))
    ctb = cached_ct_bone(ctx.cache, path, h, bone=b.kind, side=b.body_side, options=opts, progress=ctx.progress)
    for w in ctb.info.get("warnings", []):
        ctx.warn(w)
    surf = ctb.surface
    check_bone_size(surf, bone=b.kind, units="m", species=b.species, name=str(path))
    found = check_side(surf, b.kind, b.body_side, name=str(path), component=0)
    ctx.info["bone"] = {**ctb.info, "ct_path": str(path), "geometric_side": found}
    ctx.ct_bone = ctb
    return ctb


def material_stage(ctx: RunContext, mesh, law: str | None = None, key: str = "[material] law"):
    """Per-element materials: CT-mapped (``law``, default [material] law, on
    the mesh in the CT frame) or a homogeneous preset. ``law`` may also name
    a homogeneous preset (a [material] compare entry)."""
    from .materials import HOMOGENEOUS_PRESETS, homogeneous
    st = ctx.study
    law = st.material.law if law is None else law
    if law is not None and law not in HOMOGENEOUS_PRESETS:
        from .ct.pipeline import ct_materials
        ctb = ctx.ct_bone
        if ctb is None and st.material.density_from is None:
            raise InputError(f"{st.source}: {key} = '{law}' maps densities from a CT: it needs [bone] ct or "
                             f"[material] density_from (a surface bone takes the presets "
                             f"{', '.join(HOMOGENEOUS_PRESETS)})")
        try:
            if ctb is not None:
                mat, rep = ct_materials(mesh, ctb, law=law, n_groups=st.material.n_groups,
                                        floor_mpa=st.material.floor_mpa)
            elif st.material.density_from == "virtual":  # study.VIRTUAL_DENSITY: no CT, a documented substitute
                from .materials.virtual_density import cached_virtual_materials
                m = st.material
                mat, rep = cached_virtual_materials(ctx.cache, mesh, law=law, cortex_mm=m.virtual_cortex_mm,
                                                    spacing_mm=m.virtual_spacing_mm, n_groups=m.n_groups,
                                                    floor_mpa=m.floor_mpa, source=st.bone.source_name,
                                                    progress=ctx.progress)
                if rep["virtual_density"]["note"] not in ctx.warnings:
                    ctx.warn(rep["virtual_density"]["note"])
            else:
                mat, rep = transferred_material_stage(ctx, mesh, law)
        except ValueError as exc:
            raise InputError(f"{st.source}: {key}: {exc}") from None
        ctx.info.setdefault("materials", {})[law] = rep
        ctx.progress(f"{mat.law}: E {np.quantile(mat.E, 0.05) / 1e9:.2f}-{np.quantile(mat.E, 0.95) / 1e9:.2f} GPa "
                     f"(5-95 %), {len(np.unique(mat.E))} distinct moduli")
        return mat
    try:
        return homogeneous(len(mesh.cells), law or st.material.preset)
    except ValueError as exc:
        raise InputError(f"{st.source}: [material] preset: {exc}") from None


def _material_figure(ctx: RunContext, mat) -> str | None:
    """report/materials_histograms.png (HU in the mask, element density and
    modulus) of a CT bone; for densities from another CT, density and modulus."""
    from .ct.pipeline import figure_material_histograms
    (ctx.out / "report").mkdir(exist_ok=True)
    ctb = ctx.ct_bone
    if ctb is None:
        return None
    return figure_material_histograms(ctx.out / "report", ctb, mat)[0]


def transferred_material_stage(ctx: RunContext, mesh, law: str):
    """[material] density_from: another bone's CT densities morphed onto this
    bone (bonestrain.ct.pipeline.transferred_materials), cached by the mesh,
    the source CT and the material options."""
    from .ct import morph as ct_morph
    from .ct.pipeline import CTOptions, cached_ct_bone, report_brief, transferred_materials
    from .materials import MaterialField
    from .materials import mapping as ct_mapping
    st = ctx.study
    b = st.bone
    path = st.path("material", "density_from")
    h = ctx.input_file("density_from", path)
    opts = CTOptions.from_table(st.ct)
    m = st.material
    key = digest({"points": mesh.points, "cells": mesh.cells, "ct": h, "ct_options": opts.__dict__, "law": law,
                  "n_groups": m.n_groups, "floor": m.floor_mpa, "transfer": m.transfer, "bone": b.kind,
                  "side": b.body_side, "version": _version("bonestrain"),
                  "code": [sha256(Path(mod.__file__)) for mod in (ct_morph, ct_mapping)]})
    hit = ctx.cache.get("transferred_materials", key)
    if hit is not None:
        z = np.load(hit / "material.npz", allow_pickle=False)
        doc = json.loads((hit / "material.json").read_text())
        ctx.progress(f"materials from {path.name} via {m.transfer}: from the cache")
        return MaterialField(z["E"], z["nu"], z["density"], doc["law"], doc["citation"],
                             region=z["region"] if "region" in z.files else None,
                             group=z["group"] if "group" in z.files else None), doc["report"]
    src = cached_ct_bone(ctx.cache, path, h, bone=b.kind, side=b.body_side, options=opts, progress=ctx.progress)
    mat, rep = transferred_materials(mesh, src, law=law, n_groups=m.n_groups, floor_mpa=m.floor_mpa,
                                     transfer=m.transfer, bone=b.kind, side=b.body_side, progress=ctx.progress)
    t = rep["transfer"]
    if t["e_after_morph_mm"] > 0.5 * t["e_after_similarity_mm"]:
        ctx.warn(f"the morph onto {path.name}'s {b.kind} leaves e = {t['e_after_morph_mm']:.2f} mm (after the "
                 f"similarity {t['e_after_similarity_mm']:.2f} mm): the two bones' shapes differ more than a "
                 "smooth morph can take; densities near the ends may come from the wrong place")
    rep_plain = report_brief(rep)

    def save(f: Path) -> None:
        arrays = {"E": mat.E, "nu": mat.nu, "density": mat.density}
        for k in ("region", "group"):
            if getattr(mat, k, None) is not None:
                arrays[k] = np.asarray(getattr(mat, k))
        np.savez(f / "material.npz", **arrays)
        write_json(f / "material.json", {"law": mat.law, "citation": mat.citation, "report": rep_plain})
    ctx.cache.put("transferred_materials", key, save)
    return mat, rep


def save_mesh(mesh, folder: Path) -> None:
    np.savez(folder / "mesh.npz", points=mesh.points, cells=mesh.cells, surface_faces=mesh.surface_faces)
    write_json(folder / "mesh_meta.json", mesh.meta)


def load_mesh(folder: Path):
    from .mesh.tetra import TetMesh
    z = np.load(folder / "mesh.npz")
    return TetMesh(z["points"], z["cells"], z["surface_faces"], json.loads((folder / "mesh_meta.json").read_text()))


def mesh_stage(ctx: RunContext, surf):
    from .mesh.tetra import check_mesh_size, mesh_surface
    st = ctx.study
    m = st.mesh
    size = m.size_mm * 1e-3
    key = digest({"surface": [surf.points, surf.faces], "mesh": m.model_dump(), "gmsh": _version("gmsh")})
    hit = ctx.cache.get("mesh", key)
    if hit is not None:
        mesh = load_mesh(hit)
        ctx.progress(f"mesh from the cache: {len(mesh.cells)} elements, {len(mesh.points)} nodes")
        return mesh, key
    est = check_mesh_size(surf, size, order=m.order, name=st.bone.source_name)
    ctx.progress(f"{len(surf.faces)} triangles, {surf.volume() * 1e6:.0f} cm3; meshing at {m.size_mm:g} mm "
                 f"(about {est.get('estimated_elements', '?')} elements)")
    mesh = mesh_surface(surf, size=size, order=m.order, feature_angle_deg=m.feature_angle_deg,
                        quality_gate=m.quality_gate, max_failed_fraction=m.max_failed_fraction,
                        name=st.bone.source_name, progress=ctx.progress)
    ctx.progress(f"{len(mesh.cells)} {'tet10' if m.order == 2 else 'tet4'}, {len(mesh.points)} nodes")
    ctx.cache.put("mesh", key, lambda f: save_mesh(mesh, f))
    return mesh, key


# ---------------------------------------------------------------------------
# 4. registration
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class BodyRegistration:
    """The transform x_body = s R x + t of the FE bone and what it was checked with."""
    rotation: np.ndarray
    translation: np.ndarray
    scale: float
    rms_residual_m: float | None
    landmarks_body: dict
    warnings: tuple
    info: dict

    def as_dict(self) -> dict:
        return {"x_body = s R x + t": True, "rotation": self.rotation, "translation_m": self.translation,
                "scale": self.scale, "rms_surface_residual_m": self.rms_residual_m,
                "landmarks_body_m": self.landmarks_body, "warnings": list(self.warnings), **self.info}

    @classmethod
    def from_dict(cls, d: dict) -> "BodyRegistration":
        return cls(np.asarray(d["rotation"]), np.asarray(d["translation_m"]), float(d["scale"]),
                   d["rms_surface_residual_m"], {k: np.asarray(v) for k, v in d["landmarks_body_m"].items()},
                   tuple(d["warnings"]), {k: v for k, v in d.items() if k not in (
                       "x_body = s R x + t", "rotation", "translation_m", "scale", "rms_surface_residual_m",
                       "landmarks_body_m", "warnings")})


def model_bone_geometry(ctx: RunContext, model_path: Path | None):
    """The model's own mesh of the body (scaled as in the model), from [registration]
    target, [subject] geometry, the model's Geometry folder or the registry's
    gait2392 geometry; for a left body without its own file, the mirrored right one.
    Returns (points, tris, description) or None."""
    from .io.vtk import read_vtp_ascii
    st = ctx.study
    g = None
    if model_path is not None:
        import opensim as osim
        from .msk import opensim_run as osr
        model = osr.load_model(model_path)
        bodies = model.getBodySet()
        if not bodies.contains(st.body):
            raise ModelError(f"model {Path(model_path).name} has no body '{st.body}'")
        b = bodies.get(st.body)
        if b.getPropertyByName("attached_geometry").size() > 0:
            g = osim.Mesh.safeDownCast(b.get_attached_geometry(0))
    scale = np.ones(3)
    if g is not None:
        sf = g.get_scale_factors()
        scale = np.array([sf.get(0), sf.get(1), sf.get(2)])
    if st.registration.target is not None:
        # the model's scale factors of its mesh of the body apply to the given mesh too
        p = st.path("registration", "target")
        pts, tris = read_vtp_ascii(p) if p.suffix == ".vtp" else _read_any_surface(p)
        ctx.input_file("registration_target", p)
        return pts * scale, tris, f"{p} (scale factors {scale.tolist()})"
    if g is None:
        return None
    name = g.get_mesh_file()
    folders = []
    for gp in st.subject.geometry:
        p = st.path("subject", "geometry", gp)
        folders.append(p.parent if p.is_file() else p)
    folders.append(Path(model_path).parent / "Geometry")
    folders.append(Path(model_path).parent)
    try:
        from .data import fetch_folder
        folders.append(fetch_folder("opensim-gait2392/Geometry"))
    except Exception:  # the registry's geometry is only a fallback
        pass
    mirror_names = [name.replace("_l.", "_r."), name.replace("l_", "r_", 1), name.replace("_l", "_r")]
    for f in folders:
        if (f / name).is_file():
            pts, tris = read_vtp_ascii(f / name)
            ctx.input_file("registration_target", f / name)
            return pts * scale, tris, f"{f / name} (scale factors {scale.tolist()})"
    if st.bone.body_side == "l":
        from .coupling.registration import mirrored_target
        for f in folders:
            for alt in mirror_names:
                if alt != name and (f / alt).is_file():
                    pts, tris = read_vtp_ascii(f / alt)
                    pts, tris = mirrored_target(pts, tris)
                    ctx.input_file("registration_target", f / alt)
                    return pts * scale, tris, f"{f / alt} mirrored z -> -z for {st.body} (no {name} found)"
    return None


def _read_any_surface(p: Path):
    from .mesh.surface import read_surface
    s = read_surface(p, units="m")
    return s.points, s.faces


# A registered tibia lies 3.8-4.4 mm RMS from gait2392's/OpenCap's tibia meshes
# (shape differences of two people's bones); a fibula fitted to a tibia, 8.7 mm.
MAX_ICP_RMS_M = 0.006


def registration_stage(ctx: RunContext, surf, mesh_key: str, lh: LoadHistory) -> BodyRegistration:
    from .coupling.registration import register_bone, register_to_joint_centres
    st = ctx.study
    rt = st.registration
    model_path = Path(ctx.info["msk"]["model"]) if "model" in ctx.info.get("msk", {}) else (
        st.path("subject", "model") if st.subject.model else None)
    target = model_bone_geometry(ctx, model_path) if rt.method == "icp" else None
    joints = [np.asarray(p) for p in lh.joint_point[:2]]
    key = digest({"mesh": mesh_key, "registration": rt.model_dump(), "bone": st.bone.model_dump(),
                  "target": None if target is None else [target[0], target[1]], "joints": joints})
    hit = ctx.cache.get("registration", key)
    if hit is not None:
        reg = BodyRegistration.from_dict(json.loads((hit / "registration.json").read_text()))
        ctx.progress("registration from the cache")
        return reg
    kind, side = st.bone.kind, st.bone.body_side
    if target is None:
        if rt.method == "icp":
            ctx.warn(f"no geometry of {st.body} found in the model's folders: registered by the articular "
                     "centres onto the joint centres instead (set [registration] target to the model's bone mesh)")
        r = register_to_joint_centres(surf, bone=kind, side=side, proximal_point=joints[0], distal_point=joints[1])
        desc = "articular centres onto the joint centres"
        if rt.scale:
            r = _scaled_about_joint_centres(r, joints)
            desc += f", scaled by {r.scale:.3f} to the joint-centre distance"
    else:
        r = register_bone(surf, target[0], target[1], bone=kind, side=side, scale=rt.scale)
        desc = f"anatomical frame + {'similarity' if rt.scale else 'rigid'} ICP onto {target[2]}"
    warnings = list(getattr(r, "warnings", []) or [])
    if target is not None and r.rms_residual_m is not None and r.rms_residual_m > MAX_ICP_RMS_M:
        warnings.append(f"the registered {st.body} lies {r.rms_residual_m * 1e3:.1f} mm RMS from the model's bone "
                        f"mesh (warn above {MAX_ICP_RMS_M * 1e3:.0f} mm): another bone or a poor fit? Check "
                        "model/bone.stl over the model in the OpenSim GUI")
    mismatch = getattr(r, "scale_mismatch", None)
    if mismatch is not None and not rt.scale and abs(mismatch - 1) > rt.max_scale_mismatch:
        msg = (f"the FE bone and the model's {st.body} differ in size by {100 * (mismatch - 1):+.1f} % "
               f"(limit {100 * rt.max_scale_mismatch:.0f} %): kept at its own size (rigid); "
               "set [registration] scale = true to scale it to the model")
        if msg not in warnings:
            warnings.append(msg)
    lmb = {k: np.asarray(v) for k, v in (getattr(r, "landmarks_body", None) or {}).items()
           if np.ndim(v) == 1 and np.size(v) == 3}
    reg = BodyRegistration(np.asarray(r.rotation, float), np.asarray(r.translation, float), float(r.scale),
                           None if r.rms_residual_m is None else float(r.rms_residual_m), lmb, tuple(warnings),
                           {"method": desc, "scale_mismatch": mismatch,
                            "details": _jsonable(r.as_dict()) if hasattr(r, "as_dict") else {}})
    ctx.cache.put("registration", key, lambda f: write_json(f / "registration.json", reg.as_dict()))
    return reg


def _scaled_about_joint_centres(r, joints):
    """A joint-centre registration scaled to the model: s = joint-centre distance
    / articular-centre distance, same rotation, midpoints kept together."""
    from dataclasses import replace
    frame = r.landmarks
    a_p = frame.landmarks["proximal_articular_centre"]
    a_d = frame.landmarks["distal_articular_centre"]
    s = float(np.linalg.norm(joints[0] - joints[1]) / np.linalg.norm(a_p - a_d))
    mid_model = 0.5 * (joints[0] + joints[1])
    mid_bone = 0.5 * (a_p + a_d)
    t = mid_model - s * r.rotation @ mid_bone
    apply = lambda x: s * np.asarray(x) @ r.rotation.T + t  # noqa: E731
    e = [float(np.linalg.norm(apply(a_p) - joints[0])), float(np.linalg.norm(apply(a_d) - joints[1]))]
    return replace(r, translation=t, scale=s, rms_residual_m=float(np.sqrt(0.5 * (e[0] ** 2 + e[1] ** 2))),
                   warnings=[w for w in r.warnings if "articular centre" not in w],
                   landmarks_body={k: apply(x) for k, x in frame.landmarks.items()})


def _jsonable(d):
    return json.loads(json.dumps(d, default=_json_default))


# ---------------------------------------------------------------------------
# 5. load model and unit solutions
# ---------------------------------------------------------------------------
def load_model_stage(ctx: RunContext, mesh, lh: LoadHistory, reg: BodyRegistration, mat, strategy: str):
    """The unit load cases, couplings and supports of ``strategy`` (cached: the
    inertial cases of inertia relief need the mass matrix)."""
    from .coupling.loadmodel import LoadModel, build_load_model
    st = ctx.study
    bd = st.boundary
    prox_j, dist_j = lh.joint_names[0], lh.joint_names[1]
    unknown = [m for m in bd.lever_muscles if m not in lh.muscle_names]
    if unknown:
        raise InputError(f"{st.source}: [boundary] lever_muscles: {', '.join(unknown)} not among the muscles "
                         f"acting on {lh.body} ({', '.join(lh.muscle_names[:8])}, ...)")
    lh_arrays = {k: v for k, v in lh.__dict__.items() if isinstance(v, np.ndarray)}
    key = digest({"points": mesh.points, "cells": mesh.cells, "rho": mat.density, "lh": lh_arrays,
                  "names": [lh.joint_names, lh.muscle_names, lh.attachment_names], "mass": lh.mass,
                  "strategy": strategy, "boundary": bd.model_dump(exclude={"compare"}),
                  "landmarks": reg.landmarks_body,
                  **({"bone": "femur"} if st.bone.kind == "femur" else {})})  # femur: head and condyle patches
    name = f"load_model_{strategy}"
    hit = ctx.cache.get(name, key)
    if hit is not None:
        return LoadModel.load(hit)
    lm = build_load_model(mesh, lh, proximal_joint=prox_j, distal_joint=dist_j,
                          proximal_centre=reg.landmarks_body.get("proximal_articular_centre"),
                          distal_centre=reg.landmarks_body.get("distal_articular_centre"),
                          strategy=strategy, density=mat.density, fixed_fraction=bd.fixed_fraction,
                          inertia_mass=bd.inertia_mass, patch_nodes=bd.patch_nodes,
                          max_attachment_distance=bd.max_attachment_distance_mm * 1e-3,
                          lever_muscles=tuple(bd.lever_muscles), bone=st.bone.kind)
    ctx.cache.put(name, key, lm.save)
    return lm


def save_solution(sol, folder: Path) -> None:
    arrays = {"U": sol.U}
    R = np.asarray(sol.reactions)
    rows = np.flatnonzero(np.abs(R).max(axis=1) > 0)
    arrays["reaction_rows"], arrays["reaction_values"], arrays["n_dof"] = rows, R[rows], np.array(R.shape)
    for k in ("rigid_acceleration", "inertial_forces"):
        v = getattr(sol, k, None)
        if v is not None:
            arrays[k] = v
    np.save(folder / "U.npy", arrays.pop("U"))
    np.savez(folder / "solution.npz", **arrays)
    write_json(folder / "timings.json", sol.timings)


def load_solution(folder: Path):
    from .coupling.boundary import UnitSolution
    U = np.load(folder / "U.npy", mmap_mode=None)
    z = np.load(folder / "solution.npz")
    R = np.zeros(tuple(z["n_dof"]))
    R[z["reaction_rows"]] = z["reaction_values"]
    timings = json.loads((folder / "timings.json").read_text())
    timings["cached"] = True
    return UnitSolution(U=U, reactions=R, timings=timings,
                        rigid_acceleration=z["rigid_acceleration"] if "rigid_acceleration" in z.files else None,
                        inertial_forces=z["inertial_forces"] if "inertial_forces" in z.files else None)


def st_dynamics_flexible(study) -> bool:
    return study.dynamics is not None and bool(study.dynamics.flexible)


def solve_stage(ctx: RunContext, mesh, mat, lm, solver, name: str = "solve"):
    from .coupling.boundary import solve_load_model
    F = lm.unit_loads
    # the load matrix by its column sums and a strided sample (hashing all of a
    # 200 MB matrix costs a second on every rerun); with the mesh, the case
    # names and the supports that pins the unit cases down (+ 0.0: -0.0 -> 0.0,
    # the same load read back from the sparse cache file)
    key = digest({"points": mesh.points, "cells": mesh.cells, "E": mat.E, "nu": mat.nu, "rho": mat.density,
                  "F": [F[::53] + 0.0, F.sum(axis=0) + 0.0, np.abs(F).sum(axis=0)], "cases": list(lm.case_names),
                  "fixed": lm.fixed_dofs, "strategy": lm.description.get("strategy_name"), "solver": solver})
    hit = ctx.cache.get(name, key)
    if hit is not None:
        sol = load_solution(hit)
        ctx.progress(f"{lm.unit_loads.shape[1]} unit solutions from the cache")
        return sol
    # the flexible stage reduces the static stage's own K and M (not assembled twice)
    keep = name == "solve" and st_dynamics_flexible(ctx.study)
    sol = solve_load_model(mesh, mat, lm, backend=solver, progress=ctx.progress, keep_matrices=keep)
    ctx.cache.put(name, key, lambda f: save_solution(sol, f))
    return sol


# ---------------------------------------------------------------------------
# 6. post-processing
# ---------------------------------------------------------------------------
def rates(x: np.ndarray, t: np.ndarray) -> np.ndarray:
    return np.gradient(x, t, axis=-1) if len(t) > 2 else np.zeros_like(x)


def site_specs(ctx: RunContext):
    from .post.sites import TIBIA_SITES, SiteSpec
    st = ctx.study
    p = st.post
    presets = {s.name: s for s in TIBIA_SITES} if st.bone.kind == "tibia" else {}
    if st.bone.kind == "femur" and "femur_geometry" in ctx.info:  # from the registered mesh (post_stage)
        from .post.sites import femur_site_specs
        g = ctx.info["femur_geometry"]
        presets = {s.name: s for s in femur_site_specs(g, g["greater_trochanter"], g["knee_point"])}
    names = p.sites if p.sites is not None else list(presets)
    specs = []
    for n in names:
        if n not in presets:
            raise InputError(f"{st.source}: [post] sites: no preset site '{n}' for a {st.bone.kind} "
                             f"(presets: {', '.join(presets) or 'none'}; add a [[post.site]] table for your own)")
        s = presets[n]
        specs.append(s if s.footprint != "disc" else dataclasses.replace(s, radius_m=p.radius_mm * 1e-3))
    for u in p.site:
        specs.append(SiteSpec(name=u.name, level=u.level, angle_deg=u.angle_deg, footprint="disc",
                              radius_m=u.radius_mm * 1e-3))
    if not specs:
        raise InputError(f"{st.source}: [post] no strain sites: name presets in sites or add [[post.site]] tables")
    return specs


def site_summary(t: np.ndarray, hist: dict, filter_hz: float | None, window: np.ndarray | None) -> dict:
    from .msk.signal import lowpass
    sites = {}
    for s, h in hist.items():
        e1, e3, g = h["e_max_principal"] * 1e6, h["e_min_principal"] * 1e6, h["gamma_max"] * 1e6
        rec = {"peak_e_max_principal_ue": float(e1.max()), "time_of_peak_e_max_principal_s": float(t[e1.argmax()]),
               "peak_e_min_principal_ue": float(e3.min()), "time_of_peak_e_min_principal_s": float(t[e3.argmin()]),
               "peak_gamma_max_ue": float(g.max()),
               "peak_e_max_principal_rate_ue_per_s": float(np.abs(rates(e1, t)).max()),
               "peak_e_min_principal_rate_ue_per_s": float(np.abs(rates(e3, t)).max()),
               "peak_gamma_max_rate_ue_per_s": float(np.abs(rates(g, t)).max())}
        if filter_hz and len(t) > 12:
            # seed 001: strains low-passed (2nd-order zero-lag Butterworth, 7 Hz,
            # after Turner et al. 1995) before peaks and rates
            fs = 1.0 / float(np.median(np.diff(t)))
            if filter_hz < 0.5 * fs:
                f1, f3, fg = (lowpass(x, fs, filter_hz, 2, name=f'site {s}') for x in (e1, e3, g))
                rec[f"filtered_{filter_hz:g}Hz"] = {
                    "peak_e_max_principal_ue": float(f1.max()), "peak_e_min_principal_ue": float(f3.min()),
                    "peak_gamma_max_ue": float(fg.max()),
                    "peak_e_max_principal_rate_ue_per_s": float(np.abs(rates(f1, t)).max()),
                    "peak_e_min_principal_rate_ue_per_s": float(np.abs(rates(f3, t)).max()),
                    "peak_gamma_max_rate_ue_per_s": float(np.abs(rates(fg, t)).max())}
        if window is not None and window.any() and not window.all():
            rec["stance_peak_e_max_principal_ue"] = float(e1[window].max())
            rec["stance_peak_e_min_principal_ue"] = float(e3[window].min())
            rec["stance_peak_gamma_max_ue"] = float(g[window].max())
        sites[s] = rec
    return sites


def coupling_patches(lm) -> dict:
    patches = dict(lm.patches)
    d = lm.description
    patches[d.get("proximal_joint") or d.get("loaded_joint") or "proximal joint"] = lm.loaded_joint_nodes
    if getattr(lm, "distal_nodes", None) is not None and len(lm.distal_nodes) and d.get("distal_joint"):
        patches[d["distal_joint"]] = lm.distal_nodes
    if len(lm.held_nodes):
        patches[f"{d.get('held_joint') or 'distal'} support"] = lm.held_nodes
    for k, v in (getattr(lm, "extra_patches", None) or {}).items():
        patches[k] = v
    return patches


def section_cuts(ctx: RunContext, mesh, lm, lh) -> dict:
    """The cross-sections of [post] sections, each checked clear of every coupling patch."""
    from .post.sections import check_section_clear, section_cut
    kp, ap = lh.joint_point[0], lh.joint_point[1]
    patches = coupling_patches(lm)
    cuts = {}
    for lev in ctx.study.post.sections:
        cut = section_cut(mesh, kp, ap, lev, anterior=(1.0, 0.0, 0.0))
        check_section_clear(mesh.points, cut.frame, patches, length=float(np.linalg.norm(kp - ap)))
        if getattr(cut, "note", ""):
            ctx.warn(f"section at {100 * lev:g} %: {cut.note}")
        cuts[lev] = cut
    return cuts


def sections_stage(ctx: RunContext, mesh, mat, lm, sol, C, cuts):
    """Section resultants from stress integration, each checked against the
    statics of the loads on the proximal part: the largest difference over all
    frames, relative to the trial's peak resultant force (N, Vx, Vy) and moment
    (Mx, My, T) at that level (in swing the loads are ~1 % of stance, and a
    per-frame ratio would compare newtons of discretisation error with tens)."""
    from .post.sections import section_resultant_operator, section_statics, section_stress_strain
    st = ctx.study
    D = mat.elasticity_matrices()
    out, checks = {}, {}
    extra = getattr(sol, "inertial_forces", None)
    bone_axes = {}
    for lev, cut in cuts.items():
        # seed 004's section output: S11..S23, E11..E23 in bone axes at the cut's
        # quadrature points, every frame (unit responses first: q x k, then x C)
        ss = section_stress_strain(mesh, D, cut, sol.U)
        tag = f"{100 * lev:g}"
        bone_axes.update({f"{tag}/{k}": np.asarray(v @ C, np.float32) for k, v in ss.items()})
        bone_axes.update({f"{tag}/points_m": cut.points, f"{tag}/weights_m2": cut.weights,
                          f"{tag}/axes": np.stack([cut.frame.e1, cut.frame.e2, cut.frame.e3])})
        S = np.asarray(section_resultant_operator(mesh, D, cut) @ sol.U) @ C  # (6, n)
        ref = np.asarray(section_statics(mesh.points, lm.unit_loads, cut.frame, extra_forces=extra)) @ C
        fmag = np.linalg.norm(ref[:3], axis=0).max()
        mmag = np.linalg.norm(ref[3:], axis=0).max()
        err_f = np.abs(S[:3] - ref[:3]).max() / max(fmag, 1e-30)
        err_m = np.abs(S[3:] - ref[3:]).max() / max(mmag, 1e-30)
        out[lev] = {"fe": S, "statics": ref, "area_m2": cut.area,
                    "S33_range_Pa": (bone_axes[f"{tag}/S33"].min(axis=0), bone_axes[f"{tag}/S33"].max(axis=0)),
                    "E33_range": (bone_axes[f"{tag}/E33"].min(axis=0), bone_axes[f"{tag}/E33"].max(axis=0))}
        ok = max(err_f, err_m) <= st.post.section_tolerance
        checks[f"{100 * lev:g}"] = {"max_force_error_rel": float(err_f), "max_moment_error_rel": float(err_m),
                                     "area_mm2": float(cut.area * 1e6), "pass": bool(ok)}
        if not ok:
            ctx.warn(f"section at {100 * lev:g} %: stress-integrated resultants differ from the statics of the "
                     f"applied loads by {100 * max(err_f, err_m):.1f} % (tolerance "
                     f"{100 * st.post.section_tolerance:g} %): refine the mesh there")
    np.savez_compressed(ctx.out / "results" / "sections_bone_axes.npz", **bone_axes)
    return out, checks


def write_tables(d: Path, t: np.ndarray, hist: dict, sections: dict) -> None:
    import csv
    from .post.sections import SECTION_COLUMNS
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
        w.writerow(["time", "section"] + list(SECTION_COLUMNS) + [f"{c}_statics" for c in SECTION_COLUMNS]
                   + ["S33_min_Pa", "S33_max_Pa", "E33_min_ue", "E33_max_ue"])
        for lev, S in sections.items():
            (s_lo, s_hi), (e_lo, e_hi) = S["S33_range_Pa"], S["E33_range"]
            for k in range(len(t)):
                w.writerow([f"{t[k]:.5f}", f"{100 * lev:g}"] + [f"{v:.6g}" for v in S["fe"][:, k]]
                           + [f"{v:.6g}" for v in S["statics"][:, k]]
                           + [f"{s_lo[k]:.6g}", f"{s_hi[k]:.6g}", f"{1e6 * e_lo[k]:.3f}", f"{1e6 * e_hi[k]:.3f}"])


def field_frames(mesh, mat, U: np.ndarray, C: np.ndarray, frames) -> dict:
    """Nodal fields (correct for tet10: each element's strain at its own nodes,
    volume-averaged) of the given frames, leading axis = frame: displacement,
    strain tensor (9 components, tensor shears: the layout ParaView reads),
    principal and shear strains (µε), von Mises stress."""
    from .fe.recovery import point_fields_at
    return point_fields_at(mesh.points, mesh.cells, U @ C[:, frames], mat.elasticity_matrices())


def fields_stage(ctx: RunContext, mesh, mat, sol, C, times, cell_data, point_sets) -> None:
    """Every frame as a ParaView time series (results/fields.xdmf + .h5); cached:
    the fields depend on the solution and the load coefficients only."""
    from .io.xdmf import write_time_series
    key = digest({"points": mesh.points, "cells": mesh.cells, "U": [sol.U[::97], sol.U.sum(axis=0)], "C": C, "t": times,
                  "E": mat.E, "nu": mat.nu, "sets": point_sets})
    hit = ctx.cache.get("fields", key)
    dest = ctx.out / "results"
    if hit is None:
        def write(folder):
            write_time_series(folder / "fields.xdmf", mesh.points, mesh.cells, mesh.cell_type, times,
                              lambda idx: field_frames(mesh, mat, sol.U, C, idx), n_frames=len(times),
                              cell_data=cell_data, point_sets=point_sets)
        hit = ctx.cache.put("fields", key, write)
        if hit is None:  # no cache: write in place
            write(dest)
            return
    for name in ("fields.xdmf", "fields.h5"):
        _link_or_copy(hit / name, dest / name)


def _link_or_copy(src: Path, dst: Path) -> None:
    import os
    try:
        os.link(src, dst)  # same file system: no copy of a few hundred MB
    except OSError:
        shutil.copyfile(src, dst)


def x_axis(t: np.ndarray, events: dict) -> tuple[np.ndarray, str]:
    """Time axis for figures: % of the stride/stance for gait windows, else time."""
    kind = events.get("kind")
    if kind in ("stride", "stance") and len(t) > 1:
        label = {"stride": "gait cycle", "stance": "stance"}[kind]
        side = {"r": "right", "l": "left"}.get(events.get("side"), "")
        return 100 * (t - t[0]) / (t[-1] - t[0]), f"{side} {label} (%)".strip()
    return t, "time (s)"


# ---------------------------------------------------------------------------
# the run
# ---------------------------------------------------------------------------
def run_study(study: Study, out: str | Path, *, cache_dir: str | Path | None | bool = True,
              progress=None, quiet: bool = False) -> Path:
    """Run ``study`` into ``out`` (see DESIGN.md's output contract)."""
    out = Path(out).resolve()
    data_root_needed(study)
    from .msk.checks import check_study_names
    check_study_names(study)  # site, law and preset names: before the stages that would look them up
    prog = progress if isinstance(progress, Progress) else Progress(quiet=quiet, sink=progress)
    cache = StageCache(default_cache_dir() if cache_dir is True else (None if cache_dir in (False, None)
                                                                        else cache_dir))
    with atomic_output_dir(out) as tmp:
        ctx = RunContext(study, tmp, cache, prog)
        manifest = _run(ctx)
        write_json(tmp / "manifest.json", manifest)
    prog.stage = "done"
    prog(f"results in {out}")
    return out


def data_root_needed(study: Study) -> None:
    text = json.dumps(study.model_dump(), default=str)
    if "data:" in text:
        data_root()


def _stage(ctx: RunContext, name: str):
    ctx.progress.stage = name
    return time.perf_counter()


def _done(ctx: RunContext, name: str, t: float) -> None:
    ctx.timings[name] = time.perf_counter() - t


@dataclass
class FEState:
    """What the standard chain has built by the end of a stage: the scenario
    modules (bonestrain.scenarios) start from it and add their own stages."""
    surf: object = None
    lh: LoadHistory | None = None
    mesh_ct: object = None  # the mesh in the bone file's (CT) frame
    mesh_key: str | None = None
    reg: "BodyRegistration | None" = None
    mesh: object = None  # the mesh in the body frame
    mat: object = None
    lm: object = None
    C: np.ndarray | None = None
    cuts: dict | None = None
    sol: object = None
    result: dict | None = None


def _begin(ctx: RunContext) -> None:
    d = ctx.out
    for sub in ("loads", "work"):
        (d / sub).mkdir(parents=True, exist_ok=True)
    # before any stage loads a model: OpenSim opens opensim.log lazily in the
    # model's folder (a user's data folder, read-only in CI) unless redirected,
    # and a run whose loads come from the cache still loads the model later
    from .msk import opensim_run as osr
    osr.redirect_log(d / "work" / "opensim.log")


def bone_surface_stage(ctx: RunContext):
    """The bone's checks (units, components, side) cost a second: before the loads' minutes."""
    t = _stage(ctx, "bone")
    surf = bone_stage(ctx)
    _done(ctx, "bone", t)
    return surf


def gated_loads_stage(ctx: RunContext) -> LoadHistory:
    """The load history, its plausibility gates, summary and figure (loads/)."""
    st, d = ctx.study, ctx.out
    t = _stage(ctx, "loads")
    lh = loads_stage(ctx)
    lh.save(d / "loads")
    if hasattr(lh, "write_sto"):
        lh.write_sto(d / "loads")
    msk_info = ctx.info["msk"]
    lsum = ctx.info["loads_summary"] = loads_summary(lh, msk_info, ctx.warnings)
    viol = lh.meta.get("so_max_constraint_violation")
    if viol is not None and viol > MAX_SO_CONSTRAINT_VIOLATION:
        ctx.gate(f"static optimisation did not reproduce the joint moments: constraint violation {viol:.3g} "
                 f"(N m or N; limit {MAX_SO_CONSTRAINT_VIOLATION:g}): muscles and reserves cannot supply the "
                 "inverse-dynamics moments (weak model, missing reserve actuators in [msk] actuators, or "
                 "kinematics the model cannot follow)")
    fb = lsum["free_body_residual_max_BW"]
    if fb > MAX_FREE_BODY_RESIDUAL_BW:
        ctx.gate(f"the free body of {lh.body} does not close: the joint reactions, muscle forces, weight and "
                 f"inertia leave {fb:.2f} BW (limit {MAX_FREE_BODY_RESIDUAL_BW:g} BW): forces on the bone are "
                 "missing from the load history (a joint or constraint not in [msk] joints, a coupled body "
                 "such as the patella, muscle points on other bodies)")
    write_json(d / "loads" / "summary.json", {**lsum, "warnings": list(ctx.warnings), "study": st.source})
    from .report import figure_reactions
    xa = x_axis(lh.time, msk_info.get("events", {}))
    figure_reactions(d / "loads" / "load_history.png", lh, xa, title=_title(st, lh))
    _done(ctx, "loads", t)
    return lh


def check_fe_loads(ctx: RunContext, lh: LoadHistory) -> None:
    """The load history can drive the FE stage of ``[bone] body``."""
    st = ctx.study
    if len(lh.joint_names) < 2:
        raise InputError(f"the load history of {lh.body} has {len(lh.joint_names)} joint(s); the FE stage needs "
                         "the proximal and the distal joint reaction ([msk] joints)")
    if lh.body != st.body:
        raise InputError(f"the load history is of '{lh.body}', [bone] body is '{st.body}'")
    span = float(np.linalg.norm(lh.joint_point[0] - lh.joint_point[1]))
    if span < MIN_JOINT_SPAN_M:
        raise InputError(f"the joints {lh.joint_names[0]} and {lh.joint_names[1]} act at points only "
                         f"{span * 1e3:.0f} mm apart in {lh.body}'s frame: not the two ends of a long bone "
                         "(a parent-side joint is placed at its child frame origin, e.g. gait2392's knee_r in "
                         "femur_r; check the sides in [msk] joints: [[proximal, 'child'], [distal, 'parent']])")


def fe_mesh_stage(ctx: RunContext, fe: FEState) -> FEState:
    for sub in ("model", "results", "report"):
        (ctx.out / sub).mkdir(exist_ok=True)
    t = _stage(ctx, "mesh")
    fe.mesh_ct, fe.mesh_key = mesh_stage(ctx, fe.surf)
    _done(ctx, "mesh", t)
    return fe


def fe_registration_stage(ctx: RunContext, fe: FEState) -> FEState:
    """The FE bone into the body frame (model/bone.stl)."""
    t = _stage(ctx, "registration")
    reg = fe.reg = registration_stage(ctx, fe.surf, fe.mesh_key, fe.lh)
    for w in reg.warnings:
        ctx.warn(w)
    fe.mesh = fe.mesh_ct.transformed(reg.rotation, reg.translation, reg.scale)
    ctx.progress(f"{reg.info['method']}: scale {reg.scale:.3f}"
                 + (f", RMS surface residual {reg.rms_residual_m * 1e3:.2f} mm" if reg.rms_residual_m else ""))
    _done(ctx, "registration", t)
    from .io.stl import write_stl
    write_stl(ctx.out / "model" / "bone.stl", fe.mesh.points, fe.mesh.surface_faces)
    return fe


def fe_material_stage(ctx: RunContext, fe: FEState) -> FEState:
    t = _stage(ctx, "materials")
    mat = material_stage(ctx, fe.mesh_ct)  # in the CT frame: densities do not move with the registration
    if ctx.ct_bone is not None:
        ctx.info["material_figure"] = _material_figure(ctx, mat)
    if getattr(mat, "orientation", None) is not None and fe.reg is not None:  # material axes turn with the bone
        from dataclasses import replace
        mat = replace(mat, orientation=np.einsum("ij,ejk->eik", fe.reg.rotation, mat.orientation))
    fe.mat = mat
    _done(ctx, "materials", t)
    return fe


def fe_static_stage(ctx: RunContext, fe: FEState, strategy: str | None = None) -> FEState:
    """Load model, coefficients, section cuts and the unit solutions (one factorization)."""
    st = ctx.study
    t = _stage(ctx, "solve")
    fe.lm = load_model_stage(ctx, fe.mesh, fe.lh, fe.reg, fe.mat, strategy or st.boundary.strategy)
    fe.C = fe.lm.coefficients(fe.lh)
    ctx.progress(f"{len(fe.lm.case_names)} unit load cases ({fe.lm.description.get('strategy_name')})")
    fe.cuts = section_cuts(ctx, fe.mesh, fe.lm, fe.lh)  # a level through a coupling patch fails before the solve
    fe.sol = solve_stage(ctx, fe.mesh, fe.mat, fe.lm, st.run.solver)
    _done(ctx, "solve", t)
    return fe


def fe_post_stage(ctx: RunContext, fe: FEState) -> FEState:
    """Sites, sections, fields, and the optional strategy and material comparisons."""
    st = ctx.study
    t = _stage(ctx, "post")
    fe.result = result = post_stage(ctx, fe.lh, fe.mesh, fe.mat, fe.lm, fe.sol, fe.C, fe.reg, fe.cuts)
    _done(ctx, "post", t)
    if st.boundary.compare:
        t = _stage(ctx, "compare")
        result["summary"]["boundary_comparison"] = compare_strategies(ctx, fe.lh, fe.mesh, fe.mat, fe.reg, result)
        _done(ctx, "compare", t)
    if st.material.compare:
        t = _stage(ctx, "compare materials")
        result["summary"]["material_comparison"] = compare_materials(ctx, fe.lh, fe.mesh_ct, fe.mesh, fe.mat,
                                                                     fe.lm, fe.reg, result)
        _done(ctx, "compare materials", t)
    return fe


def finish_run(ctx: RunContext, fe: FEState, extra_outputs: list[str] = ()) -> dict:
    """The report, results/summary.json and the manifest of a run through post."""
    st, d = ctx.study, ctx.out
    result = fe.result
    if st.output.report:
        t = _stage(ctx, "report")
        from .report import write_run_report
        write_run_report(d, result)
        _done(ctx, "report", t)
    summary = result["summary"]
    summary["timings_s"] = dict(ctx.timings)
    summary["warnings"] = list(ctx.warnings)
    write_json(d / "results" / "summary.json", summary)
    shutil.rmtree(d / "work" / "so" / "tmp", ignore_errors=True)
    outputs = ["model/mesh.vtu", "model/bone.stl", "loads/load_history.csv", "loads/load_history.npz",
               "results/sites.csv", "results/sections.csv", "results/summary.json"]
    if st.output.fields == "all":
        outputs.append("results/fields.xdmf")
    if st.output.report:
        outputs.append("report/index.html")
    return _manifest(ctx, outputs=outputs + list(extra_outputs),
                     extra={"registration": fe.reg.as_dict(), "boundary_conditions": fe.lm.description,
                            "checks": summary["checks"]})


def _run(ctx: RunContext) -> dict:
    """The standard chain: bone, loads, mesh, registration, materials, solve, post, report."""
    st = ctx.study
    _begin(ctx)
    if st.mouse is not None:  # seed 004 at mouse scale: loads from 004's table, a voxel hex8 tibia
        from .scenarios.mouse import run_mouse
        return run_mouse(ctx)
    if st.fall is not None:  # seed 002: displacement-controlled sideways fall, no musculoskeletal stage
        from .scenarios.fall import run_fall
        return run_fall(ctx)
    if st.carriage is not None:  # seed 003: one study, several carried loads
        from .scenarios.carriage import run_carriage
        return run_carriage(ctx)
    fe = FEState()
    if st.bone is not None and st.run.stop_after != "loads":
        fe.surf = bone_surface_stage(ctx)
    fe.lh = gated_loads_stage(ctx)
    if st.emg is not None:  # activations vs EMG envelopes (issue 12): loads/emg_comparison.csv, emg.png
        t = _stage(ctx, "emg")
        from .msk.emg import emg_stage
        ctx.info["emg"] = emg_stage(ctx, fe.lh)
        _done(ctx, "emg", t)
    if st.run.stop_after == "loads" or st.bone is None:
        shutil.rmtree(ctx.out / "work" / "so" / "tmp", ignore_errors=True)
        return _manifest(ctx, outputs=["loads/"])
    check_fe_loads(ctx, fe.lh)
    fe_mesh_stage(ctx, fe)
    if st.run.stop_after == "mesh":
        from .io.vtk import write_vtu
        m = fe.mesh_ct
        write_vtu(ctx.out / "model" / "mesh.vtu", m.points, m.cells, m.cell_type)
        return _manifest(ctx, outputs=["loads/", "model/mesh.vtu"])
    fe_registration_stage(ctx, fe)
    if st.run.stop_after == "registration":
        return _manifest(ctx, outputs=["loads/", "model/bone.stl"])
    fe_material_stage(ctx, fe)
    fe_static_stage(ctx, fe)
    fe_post_stage(ctx, fe)
    extra = []
    if st.dynamics is not None and st.dynamics.flexible:
        from .scenarios.flexible import flexible_stage  # the bone as a flexible body (issue 11 item 1)
        extra += flexible_stage(ctx, fe)
    if st.uncertainty is not None:
        t = _stage(ctx, "uncertainty")
        from .uncertainty import uncertainty_stage
        unc = fe.result["summary"]["uncertainty"] = uncertainty_stage(ctx, fe)
        from .uncertainty import report_html
        fe.result.setdefault("extra_html", []).append(report_html(unc))
        _done(ctx, "uncertainty", t)
        extra += ["results/uncertainty.csv", "results/uncertainty_ranking.csv"]
    return finish_run(ctx, fe, extra_outputs=extra)


def _title(st: Study, lh: LoadHistory) -> str:
    return st.study.title or f"{st.study.name}: {lh.body}"


def post_stage(ctx: RunContext, lh, mesh, mat, lm, sol, C, reg, cuts) -> dict:
    from .coupling.boundary import equilibrium_check
    from .post.sites import build_gauges, gauge_strain_history
    st, d = ctx.study, ctx.out
    t = lh.time
    kp, ap = lh.joint_point[0], lh.joint_point[1]
    side = st.bone.body_side
    if st.bone.kind == "femur":  # seed 002's neck ring and proximal lateral femur need the neck axis
        from .post.sites import femur_site_geometry
        ctx.info["femur_geometry"] = {**femur_site_geometry(mesh, reg.landmarks_body, ap), "knee_point": ap}
    gauges = build_gauges(mesh, site_specs(ctx), kp, ap, side=side)
    hist = gauge_strain_history(gauges, gauges.strains(sol.U), C)
    legacy = None
    if st.post.legacy_node_sites and st.bone.kind == "tibia":
        from .post.sites import section_frame, select_site_nodes, site_operator, site_strain_history, staple_site
        nodes = select_site_nodes(mesh, section_frame(mesh, kp, ap, 0.5), side=side)
        nodes["ST"] = staple_site(mesh, kp, ap, side=side)
        op = site_operator(mesh, nodes)
        legacy = site_strain_history(op, op.strains(sol.U), C)
    eq = equilibrium_check(mesh, lm, sol, C)
    sections, section_checks = sections_stage(ctx, mesh, mat, lm, sol, C, cuts)
    write_tables(d, t, hist, sections)
    events = ctx.info["msk"].get("events", {})
    stance = None
    if events.get("kind") == "stride" and events.get("toe_off_in_window") is not None:
        stance = (t >= t[0]) & (t <= float(events["toe_off_in_window"]) + 1e-9)
    sites = site_summary(t, hist, st.post.strain_filter_hz, stance)
    femur_axial = None
    if st.bone.kind == "femur":  # 002: strains normal to the neck section, axial at the lateral femur
        from .post.sites import axial_strain_summary, gauge_normal_strain
        axial = gauge_normal_strain(gauges, gauges.strains(sol.U), C)
        xa = x_axis(t, events)
        femur_axial = axial_strain_summary(t, axial, xa[0] if xa[1] != "time (s)" else None)
        for s_name, rec in femur_axial.items():
            sites[s_name].update(rec)
    first = next(iter(hist))
    peak_frame = int(np.argmax(hist[first]["e_max_principal"]))
    # fields: mesh.vtu with the peak frame; every frame as a ParaView time series
    from .io.vtk import write_vtu
    peak = field_frames(mesh, mat, sol.U, C, [peak_frame])
    from .ct.pipeline import material_cell_data
    cell_data = material_cell_data(mat)
    point_sets = {f"site_{k}": v for k, v in gauges.node_sets.items()}
    point_sets.update({f"patch_{k}": v for k, v in coupling_patches(lm).items()})
    write_vtu(d / "model" / "mesh.vtu", mesh.points, mesh.cells, mesh.cell_type,
              point_data={k: v[0] for k, v in peak.items()}, cell_data=cell_data, point_sets=point_sets)
    if st.output.fields == "all":
        # the coupling patches and supports (the sites' footprints, which change
        # with post-processing options, are in mesh.vtu): the series is reused
        # from the cache when only post-processing changed
        fields_stage(ctx, mesh, mat, sol, C, t, cell_data,
                     {k: v for k, v in point_sets.items() if not k.startswith("site_")})
    jr = {}
    bw = lh.body_weight
    for j, name in enumerate(lh.joint_names):
        mag = np.linalg.norm(lh.joint_force[j], axis=1)
        jr[name] = {"peak_BW": float(mag.max() / bw), "time_of_peak_s": float(t[mag.argmax()]),
                    "point_m": lh.joint_point[j].tolist(),
                    "convention": f"force on {lh.body} through {name}, {lh.body} frame"}
    lsum = ctx.info["loads_summary"]
    checks = {"equilibrium": {k: v for k, v in eq.items() if not isinstance(v, np.ndarray)},
              "sections_vs_statics": section_checks,
              "free_body_residual_max_BW": lsum["free_body_residual_max_BW"],
              "registration": {"scale": reg.scale, "scale_mismatch": reg.info.get("scale_mismatch"),
                               "rms_surface_residual_mm": None if reg.rms_residual_m is None
                               else reg.rms_residual_m * 1e3},
              "mesh_quality": mesh.meta.get("quality")}
    summary = {
        "study": {"name": st.study.name, "title": st.study.title, "movement": st.study.movement,
                  "source": st.source},
        "subject": {"body": lh.body, "body_weight_N": bw, "total_mass_kg": lh.meta.get("total_mass_kg"),
                    "model": ctx.info["msk"].get("model")},
        "events": events, "frames": int(len(t)), "time_window_s": [float(t[0]), float(t[-1])],
        "sites": sites,
        "site_definition": {g.name: {"level": g.level, "angle_deg": g.angle_deg, "footprint": g.footprint,
                                     "radius_mm": getattr(g, "radius_m", 0) * 1e3} for g in site_specs(ctx)},
        "site_points_body_m": {n: p for n, p in zip(gauges.names, gauges.points)},
        "peak_joint_reactions": jr, "loads": lsum, "checks": checks,
        "bone_ct": _bone_ct_brief(ctx),
        "model": {"n_nodes": int(len(mesh.points)), "n_elements": int(len(mesh.cells)),
                  "element": {4: "tet4", 10: "tet10"}[mesh.cells.shape[1]], "n_dof": int(3 * len(mesh.points)),
                  "n_unit_cases": len(lm.case_names), "material": mat.law, "material_citation": mat.citation,
                  "solver": sol.timings.get("backend"), "mesh": mesh.meta},
        "boundary_conditions": lm.description,
        "attachment_distance_to_surface_mm": {k: v * 1e3 for k, v in lm.attachment_distance.items()},
        "registration": reg.as_dict(),
        "fe_timings_s": sol.timings,
    }
    if legacy is not None:
        summary["sites_4node_legacy"] = site_summary(t, legacy, None, stance)
    if femur_axial is not None:
        g = ctx.info["femur_geometry"]
        summary["femur_geometry"] = {k: (np.asarray(v).tolist() if np.ndim(v) else v) for k, v in g.items()}
        summary["femur_geometry"]["site_strain"] = ("e_axial: footprint-mean strain along the section normal "
                                                    "(neck ring: the neck axis; PLF: the hip-knee axis)")
    distal = distal_reaction_comparison(lh, lm, eq)
    if distal is not None:
        summary["distal_reaction_fe_vs_msk"] = {k: v for k, v in distal.items() if not isinstance(v, np.ndarray)}
    field_peak = {"time": float(t[peak_frame]), "site": first, **{k: v[0] for k, v in peak.items()}}
    return {"summary": summary, "lh": lh, "hist": hist, "sections": sections, "mesh": mesh, "lm": lm,
            "gauges": gauges, "field": field_peak, "distal": distal, "x_axis": x_axis(t, events),
            "title": _title(st, lh), "study": st}


def distal_reaction_comparison(lh, lm, eq) -> dict | None:
    """Held distal joint: the FE support reaction vs the musculoskeletal distal
    joint reaction, frame by frame. Their difference should be the bone's weight
    and inertia, m (g - a_G), which the held-joint FE model does not apply."""
    sup = eq.get("support_reaction")
    if sup is None or lm.description.get("strategy_name") != "held_distal":
        return None
    j = list(lh.joint_names).index(lm.description["held_joint"])
    os_f = lh.joint_force[j]
    fe_f = np.asarray(sup)[:3].T
    diff = fe_f - os_f
    c = lh.mass_center
    w, al = lh.angular_velocity, lh.angular_acceleration
    a_G = lh.origin_acceleration + np.cross(al, c) + np.cross(w, np.cross(w, c))
    inertial = lh.mass * (lh.gravity - a_G)
    bw = lh.body_weight
    return {"fe_force_N": fe_f, "msk_force_N": os_f, "difference_N": diff, "inertia_gravity_N": inertial,
            "joint": lm.description["held_joint"],
            "max_difference_BW": float(np.linalg.norm(diff, axis=1).max() / bw),
            "max_difference_N": float(np.linalg.norm(diff, axis=1).max()),
            "max_difference_minus_inertia_N": float(np.linalg.norm(diff - inertial, axis=1).max()),
            "peak_msk_distal_BW": float(np.linalg.norm(os_f, axis=1).max() / bw)}


def compare_strategies(ctx: RunContext, lh, mesh, mat, reg, result) -> dict:
    """Peak site strains under the other boundary-condition strategies of
    [boundary] compare: how much the chosen supports move the answer."""
    from .post.sites import gauge_strain_history
    st = ctx.study
    gauges = result["gauges"]
    base = st.boundary.strategy
    rows = {base: {s: v["peak_e_max_principal_ue"] for s, v in result["summary"]["sites"].items()}}
    rows_min = {base: {s: v["peak_e_min_principal_ue"] for s, v in result["summary"]["sites"].items()}}
    from .coupling.boundary import equilibrium_check
    eq = {base: _eq_brief(result["summary"]["checks"]["equilibrium"])}
    for strat in st.boundary.compare:
        if strat == base:
            continue
        lm = load_model_stage(ctx, mesh, lh, reg, mat, strat)
        sol = solve_stage(ctx, mesh, mat, lm, st.run.solver, name=f"solve_{strat}")
        C = lm.coefficients(lh)
        eq[strat] = _eq_brief(equilibrium_check(mesh, lm, sol, C))
        h = gauge_strain_history(gauges, gauges.strains(sol.U), C)
        rows[strat] = {s: float(v["e_max_principal"].max() * 1e6) for s, v in h.items()}
        rows_min[strat] = {s: float(v["e_min_principal"].min() * 1e6) for s, v in h.items()}
    change = {k: {s: 100 * (v[s] / rows[base][s] - 1) for s in v} for k, v in rows.items() if k != base}
    return {"reference": base, "peak_e_max_principal_ue": rows, "peak_e_min_principal_ue": rows_min,
            "change_of_peak_e_max_principal_percent": change, "equilibrium": eq}


def compare_materials(ctx: RunContext, lh, mesh_ct, mesh, mat, lm, reg, result) -> dict:
    """Peak site strains with the laws/presets of [material] compare on the
    same mesh, loads and supports (001 compared single vs multiple materials):
    what the CT-mapped heterogeneity changes."""
    from .coupling.boundary import equilibrium_check
    from .post.sites import gauge_strain_history
    st = ctx.study
    gauges = result["gauges"]
    base = mat.law
    sites = result["summary"]["sites"]
    rows = {base: {s: v["peak_e_max_principal_ue"] for s, v in sites.items()}}
    rows_min = {base: {s: v["peak_e_min_principal_ue"] for s, v in sites.items()}}
    eq = {base: _eq_brief(result["summary"]["checks"]["equilibrium"])}
    moduli = {base: _moduli_brief(mat)}
    for law in st.material.compare:
        other = material_stage(ctx, mesh_ct, law, key="[material] compare")
        if other.law == base:
            continue
        # the same supports; inertia relief's inertial cases depend on the density: rebuilt
        lm_o = lm if np.array_equal(other.density, mat.density) or lm.description.get("strategy_name") != \
            "inertia_relief" else load_model_stage(ctx, mesh, lh, reg, other, st.boundary.strategy)
        sol = solve_stage(ctx, mesh, other, lm_o, st.run.solver, name="solve_material")
        Co = lm_o.coefficients(lh)
        eq[other.law] = _eq_brief(equilibrium_check(mesh, lm_o, sol, Co))
        h = gauge_strain_history(gauges, gauges.strains(sol.U), Co)
        rows[other.law] = {s: float(v["e_max_principal"].max() * 1e6) for s, v in h.items()}
        rows_min[other.law] = {s: float(v["e_min_principal"].min() * 1e6) for s, v in h.items()}
        moduli[other.law] = _moduli_brief(other)
    change = {k: {s: 100 * (v[s] / rows[base][s] - 1) for s in v} for k, v in rows.items() if k != base}
    return {"reference": base, "peak_e_max_principal_ue": rows, "peak_e_min_principal_ue": rows_min,
            "change_of_peak_e_max_principal_percent": change, "equilibrium": eq, "moduli_GPa": moduli}


def _moduli_brief(mat) -> dict:
    E = np.asarray(mat.E) / 1e9
    return {"p5": float(np.quantile(E, 0.05)), "median": float(np.median(E)), "p95": float(np.quantile(E, 0.95))}


def _eq_brief(eq: dict) -> dict:
    keys = ("max_relative_force_residual", "max_relative_moment_residual", "support_reaction_max_force_N",
            "support_reaction_max_moment_Nm", "max_relief_force_N", "max_relief_force_BW")
    return {k: eq[k] for k in keys if k in eq and not isinstance(eq[k], np.ndarray)}


def _manifest(ctx: RunContext, *, outputs: list, extra: dict | None = None) -> dict:
    import importlib.metadata as md
    versions = {}
    for pkg in ("numpy", "scipy", "opensim", "gmsh", "pypardiso", "meshio", "matplotlib", "pydantic", "pymetis"):
        try:
            versions[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            versions[pkg] = None
    return {"bonestrain_version": __version__, "python": platform.python_version(),
            "platform": platform.platform(), "packages": versions,
            "study_file": ctx.study.source, "config": ctx.study.model_dump(exclude={"source"}),
            "inputs": ctx.inputs, "msk": ctx.info.get("msk"), "bone": ctx.info.get("bone"),
            "materials": _materials_brief(ctx.info.get("materials")), "stages": ctx.cache.log, "cache_dir": None if ctx.cache.root is None else str(ctx.cache.root),
            "timings_s": ctx.timings, "warnings": ctx.warnings, "outputs": outputs, **(extra or {})}


def _bone_ct_brief(ctx: RunContext) -> dict | None:
    """What the report says of a CT bone: source, mask volume, coverage,
    calibration, flagged slices, the material histograms' figure."""
    b = ctx.info.get("bone") or {}
    if "ct_path" not in b:
        return None
    reader = b.get("ct") or {}
    return {"ct": b["ct_path"], "mask_volume_cm3": b.get("mask_volume_cm3"),
            "coverage": (b.get("coverage") or {}).get("message"),
            "calibration": (b.get("calibration") or {}).get("source"),
            "flagged_slices": sorted({str(c.get("file")) for c in reader.get("slice_checks", [])}),
            "repaired": bool(reader.get("repairs")), "figure": ctx.info.get("material_figure")}


def _materials_brief(m: dict | None) -> dict | None:
    """The material reports for the manifest, without their histograms (they
    are in the report's figure)."""
    from .ct.pipeline import report_brief
    return {law: report_brief(rep) for law, rep in m.items()} if m else None


__all__ = ["run_study", "Progress", "RunContext", "BodyRegistration"]
