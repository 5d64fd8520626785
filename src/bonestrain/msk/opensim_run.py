"""OpenSim tool runs (ID, SO, JRA) from Python, with absolute paths and the
pitfalls of the gait2392 example handled (docs/architecture.md, costs and pitfalls).

OpenSim writes ``opensim.log`` into the current directory lazily, and while it
loads a model the current directory is the model's folder; the shared data is
read-only, so :func:`redirect_log` sends the log into the run's output folder
before anything is loaded.
"""
from __future__ import annotations

import functools
import os
import time
from pathlib import Path

import numpy as np

from ..core.errors import InputError, ModelError
from ..core.outdir import working_dir
from .storage import Storage, read_storage, write_storage

from ..core.log import get_logger

_log = get_logger(__name__)


_SINK = {"redirected": False}


def _osim():
    import opensim  # imported lazily: the FE side never needs it
    if not _SINK["redirected"]:
        # OpenSim opens opensim.log lazily in the current directory (the model's
        # folder while it loads: a user's read-only data): no file sink until a
        # run names one (redirect_log); library users and scripts included
        opensim.Logger.removeFileSink()
        _SINK["redirected"] = True
    return opensim


def redirect_log(log_path: str | Path | None) -> None:
    """Stop OpenSim writing ``opensim.log`` in the cwd; log to ``log_path`` instead."""
    osim = _osim()
    osim.Logger.removeFileSink()
    _SINK["redirected"] = True
    if log_path is not None:
        Path(log_path).parent.mkdir(parents=True, exist_ok=True)
        osim.Logger.addFileSink(str(log_path))
    osim.Logger.setLevelString("warn")


def load_model(model_path: str | Path, geometry_dir: str | Path | None = None):
    """Load an .osim model (geometry folder added to the search path if given)."""
    osim = _osim()
    model_path = Path(model_path)
    if not model_path.is_file():
        raise InputError(f"{model_path}: model file not found")
    check_model_xml(model_path)
    if geometry_dir is not None:
        osim.ModelVisualizer.addDirToGeometrySearchPaths(str(geometry_dir))
    try:
        model = osim.Model(str(model_path))
        model.initSystem()
    except RuntimeError as exc:  # SimTK/OpenSim exceptions: one line naming the file
        raise InputError(f"{model_path}: OpenSim cannot build this model: {opensim_message(exc)}") from None
    return model


def check_model_xml(path: Path) -> None:
    """The model file is well-formed XML holding an OpenSim <Model> (an
    .osim that is not XML or is cut short otherwise surfaces as a Simbody
    exception naming neither the line nor the problem)."""
    import xml.etree.ElementTree as ET
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise InputError(f"{path}: not a readable OpenSim model (XML error: {exc}); "
                         "a file cut short, or not an .osim") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read the model file ({exc.strerror or exc})") from None
    if root.tag != "OpenSimDocument" or root.find("Model") is None:
        raise InputError(f"{path}: not an OpenSim model (root <{root.tag}>, expected <OpenSimDocument> "
                         "holding a <Model>)")


def opensim_message(exc: BaseException) -> str:
    """The informative part of an OpenSim/SimTK exception, on one line:
    'std::exception in ...: SimTK Exception thrown at X.cpp:123: Error detected
    by ...: <the message>' -> '<the message>'."""
    text = " ".join(str(exc).split())
    for marker in ("Error detected by Simbody method", "SimTK Exception thrown at"):
        if marker in text:
            text = text.split(marker, 1)[1].split(": ", 1)[-1]
    if text.startswith("std::exception in"):
        text = text.split("': ", 1)[-1]
    return text[:400]


def run_inverse_dynamics(model_path, coordinates_path, external_loads_path, t0, t1,
                         out_dir, *, lowpass_hz: float = 6.0, geometry_dir=None) -> Storage:
    """OpenSim InverseDynamicsTool, muscles excluded (as the gait2392 setup).

    ``lowpass_hz`` is the cut-off of OpenSim's own IIR low-pass of the
    coordinates (``Storage::lowpassIIR``); 6 Hz as in the gait2392 setup and as
    seed 001 filters markers.
    """
    osim = _osim()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    model = load_model(model_path, geometry_dir)
    tool = osim.InverseDynamicsTool()
    tool.setModel(model)
    tool.setCoordinatesFileName(str(Path(coordinates_path).resolve()))
    tool.setExternalLoadsFileName(str(Path(external_loads_path).resolve()))
    tool.setLowpassCutoffFrequency(lowpass_hz)
    tool.setStartTime(t0)
    tool.setEndTime(t1)
    excl = osim.ArrayStr()
    excl.append("muscles")
    tool.setExcludedForces(excl)
    tool.setResultsDir(str(out_dir.resolve()))
    tool.setOutputGenForceFileName("inverse_dynamics.sto")
    with working_dir(out_dir):
        if not tool.run():
            raise InputError(f"{coordinates_path}: OpenSim inverse dynamics failed")
    return read_storage(out_dir / "inverse_dynamics.sto")


def _analyze_tool(setup_xml, model_path, coordinates_path, external_loads_path,
                  force_set_files, t0, t1, out_dir, lowpass_hz, name):
    """An AnalyzeTool from a setup XML (building one from scratch in Python fails
    with 'states not specified'), with every path made absolute."""
    osim = _osim()
    tool = osim.AnalyzeTool(str(setup_xml), False)
    _set_model_and_forces(tool, name, model_path, force_set_files)
    tool.setCoordinatesFileName(str(Path(coordinates_path).resolve()))
    tool.setExternalLoadsFileName(str(Path(external_loads_path).resolve()))
    tool.setLowpassCutoffFrequency(lowpass_hz)
    tool.setStatesFileName("")
    tool.setInitialTime(t0)
    tool.setFinalTime(t1)
    tool.setResultsDir(str(Path(out_dir).resolve()))
    return tool


def _set_model_and_forces(tool, name, model_path, force_set_files) -> None:
    """Name, absolute model path and force-set files (appended to the model's
    forces) of an AnalyzeTool or CMCTool."""
    osim = _osim()
    tool.setName(name)
    tool.setModelFilename(str(Path(model_path).resolve()))
    fs = osim.ArrayStr()
    for f in force_set_files:
        fs.append(str(Path(f).resolve()))
    tool.setForceSetFiles(fs)
    tool.setReplaceForceSet(False)


def _only_analysis(tool, class_name: str, setup_xml):
    """The setup's analysis of ``class_name`` (down-cast), with every other
    analysis of the setup switched off."""
    osim = _osim()
    analyses = tool.getAnalysisSet()
    found = None
    for i in range(analyses.getSize()):
        a = analyses.get(i)
        if a.getConcreteClassName() == class_name and found is None:
            found = getattr(osim, class_name).safeDownCast(a)
        else:
            a.setOn(False)
    if found is None:
        raise InputError(f"{setup_xml}: no {class_name} analysis in the setup file")
    return found


def _run_from_written_setup(tool, out_dir: Path, name: str, source) -> None:
    """Write the resolved setup next to the results (it reproduces the run exactly,
    as OpenSim's own setup files do), load it with its model, and run it."""
    osim = _osim()
    setup = out_dir / f"setup_{name}.xml"
    tool.printToXML(str(setup))
    with working_dir(out_dir):
        runner = osim.AnalyzeTool(str(setup), True)
        ok = runner.run()
    if not ok:
        raise InputError(f"{source}: OpenSim {name} failed (setup {setup})")


def run_static_optimization(setup_xml, model_path, coordinates_path, external_loads_path,
                            force_set_files, t0, t1, out_dir, *, lowpass_hz: float = 6.0,
                            activation_exponent: float = 2.0) -> Storage:
    """OpenSim's StaticOptimization (min sum a^p, p = 2, muscle physiology on).

    Returns the actuator forces (muscles in N, reserve/residual actuators in
    their own units) per frame.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    tool = _analyze_tool(setup_xml, model_path, coordinates_path, external_loads_path,
                         force_set_files, t0, t1, out_dir, lowpass_hz, "so")
    so = _only_analysis(tool, "StaticOptimization", setup_xml)
    so.setStartTime(t0)
    so.setEndTime(t1)
    so.setStepInterval(1)
    so.setActivationExponent(activation_exponent)
    so.setUseModelForceSet(True)
    start = time.perf_counter()
    _run_from_written_setup(tool, out_dir, "static_optimization", coordinates_path)
    _log.info(f"static optimisation {time.perf_counter() - start:.1f} s")
    return read_storage(out_dir / "so_StaticOptimization_force.sto")


def run_joint_reaction(setup_xml, model_path, coordinates_path, external_loads_path,
                       force_set_files, forces_file, joints, t0, t1, out_dir, *,
                       lowpass_hz: float = 6.0) -> Storage:
    """OpenSim JointReaction analysis for ``joints``: a list of
    (joint name, 'child'|'parent' body on which, frame expressed in).

    OpenSim reports the force and moment that the *other* body of the joint
    applies, through the joint, on the named body, at the joint frame origin on
    that body, expressed in the named frame; muscle forces are not included.
    """
    osim = _osim()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    tool = _analyze_tool(setup_xml, model_path, coordinates_path, external_loads_path,
                         force_set_files, t0, t1, out_dir, lowpass_hz, "jr")
    jr = _only_analysis(tool, "JointReaction", setup_xml)
    names, on, frames = osim.ArrayStr(), osim.ArrayStr(), osim.ArrayStr()
    for j, body, frame in joints:
        names.append(j)
        on.append(body)
        frames.append(frame)
    jr.setJointNames(names)
    jr.setOnBody(on)
    jr.setInFrame(frames)
    jr.setForcesFileName(str(Path(forces_file).resolve()))
    jr.setStartTime(t0)
    jr.setEndTime(t1)
    jr.setStepInterval(1)
    _run_from_written_setup(tool, out_dir, "joint_reaction", forces_file)
    return read_storage(out_dir / "jr_JointReaction_ReactionLoads.sto")


def coordinate_splines(model, coordinates_path, lowpass_hz: float = 6.0):
    """Coordinates as the OpenSim tools see them: radians, padded, OpenSim's IIR
    low-pass, then quintic GCV splines (Woltring 1986) for values and derivatives.
    Returns (the processed osim.Storage, the osim.GCVSplineSet)."""
    osim = _osim()
    sto = osim.Storage(str(coordinates_path))
    if sto.isInDegrees():
        model.getSimbodyEngine().convertDegreesToRadians(sto)
    sto.pad(sto.getSize() // 2)
    if lowpass_hz > 0:
        sto.lowpassIIR(lowpass_hz)
    return sto, osim.GCVSplineSet(5, sto)


def analysis_times(coordinates_path, t0: float, t1: float, lowpass_hz: float = 6.0):
    """The frames at which OpenSim's analyses (SO, JRA) evaluate a coordinates
    file over [t0, t1]: its storage padded and low-passed as the tools do
    (``lowpassIIR`` resamples a non-uniform time column, e.g. IK of a TRC whose
    times are rounded to 1 ms, so the times can differ from the file's), from
    the last sample at or before t0."""
    osim = _osim()
    sto = osim.Storage(str(coordinates_path))
    sto.pad(sto.getSize() // 2)
    if lowpass_hz > 0:
        sto.lowpassIIR(lowpass_hz)
    return storage_analysis_times(sto, t0, t1)


def storage_analysis_times(sto, t0: float, t1: float):
    """:func:`analysis_times` of a storage already padded and low-passed as the
    tools do (e.g. the one :func:`coordinate_splines` returns: its units do not
    move the times)."""
    tt = np.array([sto.getStateVector(k).getTime() for k in range(sto.getSize())])
    first = tt[tt <= t0 + 1e-9].max() if (tt <= t0 + 1e-9).any() else tt[0]
    return tt[(tt >= first - 1e-9) & (tt <= t1 + 1e-9)]


def check_names(model, *, bodies=(), muscles=(), joints=(), source="model") -> None:
    """Raise ModelError naming the first body/muscle/joint the model lacks."""
    for kind, names, getter in (("body", bodies, model.getBodySet()),
                                ("muscle", muscles, model.getMuscles()),
                                ("joint", joints, model.getJointSet())):
        have = {getter.get(i).getName() for i in range(getter.getSize())}
        for n in names:
            if n not in have:
                raise ModelError(f"{source}: {kind} '{n}' is not in the model "
                                 f"({len(have)} {kind}s, e.g. {', '.join(sorted(have)[:5])})")


# Note (derivative components): bonestrain passes them to OpenSim's
# Function.calcDerivative as plain Python lists, never as osim.StdVectorInt:
# once ezc3d (another SWIG module) has used its own std::vector<int>, SWIG
# rejects OpenSim's StdVectorInt objects ("argument 2 of type std::vector<int>"),
# while lists still convert. The test suite runs the C3D tests before the
# OpenSim ones in one process, which is how this was found.


def coordinate_couplers(model):
    """The model's enabled CoordinateCouplerConstraints as (dependent coordinate,
    function, independent coordinates). Motion files from IK carry only the
    independent coordinates (OpenCap's knee_angle_r, not the patella's
    knee_angle_r_beta); a state set from such a file must have its dependents
    computed, or the patella sits at its default pose."""
    osim = _osim()
    out = []
    cset, coords = model.getConstraintSet(), model.getCoordinateSet()
    for i in range(cset.getSize()):
        c = osim.CoordinateCouplerConstraint.safeDownCast(cset.get(i))
        if c is None or not c.get_isEnforced():
            continue
        names = c.getIndependentCoordinateNames()
        indep = [coords.get(names.get(k)) for k in range(names.getSize())]
        out.append((coords.get(c.getDependentCoordinateName()), c.getFunction(), indep))
    return out


def apply_couplers(state, couplers, *, speeds: bool = True) -> None:
    """Set each coupled (dependent) coordinate from its independents:
    q_d = f(q_i) and, with ``speeds``, u_d = sum_i df/dq_i u_i."""
    osim = _osim()
    for dep, fn, indep in couplers:
        x = osim.Vector(len(indep), 0.0)
        for k, c in enumerate(indep):
            x.set(k, c.getValue(state))
        dep.setValue(state, fn.calcValue(x), False)
        if speeds:
            u = 0.0
            for k, c in enumerate(indep):
                u += fn.calcDerivative([k], x) * c.getSpeedValue(state)
            dep.setSpeedValue(state, u)


def run_cmc(setup_xml, model_path, coordinates_path, external_loads_path, force_set_files, t0: float, t1: float,
            out_dir, *, lowpass_hz: float = 6.0, resample_hz: float = 200.0) -> tuple[Path, Path]:
    """OpenSim's Computed Muscle Control (Thelen & Anderson 2006): forward
    dynamics of the musculoskeletal model, muscle excitations found every
    ``cmc_time_window`` by a static-optimisation-like problem that makes the
    model track the desired kinematics through PD feedback; the closed-loop,
    activation-dynamics-aware counterpart of SO and of LifeMOD's PID muscles
    (seeds 000, 001). The setup supplies tasks, control constraints and
    settings (files it names relative to itself are resolved there); the
    model, kinematics, loads and window are ours. Every analysis records every
    integration step. Returns (actuator forces .sto, CMC kinematics .sto)."""
    osim = _osim()
    setup_xml = Path(setup_xml).resolve()
    out_dir = Path(out_dir).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    tool = osim.CMCTool(str(setup_xml), False)
    _set_model_and_forces(tool, "cmc", model_path, force_set_files)
    tool.setResultsDir(str(out_dir))
    tool.setInitialTime(t0)
    tool.setFinalTime(t1)
    tool.setDesiredKinematicsFileName(str(Path(coordinates_path).resolve()))
    tool.setLowpassCutoffFrequency(lowpass_hz)
    tool.setExternalLoadsFileName(str(Path(external_loads_path).resolve()))
    for getter, setter in (("getTaskSetFileName", "setTaskSetFileName"),
                           ("getConstraintsFileName", "setConstraintsFileName")):
        name = getattr(tool, getter)().strip()
        if name:
            p = (setup_xml.parent / name).resolve()
            if not p.is_file():
                raise InputError(f"{setup_xml}: CMC names '{name}', not found beside the setup")
            getattr(tool, setter)(str(p))
    analyses = tool.getAnalysisSet()
    for i in range(analyses.getSize()):
        analyses.get(i).setStepInterval(1)
    setup = out_dir / "setup_cmc.xml"
    tool.printToXML(str(setup))
    start = time.perf_counter()
    with working_dir(out_dir):
        ok = osim.CMCTool(str(setup), True).run()
    if not ok:
        raise InputError(f"{coordinates_path}: OpenSim CMC failed (setup {setup})")
    _log.info(f"computed muscle control {t0:.3f}-{t1:.3f} s: {time.perf_counter() - start:.1f} s")
    # CMC records at every integration step: irregular, down to 1e-6 s apart
    # and repeated at control-window boundaries, which the splines of the later
    # analyses turn into spikes of acceleration. Its kinematics and forces are
    # resampled onto a uniform grid of ``resample_hz`` (linear interpolation
    # between steps of at most the integrator's step, here < 1 ms).
    q = read_storage(out_dir / "cmc_Kinematics_q.sto")
    f = read_storage(out_dir / "cmc_Actuation_force.sto")
    grid = np.arange(np.ceil(q.time[0] * resample_hz), np.floor(q.time[-1] * resample_hz) + 1) / resample_hz

    def on_grid(sto):
        keep = np.r_[np.diff(sto.time) > 1e-9, True]  # the last of each repeated time
        return np.column_stack([np.interp(grid, sto.time[keep], c) for c in sto.data[keep].T])
    forces = write_storage(out_dir / "cmc_forces.sto", grid, on_grid(f), f.labels, name="cmc_forces")
    kin = write_storage(out_dir / "cmc_coordinates.sto", grid, on_grid(q), q.labels, name="cmc_coordinates",
                        in_degrees=q.in_degrees)
    return forces, kin


def _connected_model(model_path):
    """The model at ``model_path`` with its sockets connected (no system built:
    enough to read its topology and properties)."""
    osim = _osim()
    model_path = Path(model_path)
    if not model_path.is_file():
        raise InputError(f"{model_path}: model file not found")
    model = osim.Model(str(model_path))
    model.finalizeConnections()
    return model


def joint_topology(model_path) -> list[tuple[str, str, str]]:
    """(joint, parent body, child body) of every joint of a model, the frames
    reduced to the bodies they are fixed to (PhysicalOffsetFrames of OpenSim 4)."""
    model = _connected_model(model_path)
    js = model.getJointSet()
    out = []
    for i in range(js.getSize()):
        j = js.get(i)
        out.append((j.getName(), j.getParentFrame().findBaseFrame().getName(),
                    j.getChildFrame().findBaseFrame().getName()))
    return out


def default_joints(model_path, body: str) -> tuple[tuple[str, str], tuple[str, str]]:
    """((proximal joint, 'child'), (distal joint, 'parent')) of ``body``, as
    ``bone_load_history``'s ``joints`` wants them: the joint whose child frame
    is on the body, and the joint whose parent frame is on it (gait2392
    tibia_r: knee_r, ankle_r; OpenCap's tibia_r: walker_knee_r, ankle_r: the
    patellofemoral joint hangs off the femur). ModelError naming the body (and
    the candidates) when the body is missing, is the child of no joint (ground,
    or not in the tree), has no distal joint, or has several (name one)."""
    topo = joint_topology(model_path)
    bodies = {p for _, p, _ in topo} | {c for _, _, c in topo}
    if body not in bodies:
        raise ModelError(f"{model_path}: body '{body}' is in no joint of the model "
                         f"({len(bodies)} bodies, e.g. {', '.join(sorted(bodies)[:6])})")
    prox = [j for j, _, c in topo if c == body]
    dist = [(j, c) for j, p, c in topo if p == body]
    if len(prox) != 1:
        raise ModelError(f"{model_path}: body '{body}' is the child of {len(prox)} joints "
                         f"({', '.join(prox) or 'none'}); expected exactly one proximal joint")
    if len(dist) != 1:
        what = ", ".join(f"{j} (to {c})" for j, c in dist) or "none"
        raise ModelError(f"{model_path}: body '{body}' is the parent of {len(dist)} joints ({what}); "
                         "name the joints explicitly, e.g. joints = [[proximal, 'child'], [distal, 'parent']]")
    return (prox[0], "child"), (dist[0][0], "parent")


def parent_body_scale(model_path, joint: str) -> tuple[str, float | None]:
    """(parent body of ``joint``, the mean scale factor of that body's first
    attached mesh, or None without one): how far ScaleTool scaled the body
    (gait2392's femur of a scaled subject). DecomposeCF scales the knee's
    intercondylar distance by it (msk.knee_contact.INTERCONDYLAR_M).
    Kept per model file (path, size, mtime) and joint: a run asks twice (the
    knee-contact stage and the FE's condylar loads), and each asking loaded
    the model (0.5 s)."""
    try:
        st = os.stat(model_path)
        stamp = (st.st_size, st.st_mtime_ns)
    except OSError:  # not there: the model's loading says so (an exception is never kept)
        stamp = (0, 0)
    return _parent_body_scale(os.fspath(model_path), *stamp, joint)


@functools.lru_cache(maxsize=8)
def _parent_body_scale(model_path: str, _size: int, _mtime_ns: int, joint: str) -> tuple[str, float | None]:
    model = _connected_model(model_path)
    js = model.getJointSet()
    if not js.contains(joint):
        raise ModelError(f"{model_path}: no joint '{joint}'")
    body = model.getBodySet().get(js.get(joint).getParentFrame().findBaseFrame().getName())
    if body.getPropertyByName("attached_geometry").size() == 0:
        return body.getName(), None
    sf = body.get_attached_geometry(0).get_scale_factors()
    return body.getName(), float(np.mean([sf.get(0), sf.get(1), sf.get(2)]))
