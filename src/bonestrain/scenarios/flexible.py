"""Drop landing with a flexible tibia (seed 000, issue 11 item 1): the bone as a
free Craig-Bampton body in its moving (floating) frame, driven by the load
history; dynamic vs quasi-static site strains.

Floating frame of reference (Shabana 1997, Nonlinear Dyn 12:343; Wasfy & Noor
2003): the bone's motion is split into the rigid motion of its body frame, taken
from the musculoskeletal model's kinematics (``LoadHistory``: origin
acceleration, angular velocity and acceleration), and a small elastic deformation
u(x, t) in that frame. In the body frame the elastic body obeys

    M u'' + C u' + K u = f_joints(t) + f_muscles(t) + f_inertial(t),

with f_inertial = -M a_rigid(x, t) + M g the weight and d'Alembert loads of the
rigid motion (the 12 inertial unit cases of coupling/loadmodel.py's
"inertia_relief" strategy: a0 - g, alpha, omega omega^T), every load through the
static stage's own unit cases (``fe.lm.unit_loads``, RBE3 couplings over the
plateau, the plafond and the muscle patches) and their coefficients C(t). Nothing
is held: whatever the loads do not balance (OpenSim's residuals, the soft tissue
of the model's shank segment that the FE bone does not carry with
``inertia_mass = "bone"``) accelerates the free body rigidly, and that rigid drift
is removed M-orthogonally (``transient.newmark``'s q_elastic: the deformation is
measured from the mean-axis frame of the bone). Terms of the elastic motion
seen in the rotating frame (Coriolis 2 omega x u', centrifugal stiffening
omega x omega x u) are left out: omega ~ 10-20 rad/s against the first elastic
mode's ~2000 rad/s, a relative size (omega/w1)^2 < 1e-4.

One-way coupling: the bone's deformation does not feed back into the
musculoskeletal dynamics (joint centres, moment arms and the segment's inertia
are the rigid model's). The peak elastic displacement is reported beside the
bone length to justify it (a fraction of a millimetre on a ~0.4 m bone).

Reduction: a Craig-Bampton basis (``fe.craig_bampton``) with RBE2 interfaces at
the knee and ankle joint centres over the articular nodes the load model found
(12 constraint modes) and the fixed-interface modes up to ``modes_cutoff_hz``,
augmented with static correction (residual) vectors of the unit load cases. For
a free body those are the inertia-relief static responses of the unit cases
(MacNeal 1971, Comput Struct 1:581: the residual flexibility of a free body is
its inertia-relief flexibility) - the very unit solutions the static stage has
already computed (``fe.sol.U``). The whole basis is a Ritz basis of the
unconstrained FE model (K and the consistent M of the static stage: the RBE2
interfaces shape the constraint modes, they do not stiffen the bone) and is
orthonormalised as Adams does for MNF bodies. Because each static answer is a
basis vector and the basis holds the rigid-body modes (the constraint modes
do), the reduced body's quasi-static (inertia-relief) answer equals the static
stage's site strains to round-off: the correctness gate of this stage. Without
residual vectors (``residual_vectors = false``) that gate is reported but not
applied (loads away from the interfaces converge slowly in the modes alone:
issue 11 measured 68 % off next to a muscle patch at 60 modes).

Time integration: Newmark average acceleration (``fe.transient``), modal
damping ratio zeta on every mode, time step 1/(20 f_max) of the kept
fixed-interface modes (issue 11); the load coefficients C(t), given at the
trial's frame rate, are interpolated onto that step by a cubic spline (C2, the
frames' values kept: a piecewise-linear load has a slope jump at every frame,
each one a small step in load rate that would ring the modes). The coordinates
of the residual vectors have pseudo-frequencies far above the cut-off; the
trapezoidal rule integrates them unconditionally stably, and for loads varying
below ~50 Hz they respond quasi-statically, which is their purpose. The run
starts from the quasi-static state of the first frame (a start from rest would
apply the first frame's loads as a step and double their strain).
"""
from __future__ import annotations

import csv
import time

import numpy as np

from ..errors import InputError

# seed 000 / issue 11: about 20 steps per period of the highest kept mode
STEPS_PER_PERIOD = 20
# modal damping: cortical bone's loss tangent is ~0.01-0.04 from 1 Hz to 1 kHz
# (Lakes, Katz & Sternstein 1979, J Biomech 12:657), zeta = tan(delta)/2; 0.02 adds
# the soft tissue around the bone in vivo (and is the usual MBS default for a bone)
DEFAULT_DAMPING_RATIO = 0.02
# 2 kHz: > 5x the tibia's first free elastic mode (~341 Hz, issue 11) and > 40x the
# landing's load content (GRF and muscle forces < 50 Hz after filtering)
DEFAULT_CUTOFF_HZ = 2000.0
# the static stage's answer and the reduced body's quasi-static one are the same
# vectors in exact arithmetic; 1e-4 of the peak leaves room for the round-off of
# the orthonormalisation (measured ~1e-9 on DJ1)
QUASI_STATIC_GATE = 1e-4
# a (unit M-norm) Ritz vector keeping less than this fraction of its M-norm after
# orthogonalisation lies in the span of the others: dropped (the static answers
# then lose < 1e-6 of themselves, far inside QUASI_STATIC_GATE)
RITZ_DROP_FRACTION = 1e-6
# results/dynamics.csv rows every ~0.2 ms (5 kHz: > 10 samples per period of the
# first elastic mode); peaks and ratios are taken over every step
CSV_SAMPLE_S = 2e-4


# ---------------------------------------------------------------------------
# reduction
# ---------------------------------------------------------------------------
def joint_spiders(lm, lh):
    """RBE2 interfaces at the proximal and distal joint centres over the
    articular nodes of the load model (plateau, plafond)."""
    from ..fe.constraints import RigidSpider
    d = lm.description
    names = list(lh.joint_names)
    out = []
    for key, nodes in (("proximal_joint", lm.proximal_nodes), ("distal_joint", lm.distal_nodes)):
        j = d[key]
        if nodes is None or len(nodes) < 3:
            raise InputError(f"[dynamics]: the load model has no articular nodes for {j}")
        out.append(RigidSpider(j, np.asarray(lh.joint_point[names.index(j)], float), np.asarray(nodes)))
    return out


def ritz_body(K, M, basis0: np.ndarray, *, n_constraint: int, n_normal: int, interface: dict,
              fixed_interface_hz: np.ndarray, drop: float = RITZ_DROP_FRACTION, K_basis0: np.ndarray | None = None):
    """Orthonormalised reduced body of (K, M) on the span of ``basis0`` (3n, r0):
    M-orthonormalise (dependent vectors dropped), then diagonalise the reduced
    K. Returns a ``CraigBamptonBody`` whose coordinates are the free body's
    M-orthonormal modes (K diagonal, M = I). It is built with no interfaces and
    as "not orthonormalised" (its transform is the identity, which is right:
    there are no Craig-Bampton coordinates to map to), so that ``static``,
    ``transient`` and ``participation_by_group`` (one group per mode) apply and
    the interface methods refuse: the static vectors move the interface
    patches, so no coordinate is a joint centre's motion.
    ``K_basis0``: K @ basis0 when the caller knows it (a static answer's is its
    load: K u = f), saving the sparse product."""
    import scipy.linalg as sla
    from ..fe.craig_bampton import CraigBamptonBody
    # each vector to unit M-norm first (unit moment, force and inertial cases differ by
    # orders of magnitude); exact zeros carry nothing
    # one sparse product with M and one with K (scipy's are single-threaded), the
    # rest small dense algebra and one final basis product
    G0 = basis0.T @ (M @ basis0)
    K0 = basis0.T @ (K @ basis0 if K_basis0 is None else K_basis0)
    norm = np.sqrt(np.clip(np.diag(G0), 0, None))
    nz = norm > 0
    S = np.diag(1 / norm[nz])
    G = S @ G0[np.ix_(nz, nz)] @ S
    g, V = sla.eigh(0.5 * (G + G.T))
    keep = g > drop ** 2
    W = S @ (V[:, keep] / np.sqrt(g[keep]))  # basis0[:, nz] W is M-orthonormal
    Kr = W.T @ K0[np.ix_(nz, nz)] @ W
    lam, Q = sla.eigh(0.5 * (Kr + Kr.T))
    B = basis0[:, nz] @ (W @ Q)
    freqs = np.sqrt(np.clip(lam, 0, None)) / (2 * np.pi)
    body = CraigBamptonBody(B, np.diag(lam), np.eye(len(lam)), freqs, {}, 0, len(lam),
                            np.asarray(fixed_interface_hz), False, None,
                            {"interface_points": interface, "n_constraint_modes": n_constraint,
                             "n_fixed_interface_modes": n_normal})
    return body, int((~nz).sum() + (~keep).sum())


def deforming_cases(unit_loads: np.ndarray, inertial_forces: np.ndarray | None,
                    fraction: float = RITZ_DROP_FRACTION) -> np.ndarray:
    """Mask of the unit cases whose load, balanced by inertia relief's d'Alembert
    forces, is not ~0: a pure rigid-acceleration case (a0 - g, alpha) is fully
    relieved and its static answer is round-off, which normalised would be a
    junk Ritz vector of enormous stiffness."""
    F = np.asarray(unit_loads, float)
    if inertial_forces is None:
        return np.ones(F.shape[1], bool)
    bal = np.linalg.norm(F + np.asarray(inertial_forces), axis=0)
    return bal > fraction * np.maximum(np.linalg.norm(F, axis=0), 1e-300)


def flexible_body(K, M, points, spiders, *, cutoff_hz: float, max_modes: int,
                  static_vectors: np.ndarray | None, static_loads: np.ndarray | None = None,
                  backend=None, progress=None):
    """Craig-Bampton basis (constraint modes + fixed-interface modes <= cutoff,
    at most ``max_modes``) plus ``static_vectors`` (3n, k: the inertia-relief
    answers of the deforming unit cases, ``deforming_cases``), as a Ritz body of
    the unconstrained (K, M). ``static_loads`` (3n, k): K @ static_vectors,
    known without the product for static answers (the balanced load: applied +
    d'Alembert + the determinate support's ~0 reactions). Returns (body, info)."""
    from ..fe.craig_bampton import craig_bampton
    t0 = time.perf_counter()
    cb = craig_bampton(K, M, points, spiders, n_modes=max_modes, orthonormalise=False, backend=backend,
                       progress=progress)
    f_fixed = cb.fixed_interface_frequencies_hz
    n_keep = int(max(1, np.count_nonzero(f_fixed <= cutoff_hz)))
    nb = cb.n_constraint_modes
    cols = [cb.basis[:, :nb + n_keep]]
    if static_vectors is not None:
        cols.append(np.asarray(static_vectors, float))
    K_cols = None
    if static_vectors is not None and static_loads is not None:
        K_cols = np.hstack([K @ cols[0], np.asarray(static_loads, float)])
    body, dropped = ritz_body(K, M, np.hstack(cols), n_constraint=nb, n_normal=n_keep,
                              interface={s.name: s.point for s in spiders},
                              fixed_interface_hz=f_fixed[:n_keep], K_basis0=K_cols)
    info = {"n_constraint_modes": nb, "n_fixed_interface_modes": n_keep,
            "fixed_interface_frequencies_hz": f_fixed[:n_keep].tolist(),
            "fixed_interface_modes_computed": int(len(f_fixed)),
            "highest_computed_fixed_interface_hz": float(f_fixed[-1]) if len(f_fixed) else None,
            "cap_reached": bool(len(f_fixed) and f_fixed[-1] <= cutoff_hz),
            "n_static_vectors": 0 if static_vectors is None else int(static_vectors.shape[1]),
            "n_dependent_dropped": dropped, "n_coordinates": int(len(body.K)),
            "craig_bampton_timings_s": cb.timings, "build_s": time.perf_counter() - t0}
    return body, info


# ---------------------------------------------------------------------------
# loads and time integration
# ---------------------------------------------------------------------------
def time_step(f_max_hz: float, dt_s: float | None = None) -> float:
    """dt_s, or 1/(STEPS_PER_PERIOD f_max) of the highest kept mode."""
    return float(dt_s) if dt_s else 1.0 / (STEPS_PER_PERIOD * f_max_hz)


def interpolate_coefficients(t: np.ndarray, C: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Load coefficients C (k, n_frames) at frame times t onto a uniform grid of
    step dt from t[0] to t[-1]: cubic spline (C2; the frames' values kept)."""
    from scipy.interpolate import CubicSpline
    t = np.asarray(t, float)
    n = int(np.floor((t[-1] - t[0]) / dt + 1e-9)) + 1
    tf = t[0] + dt * np.arange(n)
    if len(t) < 4:
        return tf, np.stack([np.interp(tf, t, c) for c in np.atleast_2d(C)])
    return tf, CubicSpline(t, np.asarray(C, float), axis=1)(tf)


def floating_frame_response(body, F_red: np.ndarray, C_fine: np.ndarray, dt: float, zeta: float, held=()):
    """Elastic response of the free body to f(t) = F_red C(t) (F_red (r, k)
    generalised unit loads), from the quasi-static state of the first step.

    By linearity q = q_s(f0) + q_rest(f - f0) with q_rest from rest: the
    inertia-relief state q_s(f0) with its constant rigid acceleration solves the
    equations under the constant f0 exactly (K R = 0, C R = 0). ``held``:
    interfaces held at zero (a cantilever; the bone holds none). Returns
    (q_elastic (n, r), q_static (n, r), newmark result)."""
    f = (F_red @ C_fine).T  # (n, r)
    q0 = body.static(f[0], held=held)
    res = body.transient(f - f[0], dt, held=held, zeta=zeta)
    return res.q_elastic + q0, res.q_static + q0, res


def principal_history(Gr: np.ndarray, q: np.ndarray, names) -> dict:
    """Per site: principal strains {e_max_principal, e_min_principal, gamma_max}
    over time of the footprint-mean strain Gr q (Gr (6 n_sites, r), q (n, r))."""
    from ..post.sites import strain_measures
    e = (q @ Gr.T).reshape(len(q), len(names), 6).transpose(1, 0, 2)  # (s, t, 6)
    meas = strain_measures(e)
    return {name: {k: v[i] for k, v in meas.items()} for i, name in enumerate(names)}


def peak_ratios(dyn: dict, qs: dict) -> dict:
    """Per site: peak |e_max| and |e_min| dynamic over quasi-static."""
    out = {}
    for s in dyn:
        out[s] = {"e_max_principal": float(dyn[s]["e_max_principal"].max() / max(qs[s]["e_max_principal"].max(),
                                                                                   1e-300)),
                  "e_min_principal": float(dyn[s]["e_min_principal"].min() / min(qs[s]["e_min_principal"].min(),
                                                                                   -1e-300))}
    return out


def quasi_static_difference(body, F_red, C_frames, Gr, names, hist_static) -> dict:
    """Largest difference between the reduced body's quasi-static site strains
    at the frames and the static stage's (µε and relative to the peak)."""
    qs = body.static(F_red @ C_frames).T
    h = principal_history(Gr, qs, names)
    worst_abs, worst_rel = 0.0, 0.0
    for s in names:
        for k in ("e_max_principal", "e_min_principal"):
            a, b = h[s][k], np.asarray(hist_static[s][k])
            d = float(np.abs(a - b).max())
            worst_abs = max(worst_abs, d)
            worst_rel = max(worst_rel, d / max(float(np.abs(b).max()), 1e-300))
    return {"max_abs_ue": worst_abs * 1e6, "max_rel": worst_rel}


def rigid_coordinates(body) -> np.ndarray:
    """Mask of the rigid-body modes of an orthonormalised (diagonal K) body, by
    transient.newmark's own rule (w^2 below 1e-8 of the largest)."""
    from ..fe.transient import RIGID_EIGENVALUE_FRACTION
    lam = np.diag(body.K)
    return lam < RIGID_EIGENVALUE_FRACTION * max(float(np.abs(lam).max()), 1e-300)


def mode_table(body, q: np.ndarray, threshold: float, cutoff_hz: float = np.inf) -> list[dict]:
    """Coordinates of the orthonormalised body: frequency, kind ("rigid";
    "elastic" up to ``cutoff_hz``; "above cut-off": mostly the static vectors'
    local deformation under the coupling patches, integrated quasi-statically)
    and strain-energy share at the amplitudes q (002's > 1 % rule flags)."""
    lam = np.diag(body.K)
    rigid = rigid_coordinates(body)
    # rigid modes carry no strain energy: their w^2 is round-off (x a large rigid
    # amplitude it would swamp the elastic energy), so their amplitudes are zeroed
    q = np.where(rigid, 0.0, np.asarray(q, float))
    p = body.participation_by_group(q)  # one K-orthogonal group per mode: exact shares
    flagged = set(body.flagged_modes(q, threshold))
    return [{"mode": k + 1, "frequency_hz": float(body.frequencies_hz[k]),
             "kind": "rigid" if rigid[k] else ("elastic" if body.frequencies_hz[k] <= cutoff_hz else "above cut-off"),
             "participation": p[f"mode {k + 1}"],
             "flagged": f"mode {k + 1}" in flagged} for k in range(len(lam))]


# ---------------------------------------------------------------------------
# the stage
# ---------------------------------------------------------------------------
def flexible_stage(ctx, fe) -> list[str]:
    """[dynamics] flexible: the Craig-Bampton transient of the bone after the
    static post-processing. Writes results/dynamics.csv, results/modes.csv,
    report/dynamics.png, summary["dynamics"]; returns the output paths."""
    from ..fe.assembly import mass_matrix, stiffness_matrix
    from ..fe.materials import isotropic_D
    st = ctx.study
    dy = st.dynamics
    if st.boundary.strategy != "inertia_relief" or fe.lm.description.get("strategy_name") != "inertia_relief":
        raise InputError(f"{st.source}: [dynamics] flexible = true needs [boundary] strategy = 'inertia_relief' "
                         f"(the free bone in its moving frame), not '{st.boundary.strategy}'")
    ctx.progress.stage = "dynamics"
    say = ctx.progress
    t_all = time.perf_counter()
    mesh, mat, lm, lh, sol = fe.mesh, fe.mat, fe.lm, fe.lh, fe.sol
    # the static stage's K and consistent M (coupling/boundary.solve_load_model)
    t0 = time.perf_counter()
    kept = getattr(sol, "matrices", None)
    if kept is not None and kept[1] is not None:
        K, M = kept  # solved in this run: the very matrices of the unit solutions
    else:  # the unit solutions came from the stage cache
        D = mat.elasticity_matrices() if hasattr(mat, "elasticity_matrices") else isotropic_D(mat.E, mat.nu)
        K = stiffness_matrix(mesh.points, mesh.cells, D)
        M = mass_matrix(mesh.points, mesh.cells, lm.density)
    t_asm = time.perf_counter() - t0
    spiders = joint_spiders(lm, lh)
    deform = deforming_cases(lm.unit_loads, sol.inertial_forces)
    # K U = the balanced load of each case (inertia relief's determinate support
    # reacts ~0): the Ritz stiffness without a sparse product over 200 columns
    balanced = None
    if dy.residual_vectors:
        balanced = lm.unit_loads[:, deform] + sol.inertial_forces[:, deform]
        if getattr(sol, "reactions", None) is not None:
            balanced = balanced + sol.reactions[:, deform]
    body, info = flexible_body(K, M, mesh.points, spiders, cutoff_hz=dy.modes_cutoff_hz, max_modes=dy.max_modes,
                               static_vectors=sol.U[:, deform] if dy.residual_vectors else None,
                               static_loads=balanced, backend=st.run.solver, progress=say)
    info["n_relieved_rigid_cases"] = int((~deform).sum())
    if info["cap_reached"]:
        ctx.warn(f"[dynamics] max_modes = {dy.max_modes}: all computed fixed-interface modes lie below the cut-off "
                 f"({info['highest_computed_fixed_interface_hz']:.0f} Hz <= {dy.modes_cutoff_hz:g} Hz): raise "
                 "max_modes to reach the cut-off")
    gauges = fe.result["gauges"]
    names = list(gauges.names)
    t0 = time.perf_counter()
    Gr = np.asarray(gauges.G @ body.basis)  # (6 s, r) site strains per coordinate
    F_red = body.nodal_load(lm.unit_loads)  # (r, k)
    t_map = time.perf_counter() - t0
    t_build = t_asm + info["build_s"] + t_map
    f_max = float(info["fixed_interface_frequencies_hz"][-1])
    dt = time_step(f_max, dy.dt_s)
    zeta = dy.damping_ratio
    say(f"{len(body.K)} coordinates ({info['n_constraint_modes']} constraint, {info['n_fixed_interface_modes']} "
        f"fixed-interface modes <= {f_max:.0f} Hz, {info['n_static_vectors']} static vectors); "
        f"built in {t_build:.1f} s; dt {dt * 1e6:.1f} us")
    # correctness gate: the reduced body's quasi-static answer = the static stage's
    gate = quasi_static_difference(body, F_red, fe.C, Gr, names, fe.result["hist"])
    if dy.residual_vectors and gate["max_rel"] > QUASI_STATIC_GATE:
        ctx.gate(f"[dynamics]: the reduced body's quasi-static site strains differ from the static stage's by "
                 f"{gate['max_abs_ue']:.3g} µε ({100 * gate['max_rel']:.3g} % of the peak; limit "
                 f"{100 * QUASI_STATIC_GATE:g} %)")
    t0 = time.perf_counter()
    tf, Cf = interpolate_coefficients(lh.time, fe.C, dt)
    q_el, q_qs, res = floating_frame_response(body, F_red, Cf, dt, zeta)
    t_tr = time.perf_counter() - t0
    say(f"{len(tf)} Newmark steps in {t_tr:.1f} s")
    if res.n_rigid_modes != 6:
        ctx.warn(f"[dynamics]: the reduced free body has {res.n_rigid_modes} rigid-body modes (expected 6): "
                 "its elastic/rigid split (transient.RIGID_EIGENVALUE_FRACTION) is doubtful")
    dyn = principal_history(Gr, q_el, names)
    qs = principal_history(Gr, q_qs, names)
    ratios = peak_ratios(dyn, qs)
    filt = filtered(dyn, 1.0 / dt, dy.strain_filter_hz)
    # mode table at the step of the largest elastic strain energy
    energy = np.einsum("ti,ti->t", q_el, q_el * np.diag(body.K)) / 2
    k_peak = int(np.argmax(energy))
    modes = mode_table(body, q_el[k_peak], dy.participation_threshold, dy.modes_cutoff_hz)
    u_peak = (body.basis @ q_el[k_peak]).reshape(-1, 3)
    length = float(np.linalg.norm(lh.joint_point[0] - lh.joint_point[1]))
    t_static = static_solve_seconds(sol.timings)
    summary = dynamics_summary(ctx, fe, dy, info, body, dt, tf, ratios, dyn, qs, filt, modes, k_peak, energy,
                               u_peak, length, gate, t_build, t_tr, t_static, res.n_rigid_modes)
    fe.result["summary"]["dynamics"] = summary
    d = ctx.out
    write_dynamics_csv(d / "results" / "dynamics.csv", tf, dyn, qs, filt, max(1, int(round(CSV_SAMPLE_S / dt))))
    write_modes_csv(d / "results" / "modes.csv", modes)
    outputs = ["results/dynamics.csv", "results/modes.csv"]
    if st.output.report:
        (d / "report").mkdir(exist_ok=True)
        figure_dynamics(d / "report" / "dynamics.png", tf, dyn, qs, filt, fe.result.get("title", ""))
        fe.result.setdefault("extra_html", []).append(report_html(summary))
        outputs.append("report/dynamics.png")
    ctx.timings["dynamics"] = time.perf_counter() - t_all
    r = [min(v["e_max_principal"], 99) for v in ratios.values()]
    say(f"dynamic / quasi-static peak max principal strain {min(r):.3f}-{max(r):.3f} over the sites")
    return outputs


def filtered(dyn: dict, rate_hz: float, fc: float | None) -> dict | None:
    """Seed 000's 4th-order zero-lag Butterworth of the dynamic strains."""
    if not fc:
        return None
    from ..msk.signal import lowpass
    return {s: {k: lowpass(v, rate_hz, fc, 4, name=f"site {s}") for k, v in h.items()} for s, h in dyn.items()}


def static_solve_seconds(timings: dict) -> float | None:
    """The static stage's solve of the same mesh: assembly, mass, factorization, solves."""
    keys = ("assembly_s", "mass_assembly_s", "factorization_s", "solve_all_rhs_s")
    vals = [timings.get(k) for k in keys]
    return float(sum(v for v in vals if v)) if any(vals) else None


def dynamics_summary(ctx, fe, dy, info, body, dt, tf, ratios, dyn, qs, filt, modes, k_peak, energy, u_peak,
                     length, gate, t_build, t_tr, t_static, res_rigid: int) -> dict:
    lh = fe.lh
    bw = lh.body_weight
    elastic = [m for m in modes if m["kind"] == "elastic"]
    sites = {}
    for s in dyn:
        rec = {"peak_e_max_principal_dynamic_ue": float(dyn[s]["e_max_principal"].max() * 1e6),
               "peak_e_max_principal_quasi_static_ue": float(qs[s]["e_max_principal"].max() * 1e6),
               "peak_e_min_principal_dynamic_ue": float(dyn[s]["e_min_principal"].min() * 1e6),
               "peak_e_min_principal_quasi_static_ue": float(qs[s]["e_min_principal"].min() * 1e6),
               "ratio_e_max_principal": ratios[s]["e_max_principal"],
               "ratio_e_min_principal": ratios[s]["e_min_principal"]}
        if filt is not None:
            rec[f"filtered_{dy.strain_filter_hz:g}Hz_peak_e_max_principal_ue"] = float(
                filt[s]["e_max_principal"].max() * 1e6)
            rec[f"filtered_{dy.strain_filter_hz:g}Hz_peak_e_min_principal_ue"] = float(
                filt[s]["e_min_principal"].min() * 1e6)
        sites[s] = rec
    jr = fe.result["summary"]["peak_joint_reactions"]
    prox = lh.joint_names[0]
    body = getattr(lh, "body", "bone")
    msk = ctx.info.get("msk", {})
    all_r = [v for s in ratios.values() for v in s.values()]
    total = None if t_static is None else (t_static + t_build + t_tr) / t_static
    return {
        "formulation": "floating frame of reference: joint, muscle, weight and d'Alembert loads of the "
                       "bone's rigid motion in the body frame; free body, rigid drift removed; one-way coupling",
        "n_coordinates": info["n_coordinates"], "n_constraint_modes": info["n_constraint_modes"],
        "n_fixed_interface_modes": info["n_fixed_interface_modes"],
        "fixed_interface_frequencies_hz": info["fixed_interface_frequencies_hz"],
        "n_static_vectors": info["n_static_vectors"], "n_dependent_vectors_dropped": info["n_dependent_dropped"],
        "n_relieved_rigid_cases": info.get("n_relieved_rigid_cases", 0), "n_rigid_modes": res_rigid,
        "modes_cutoff_hz": dy.modes_cutoff_hz, "max_modes": dy.max_modes, "cap_reached": info["cap_reached"],
        "first_elastic_mode_hz": elastic[0]["frequency_hz"] if elastic else None,
        "free_body_elastic_modes_below_cutoff_hz": [m["frequency_hz"] for m in elastic
                                                   if m["frequency_hz"] <= dy.modes_cutoff_hz],
        "damping_ratio": dy.damping_ratio, "dt_s": dt, "n_steps": int(len(tf)),
        "load_interpolation": "cubic spline of the unit-case coefficients (frame values kept)",
        "peak_ratio_dynamic_over_quasi_static": {"min": float(min(all_r)), "max": float(max(all_r)),
                                                 "per_site": ratios},
        "sites": sites,
        "flagged_modes": [m for m in modes if m["flagged"]],
        "strain_energy_share_at_peak": {k: float(sum(m["participation"] for m in modes if m["kind"] == k))
                                        for k in ("elastic", "above cut-off")},
        "participation_threshold": dy.participation_threshold,
        "peak_energy_time_s": float(tf[k_peak]), "peak_elastic_strain_energy_J": float(energy[k_peak]),
        "peak_elastic_displacement_mm": float(np.linalg.norm(u_peak, axis=1).max() * 1e3),
        "bone_length_mm": length * 1e3,
        "quasi_static_vs_static_stage": gate,
        "proximal_joint": prox, "proximal_joint_reaction_peak_BW": jr.get(prox, {}).get("peak_BW"),
        "joint_reaction_peaks_BW": {k: v["peak_BW"] for k, v in jr.items()},
        "peak_vertical_grf_BW": msk.get("peak_vertical_grf_BW"),
        "mass": {"inertia_mass": fe.lm.description.get("inertia_mass"),
                 "fe_bone_mass_kg": fe.lm.description.get("fe_bone_mass_kg"),
                 "segment_mass_kg": float(lh.mass),
                 "note": (f"the model's {body} segment mass ({float(lh.mass):.3g} kg) is replaced by the FE "
                          "bone's own (volume x density)" if fe.lm.description.get("inertia_mass") == "bone" else
                          f"the FE density is scaled to the model's {body} segment mass ({float(lh.mass):.3g} kg)")},
        "timings_s": {"cb_build": t_build, "craig_bampton": info["craig_bampton_timings_s"],
                      "transient": t_tr, "static_solve_same_mesh": t_static,
                      "static_solve_cached": bool(fe.sol.timings.get("cached", False)),
                      "ratio_cb_build_plus_transient_over_static": None if t_static is None
                      else (t_build + t_tr) / t_static,
                      "ratio_whole_flexible_run_over_static": total,
                      "note": "the static vectors are the static stage's unit solutions: the flexible run is "
                              "the static solve plus the CB build and the transient; a cached static solve's "
                              "time is from its own run (benchmarks/flexible_landing.py times both together)"},
        "body_weight_N": bw,
    }


def write_dynamics_csv(path, tf, dyn, qs, filt, every: int) -> None:
    cols = ["time"]
    data = [tf]
    for s in dyn:
        for lab, h in (("dynamic", dyn), ("quasi_static", qs)) + ((("filtered", filt),) if filt else ()):
            for k, short in (("e_max_principal", "e_max"), ("e_min_principal", "e_min")):
                cols.append(f"{s}_{lab}_{short}_ue")
                data.append(h[s][k] * 1e6)
    A = np.column_stack(data)[::every]
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for row in A:
            w.writerow([f"{row[0]:.6f}"] + [f"{v:.3f}" for v in row[1:]])


def write_modes_csv(path, modes: list[dict]) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["mode", "frequency_hz", "kind", "strain_energy_share_at_peak", "flagged"])
        for m in modes:
            w.writerow([m["mode"], f"{m['frequency_hz']:.3f}", m["kind"], f"{m['participation']:.6g}",
                        int(m["flagged"])])


def figure_dynamics(path, tf, dyn, qs, filt, title: str = "") -> None:
    """Dynamic vs quasi-static principal strains per site over the landing."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    sites = list(dyn)
    nc = min(3, len(sites))
    nr = int(np.ceil(len(sites) / nc))
    fig, axes = plt.subplots(nr, nc, figsize=(4.2 * nc, 3.0 * nr), squeeze=False, sharex=True)
    for ax, s in zip(axes.ravel(), sites):
        for k, c in (("e_max_principal", "C3"), ("e_min_principal", "C0")):
            ax.plot(tf, dyn[s][k] * 1e6, color=c, lw=0.8, label=f"{k[:5]} dynamic")
            ax.plot(tf, qs[s][k] * 1e6, color="k", lw=0.8, ls="--", label="quasi-static" if c == "C3" else None)
            if filt is not None:
                ax.plot(tf, filt[s][k] * 1e6, color=c, lw=1.6, alpha=0.5, label="filtered" if c == "C3" else None)
        ax.set_title(s, fontsize=10)
        ax.set_ylabel("µε")
        ax.grid(alpha=0.3)
    for ax in axes.ravel()[len(sites):]:
        ax.axis("off")
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"{title}: dynamic vs quasi-static site strains", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def report_html(s: dict) -> str:
    """The report's section on the flexible body."""
    import html
    rows = "".join(
        f"<tr><td>{html.escape(k)}</td><td>{v['peak_e_max_principal_dynamic_ue']:.0f}</td>"
        f"<td>{v['peak_e_max_principal_quasi_static_ue']:.0f}</td><td>{v['ratio_e_max_principal']:.4f}</td>"
        f"<td>{v['peak_e_min_principal_dynamic_ue']:.0f}</td><td>{v['peak_e_min_principal_quasi_static_ue']:.0f}</td>"
        f"<td>{v['ratio_e_min_principal']:.4f}</td></tr>" for k, v in s["sites"].items())
    fl = ", ".join(f"{m['mode']} ({m['frequency_hz']:.0f} Hz, {100 * m['participation']:.1f} %)"
                   for m in s["flagged_modes"] if m["kind"] == "elastic") or "none"
    sh = s["strain_energy_share_at_peak"]
    tm = s["timings_s"]
    ratio = tm["ratio_whole_flexible_run_over_static"]
    g = s["quasi_static_vs_static_stage"]
    fe1 = s["first_elastic_mode_hz"]
    return (f"<h2>Flexible bone (Craig-Bampton, floating frame)</h2><ul>"
            f"<li>{s['n_coordinates']} coordinates: {s['n_constraint_modes']} constraint modes (knee, ankle RBE2), "
            f"{s['n_fixed_interface_modes']} fixed-interface modes up to {s['modes_cutoff_hz']:g} Hz, "
            f"{s['n_static_vectors']} static correction vectors; first free elastic mode "
            f"{'-' if fe1 is None else f'{fe1:.0f}'} Hz</li>"
            f"<li>modal damping {s['damping_ratio']:g}, time step {s['dt_s'] * 1e6:.1f} µs ({s['n_steps']} steps)</li>"
            f"<li>dynamic / quasi-static peak ratio over the sites: {s['peak_ratio_dynamic_over_quasi_static']['min']:.4f}"
            f" - {s['peak_ratio_dynamic_over_quasi_static']['max']:.4f}</li>"
            f"<li>modes above {100 * s['participation_threshold']:g} % of the strain energy at its peak "
            f"({s['peak_energy_time_s']:.3f} s): {html.escape(fl)}; the elastic modes up to the cut-off hold "
            f"{100 * sh['elastic']:.0f} % of it, the coordinates above it (the static vectors' local deformation "
            f"under the coupling patches) {100 * sh['above cut-off']:.0f} % (results/modes.csv)</li>"
            f"<li>peak elastic displacement {s['peak_elastic_displacement_mm']:.3f} mm on a "
            f"{s['bone_length_mm']:.0f} mm bone (one-way coupling)</li>"
            f"<li>mass: {html.escape(s['mass']['note'])}: {_num(s['mass']['fe_bone_mass_kg'], '.3f')} kg "
            f"(model segment {s['mass']['segment_mass_kg']:.3f} kg)</li>"
            f"<li>quasi-static reduced body vs the static stage: max {g['max_abs_ue']:.2e} µε "
            f"({g['max_rel']:.1e} of the peak)</li>"
            f"<li>{s['proximal_joint']} reaction peak {_num(s['proximal_joint_reaction_peak_BW'], '.2f')} BW, vertical GRF peak "
            f"{_num(s['peak_vertical_grf_BW'], '.2f')} BW</li>"
            f"<li>cost: CB build {tm['cb_build']:.1f} s + transient {tm['transient']:.1f} s vs static solve "
            f"{_num(tm['static_solve_same_mesh'], '.1f')} s: whole flexible run {_num(ratio, '.2f')} x the static"
            + (" (the static time is the cached solve's, from another run on a differently loaded host; "
               "benchmarks/flexible_landing.py times both back to back)" if tm["static_solve_cached"] else "")
            + "</li></ul>"
            "<table><tr><th>site</th><th>max principal dynamic (µε)</th><th>quasi-static</th><th>ratio</th>"
            f"<th>min principal dynamic (µε)</th><th>quasi-static</th><th>ratio</th></tr>{rows}</table>"
            '<img src="dynamics.png">')


def _num(v, fmt: str) -> str:
    return "-" if v is None else format(v, fmt)
