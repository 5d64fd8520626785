"""Study files (TOML) for the musculoskeletal stage: ``bonestrain msk STUDY.toml``.

    [msk]
    model = "data:opensim-gait2392/subject01_simbody_adjusted.osim"   # "data:" = registry file
    coordinates = "data:opensim-gait2392/subject01_walk1_ik.mot"
    external_loads = "data:opensim-gait2392/subject01_walk1_grf.xml"
    actuators = ["data:opensim-gait2392/gait2392_SO_Residual_Actuators.xml"]
    setup_static_optimization = "data:opensim-gait2392/setup_static_optimization.xml"   # for so = "opensim"
    setup_joint_reaction = "data:opensim-gait2392/setup_JointReaction.xml"
    time = [0.618, 1.852]
    body = "tibia_r"
    joints = [["knee_r", "child"], ["ankle_r", "parent"]]
    so = "fast"              # or "opensim", or "cmc" (computed muscle control; needs setup_cmc and
                             # the CMC actuators, gait2392_CMC_Actuators.xml, as actuators)
    setup_cmc = "data:opensim-gait2392/subject01_Setup_CMC.xml"
    activation_exponent = 2  # 3: min sum a^3 (fast SO)
    lowpass_hz = 6.0
    load_carriage_bw = 0.0   # > 0: load at the torso centre of mass (mass)
    # optional: inverse kinematics from markers instead of a coordinates file
    markers = "data:opensim-gait2392/subject01_walk1.trc"
    setup_inverse_kinematics = "data:opensim-gait2392/subject01_Setup_IK.xml"
    marker_gap_fill = 0      # frames of marker dropout filled (cubic); longer gaps are an error
    # optional: external loads built from a GRF file (OpenCap layout) instead of an XML
    grf = "data:opencap-dropjump/DJ1_grf.mot"
    grf_bodies = {ground_force_calcn_r = "calcn_r", ground_force_calcn_l = "calcn_l"}
    # actuators = "generate": residuals on the pelvis, reserves on every other coordinate
    # time = "first_contact": the first ground contact of the summed vertical GRF (a landing)

    [scale]                  # optional: scale a generic model first (its result replaces model)
    setup = "data:opensim-gait2392/subject01_Setup_Scale.xml"
    generic_model = "data:opensim-gait2392/gait2392_millard2012muscle.osim"
    marker_set = "data:opensim-gait2392/gait2392_Scale_MarkerSet.xml"
    static_markers = "data:opensim-gait2392/subject01_static.trc"
    mass_kg = 72.6

Relative paths are relative to the study file. Unknown keys are an error.
"""
from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from .data import fetch, registry
from .errors import InputError

MSK_KEYS = {"model", "coordinates", "external_loads", "actuators", "setup_static_optimization",
            "setup_joint_reaction", "time", "body", "joints", "so", "activation_exponent", "lowpass_hz",
            "load_carriage_bw", "markers", "setup_inverse_kinematics", "marker_gap_fill", "grf", "grf_bodies", "setup_cmc"}
SCALE_KEYS = {"setup", "generic_model", "marker_set", "static_markers", "mass_kg"}


@dataclass(frozen=True)
class ScaleStep:
    setup: Path
    generic_model: Path
    marker_set: Path
    static_markers: Path
    mass_kg: float | None = None


@dataclass(frozen=True)
class MskStudy:
    model: Path | None
    coordinates: Path | None
    external_loads: Path | None
    actuators: tuple[Path, ...]
    setup_joint_reaction: Path
    time: tuple[float, float]
    setup_static_optimization: Path | None = None
    setup_cmc: Path | None = None
    body: str = "tibia_r"
    joints: tuple[tuple[str, str], ...] = (("knee_r", "child"), ("ankle_r", "parent"))
    so: str = "fast"
    activation_exponent: float = 2.0
    lowpass_hz: float = 6.0
    load_carriage_bw: float = 0.0
    markers: Path | None = None
    setup_inverse_kinematics: Path | None = None
    marker_gap_fill: int = 0
    scale: ScaleStep | None = None
    grf: Path | None = None
    grf_bodies: tuple[tuple[str, str], ...] = ()
    generate_actuators: bool = False
    window: str = ""  # "first_contact": time found from the GRF
    source: str = field(default="")


def _resolve(value: str, base: Path, key: str, study: Path, table: str = "msk") -> Path:
    if not isinstance(value, str):
        raise InputError(f"{study}: [{table}] {key} must be a path string, got {value!r}")
    if value.startswith("data:"):
        name = value[5:]
        if name not in registry():
            raise InputError(f"{study}: [{table}] {key} = '{value}': not in the data registry")
        return fetch(name)
    p = (base / value).resolve()
    if not p.exists():
        raise InputError(f"{study}: [{table}] {key} = '{value}': file not found ({p})")
    return p


def load_msk_study(path: str | Path) -> MskStudy:
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise InputError(f"{path}: not a readable TOML study ({exc})") from None
    if "msk" not in doc:
        raise InputError(f"{path}: no [msk] table")
    m = doc["msk"]
    unknown = set(m) - MSK_KEYS
    if unknown:
        raise InputError(f"{path}: [msk] unknown key(s) {', '.join(sorted(unknown))} "
                         f"(allowed: {', '.join(sorted(MSK_KEYS))})")
    for key in ("actuators", "setup_joint_reaction", "time"):
        if key not in m:
            raise InputError(f"{path}: [msk] {key} missing")
    if ("external_loads" in m) == ("grf" in m):
        raise InputError(f"{path}: [msk] give exactly one of external_loads (an OpenSim XML) or grf + grf_bodies")
    if "grf" in m and not (isinstance(m.get("grf_bodies"), dict) and m["grf_bodies"]):
        raise InputError(f"{path}: [msk] grf needs grf_bodies = {{column prefix = body}}")
    if "model" not in m and "scale" not in doc:
        raise InputError(f"{path}: [msk] model missing (or give a [scale] table)")
    if "coordinates" not in m and "markers" not in m:
        raise InputError(f"{path}: [msk] coordinates missing (or give markers + setup_inverse_kinematics)")
    if "model" in m and "scale" in doc:
        raise InputError(f"{path}: [msk] model and a [scale] table both given; the scaled model is the model")
    if "coordinates" in m and "markers" in m:
        raise InputError(f"{path}: [msk] coordinates and markers both given; IK of the markers gives the coordinates")
    if "markers" in m and "setup_inverse_kinematics" not in m:
        raise InputError(f"{path}: [msk] markers needs setup_inverse_kinematics (the IK tasks and weights)")
    base = path.parent
    t = m["time"]
    window = ""
    if t == "first_contact":
        if "grf" not in m:
            raise InputError(f"{path}: [msk] time = 'first_contact' needs grf (the contact is found from it)")
        window, t = t, [0.0, 1.0]  # found when the study runs
    elif not (isinstance(t, list) and len(t) == 2 and t[1] > t[0]):
        raise InputError(f"{path}: [msk] time must be [start, end] with end > start or 'first_contact', got {t!r}")
    acts = m["actuators"]
    generate = acts == "generate"
    if not generate and not isinstance(acts, list):
        raise InputError(f"{path}: [msk] actuators must be a list of ForceSet files or 'generate', got {acts!r}")
    so = m.get("so", "fast")
    if so not in ("fast", "opensim", "cmc"):
        raise InputError(f"{path}: [msk] so = '{so}': expected 'fast', 'opensim' or 'cmc'")
    if so == "cmc" and "setup_cmc" not in m:
        raise InputError(f"{path}: [msk] so = 'cmc' needs setup_cmc (tasks and control constraints)")
    if so == "opensim" and "setup_static_optimization" not in m:
        raise InputError(f"{path}: [msk] so = 'opensim' needs setup_static_optimization")
    scale = None
    if "scale" in doc:
        sc = doc["scale"]
        unknown = set(sc) - SCALE_KEYS
        missing = SCALE_KEYS - {"mass_kg"} - set(sc)
        if unknown or missing:
            raise InputError(f"{path}: [scale] unknown key(s) {', '.join(sorted(unknown)) or '-'}, missing "
                             f"{', '.join(sorted(missing)) or '-'} (allowed: {', '.join(sorted(SCALE_KEYS))})")
        scale = ScaleStep(*(_resolve(sc[k], base, k, path, "scale")
                            for k in ("setup", "generic_model", "marker_set", "static_markers")),
                          mass_kg=float(sc["mass_kg"]) if "mass_kg" in sc else None)

    def opt(key):
        return _resolve(m[key], base, key, path) if key in m else None

    return MskStudy(
        model=opt("model"),
        coordinates=opt("coordinates"),
        setup_cmc=opt("setup_cmc"), markers=opt("markers"), setup_inverse_kinematics=opt("setup_inverse_kinematics"),
        marker_gap_fill=int(m.get("marker_gap_fill", 0)), scale=scale,
        external_loads=opt("external_loads"), grf=opt("grf"),
        grf_bodies=tuple((str(k), str(v)) for k, v in m.get("grf_bodies", {}).items()),
        generate_actuators=generate, window=window,
        actuators=() if generate else tuple(_resolve(a, base, "actuators", path) for a in acts),
        setup_joint_reaction=_resolve(m["setup_joint_reaction"], base, "setup_joint_reaction", path),
        setup_static_optimization=(_resolve(m["setup_static_optimization"], base, "setup_static_optimization", path)
                                   if "setup_static_optimization" in m else None),
        time=(float(t[0]), float(t[1])), body=m.get("body", "tibia_r"),
        joints=tuple((str(j), str(s)) for j, s in m.get("joints", [["knee_r", "child"], ["ankle_r", "parent"]])),
        so=so, activation_exponent=float(m.get("activation_exponent", 2.0)),
        lowpass_hz=float(m.get("lowpass_hz", 6.0)), load_carriage_bw=float(m.get("load_carriage_bw", 0.0)),
        source=str(path))


def run_msk_study(study: MskStudy, out: Path, progress=print) -> Path:
    """SO + JRA + load history of ``study.body``, written to ``out/loads`` with a
    plot; atomic like the demo (a temporary folder renamed at the end)."""
    import json

    import numpy as np

    from .msk import opensim_run as osr
    from .msk.bone_loads import bone_load_history
    from .outdir import atomic_output_dir

    out = Path(out).resolve()
    with atomic_output_dir(out) as tmp:
        work = tmp / "work"
        work.mkdir()
        osr.redirect_log(work / "opensim.log")
        summary_extra = {}
        model = study.model
        if study.scale is not None:
            from .msk.kinematics import run_scale
            progress("scaling the generic model to the static trial")
            sc = study.scale
            model = run_scale(sc.setup, sc.generic_model, sc.marker_set, sc.static_markers, tmp / "scale",
                              mass_kg=sc.mass_kg)
        t0, t1 = study.time
        external_loads, actuators = study.external_loads, study.actuators
        if study.grf is not None:
            from .msk.events import contact_events
            from .msk.setup_files import write_external_loads
            from .msk.storage import read_storage
            external_loads = write_external_loads(work / "external_loads.xml", study.grf, dict(study.grf_bodies))
            g = read_storage(study.grf)
            fy = sum(g.column(f"{prefix}_vy") for prefix, _ in study.grf_bodies)
            summary_extra["peak_vertical_grf_BW"] = None  # filled once the body weight is known
            if study.window == "first_contact":
                on, off = contact_events(g.time, fy, source=str(study.grf))
                if len(off) == 0 or (len(on) and off[0] < on[0]):
                    # the trial starts in contact: the contact is from the first sample
                    on = np.r_[g.time[0], on]
                if len(off) == 0:
                    raise InputError(f"{study.grf}: no end of the first ground contact found")
                t0, t1 = float(on[0]), float(off[off > on[0]][0])
                progress(f"first contact {t0:.3f}-{t1:.3f} s (summed vertical GRF > 20 N)")
            summary_extra["window_s"] = [t0, t1]
        if study.generate_actuators:
            from .msk.setup_files import write_reserve_actuators
            actuators = (write_reserve_actuators(work / "reserve_actuators.xml", model),)
        coordinates = study.coordinates
        if study.markers is not None:
            from .msk.kinematics import ik_marker_weights, marker_residuals, run_inverse_kinematics
            from .msk.trc import read_trc
            mk = read_trc(study.markers, fill_gaps=study.marker_gap_fill)
            # IK a little beyond the window: the coordinate filter and splines need the margin
            a, b = max(mk.time[0], t0 - 0.1), min(mk.time[-1], t1 + 0.1)
            coordinates = run_inverse_kinematics(study.setup_inverse_kinematics, model, study.markers, a, b,
                                                 tmp / "ik", fill_gaps=study.marker_gap_fill, progress=progress)
            r = marker_residuals(model, study.markers, coordinates, ik_marker_weights(study.setup_inverse_kinematics))
            summary_extra["ik_marker_rms_mm"] = {"mean": float(r.rms.mean() * 1e3), "max": float(r.rms.max() * 1e3),
                                                 "weighted_mean": float(r.weighted_rms.mean() * 1e3),
                                                 "worst_marker_mm": float(r.max.max() * 1e3)}
        osr.check_names(osr.load_model(model), bodies=[study.body], joints=[j for j, _ in study.joints],
                        source=f"{study.source}: model {model.name}")
        if study.load_carriage_bw > 0:
            from .msk.load_carriage import add_carried_load
            model = add_carried_load(model, work / "model_with_load.osim", study.load_carriage_bw, mode="mass")
        lh = bone_load_history(model, coordinates, external_loads, actuators, t0, t1, work,
                               jr_setup=study.setup_joint_reaction, so_setup=study.setup_static_optimization,
                               cmc_setup=study.setup_cmc,
                               so_method=study.so, activation_exponent=study.activation_exponent,
                               body=study.body, joints=study.joints, lowpass_hz=study.lowpass_hz,
                               progress=progress)
        lh.save(tmp / "loads")
        from .report import figure_reactions
        t = lh.time
        figure_reactions(tmp / "loads" / "load_history.png", lh,
                         {"right_heel_strike_s": t[0], "next_right_heel_strike_s": t[-1]})
        res = lh.free_body_residual()
        from .msk.loads import segment_mass_check
        warn = segment_mass_check(lh.body, lh.mass, lh.body_weight / 9.80665)
        if warn:
            progress(f"warning: {warn}")
            summary_extra["warnings"] = [warn]
        if study.grf is not None:
            keep = (g.time >= t0 - 1e-9) & (g.time <= t1 + 1e-9)
            summary_extra["peak_vertical_grf_BW"] = float(fy[keep].max() / lh.body_weight)
            summary_extra["peak_vertical_grf_time_s"] = float(g.time[keep][np.argmax(fy[keep])])
        summary = {"body": lh.body, "frames": int(len(t)),
                   "peak_joint_reactions_BW": {j: float(np.linalg.norm(lh.joint_force[k], axis=1).max()
                                                    / lh.body_weight) for k, j in enumerate(lh.joint_names)},
                   "free_body_residual_max_BW": float(np.linalg.norm(res[:, :3], axis=1).max() / lh.body_weight),
                   "study": study.source, **summary_extra}
        (tmp / "loads" / "summary.json").write_text(json.dumps(summary, indent=1))
    return out
