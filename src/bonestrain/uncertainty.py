"""Monte Carlo uncertainty on the superposition (issue 12).

A bone's strains are linear in its loads: strain(t) = S U C(t) with S the gauge
operator, U the unit solutions of one factorization and C the per-frame load
coefficients. An input that moves only the loads relative to the bone changes
only C, so a sample costs a matrix product; an input that changes the material
changes the stiffness and needs a new factorization (``refactor``), so those are
drawn as a few material variants and crossed with the cheap samples.

Sources sampled here:

- **Registration.** The FE bone is placed in the body frame by a registration
  whose error is set by the landmarks it rests on. Each sample perturbs the
  landmarks by isotropic Gaussian noise (``landmark_sd_m``), fits the rigid
  transform from the nominal to the perturbed landmarks (least squares, Arun,
  Huang & Blostein 1987, IEEE PAMI 9:698) and moves the bone by it. In the FE
  frame that is the loads moving the other way: a force f at body point p acts
  on the bone as R^T f at R^T (p - t); on a unit case with reference point p0
  it is the force R^T f plus the moment (R^T (p - t) - p0) x R^T f, both of
  which the load model already has as unit cases (6 per joint and attachment).
  Exact as long as the perturbation does not move a load to other patch nodes
  (the patches are a few mm across; the default noise is 2 mm).
- **Density-modulus law.** E = a rho^b: the prefactor's spread scales every
  element's modulus, which for force-controlled loads scales every strain by
  1/s exactly (no refactor); the exponent's spread changes the modulus
  distribution, E_e' = E_e rho_e^(db) (per-element density; exact where the
  element's density is uniform), one factorization per variant.

What moves each site most is given by standardised rank regression: the
Spearman rank correlation of each sampled input with the site's peak strain,
and the share of the peak's variance explained by a linear model of the
standardised inputs (squared standardised regression coefficients, SRC^2;
Saltelli et al. 2008, Global Sensitivity Analysis: The Primer, ch. 1.2.5),
with R^2 of that linear model so that a poor fit is visible.

- **Muscle-force redundancy** (``[uncertainty] muscle_redundancy``, default
  on when the loads are this run's fast SO): every frame's SO feasible set
  {G x = tau, lb <= x <= ub} (fast SO's own constraint, residuals included) is
  sampled uniformly by hit-and-run (Smith 1984; Martelli et al. 2015, Interface
  Focus 5:20140094, did so for the hip), and each draw's force changes are
  carried to the load terms linearly: the attachments' forces and the loaded
  joints' reactions by the equilibrium of the subtree beyond each joint
  (msk.redundancy, checked against OpenSim's JRA). They change the loads before
  the registration moves them. Draws are independent between frames: the bands
  per frame are right; the peak bands are then the envelope of the per-frame
  bands, and the ranking is of the strain at each site's nominal peak frame,
  the redundancy entering as a scalar per sample (the strain change its draw
  alone makes there) beside its share of that frame's variance.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Landmark noise, 1 SD per coordinate. The order of the registration residuals
# this project measures (ICP RMS 0.7-4.0 mm on the VHF and LHDL tibiae of issue
# 10); a user with a measured landmark precision sets it.
LANDMARK_SD_M = 0.002
# Spread of the density-modulus prefactor and exponent, 1 SD. A stated default
# of the order of the differences between the published cortical power laws at
# cortical densities (Helgason et al. 2008, Clin Biomech 23:135, review of
# density-modulus relationships); a user with a law's own fit statistics sets them.
MODULUS_PREFACTOR_CV = 0.10
MODULUS_EXPONENT_SD = 0.10
PERCENTILES = (2.5, 50.0, 97.5)


def rigid_fit(P: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R, t minimising sum |R p_i + t - q_i|^2 (Arun et al. 1987; det R = +1)."""
    P, Q = np.asarray(P, float), np.asarray(Q, float)
    cp, cq = P.mean(0), Q.mean(0)
    H = (P - cp).T @ (Q - cq)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return R, cq - R @ cp


def registration_perturbations(landmarks: np.ndarray, sd_m: float, n: int, rng: np.random.Generator):
    """(R (n, 3, 3), t (n, 3)) rigid transforms fitted from the nominal landmarks
    (L, 3), L >= 3 not collinear, to noisy copies (N(0, sd_m) per coordinate)."""
    L = np.asarray(landmarks, float)
    if L.ndim != 2 or L.shape[0] < 3 or L.shape[1] != 3:
        raise ValueError(f"registration_perturbations: landmarks must be (L >= 3, 3), got {L.shape}")
    if np.linalg.matrix_rank(L - L.mean(0), tol=1e-6) < 2:
        raise ValueError("registration_perturbations: the landmarks are collinear: a rotation about their line "
                         "is not determined")
    R = np.empty((n, 3, 3))
    t = np.empty((n, 3))
    for i in range(n):
        R[i], t[i] = rigid_fit(L, L + rng.normal(0.0, sd_m, L.shape))
    return R, t


def rotation_vector(R: np.ndarray) -> np.ndarray:
    """(n, 3) axis-angle vectors (rad) of rotations (n, 3, 3) (small angles: the
    skew part; exact direction, |v| = angle for angles below pi)."""
    w = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1) / 2
    s = np.linalg.norm(w, axis=1)
    c = np.clip((np.trace(R, axis1=1, axis2=2) - 1) / 2, -1, 1)
    ang = np.arctan2(s, c)
    scale = np.divide(ang, s, out=np.ones_like(s), where=s > 1e-15)
    return w * scale[:, None]


@dataclass(frozen=True)
class LoadTerms:
    """The loads of a load model's unit cases, as point forces and moments:
    ``force`` (L, n_frames, 3) body frame, ``moment`` (L, n_frames, 3) about the
    actual point, ``point`` (L, n_frames, 3) where it acts, ``reference``
    (L, 3) the unit case's reference point; rows of C: 6 per term, in order;
    ``fixed_rows`` the rows after them (inertial cases) left as they are."""
    force: np.ndarray
    moment: np.ndarray
    point: np.ndarray
    reference: np.ndarray
    fixed_rows: np.ndarray


def load_terms(lh, lm) -> LoadTerms:
    """Decompose ``lm.coefficients(lh)``'s joint and attachment rows into forces at
    points (the inverse of coupling.loadmodel.load_coefficients)."""
    jn = list(lh.joint_names)
    F, M, P, ref = [], [], [], []
    n = lh.n_frames
    for name in lm.description.get("loaded_joints", [lm.description["loaded_joint"]]):
        j = jn.index(name)
        F.append(lh.joint_force[j])
        M.append(lh.joint_moment[j])
        P.append(np.broadcast_to(lh.joint_point[j], (n, 3)))
        ref.append(lh.joint_point[j])
    fa = lh.attachment_forces()
    for a in range(len(lh.attachment_names)):
        p = lh.attachment_point[a]
        pm = np.nanmean(p, axis=0)
        F.append(fa[a])
        M.append(np.zeros((n, 3)))
        P.append(np.where(np.isnan(p), pm, p))
        ref.append(pm)
    k = 6 * len(F)
    return LoadTerms(np.array(F), np.array(M), np.array(P), np.array(ref), np.arange(k, len(lm.case_names)))


def perturbed_coefficients(terms: LoadTerms, C: np.ndarray, R: np.ndarray, t: np.ndarray,
                           dwrench: np.ndarray | None = None) -> np.ndarray:
    """(n_samples, k, n_frames) coefficients of the loads moved by the inverse of
    the bone's misplacement (R (s, 3, 3), t (s, 3)); rows in ``terms.fixed_rows``
    (inertial unit cases: gravity and d'Alembert loads of the bone's own
    kinematics, which move with the bone) are copied from ``C``. ``dwrench``
    (s, L, n_frames, 6): per-sample changes of the terms' forces and moments in
    the body frame (muscle-force redundancy), applied before the move."""
    # R^T f, R^T m and R^T (p - t) for every sample, term and frame
    if dwrench is None:
        f = np.einsum("sji,ltj->slti", R, terms.force)
        m = np.einsum("sji,ltj->slti", R, terms.moment)
    else:
        f = np.einsum("sji,sltj->slti", R, terms.force[None] + dwrench[..., :3])
        m = np.einsum("sji,sltj->slti", R, terms.moment[None] + dwrench[..., 3:])
    p = np.einsum("sji,sltj->slti", R, terms.point[None] - t[:, None, None, :])
    m = m + np.cross(p - terms.reference[None, :, None, :], f)
    s, L, n = f.shape[0], f.shape[1], f.shape[2]
    out = np.empty((s, C.shape[0], n))
    rows = np.concatenate([f, m], axis=3)  # (s, L, n, 6): Fx Fy Fz Mx My Mz per term
    out[:, :6 * L] = rows.transpose(0, 1, 3, 2).reshape(s, 6 * L, n)
    out[:, terms.fixed_rows] = C[terms.fixed_rows][None]
    return out


def exponent_variant(mat, d_exponent: float):
    """The material with the density-modulus exponent changed by ``d_exponent``:
    E = a rho^b -> a rho^(b + db) = E rho^db per element (rho_app in g/cm^3, the
    laws' unit; exact where the element's density is uniform: the element
    integration averages E over the element, so this is first order in the
    density's spread inside one element). Elements at or below the modulus
    floor (not bone) keep their modulus; an orthotropic field scales every
    modulus (ratios kept)."""
    from dataclasses import replace
    rho = np.asarray(mat.density, float) / 1000.0  # kg/m^3 -> g/cm^3
    floor = float(mat.report.get("floor_pa", 0.0)) if isinstance(mat.report, dict) else 0.0
    bone = (rho > 0) & (np.asarray(mat.E) > floor * (1 + 1e-9))
    fac = np.where(bone, np.maximum(rho, 1e-12) ** d_exponent, 1.0)
    ortho = None
    if mat.orthotropic is not None:
        ortho = {k: (v * fac if k[0] in "EG" else v) for k, v in mat.orthotropic.items()}
    return replace(mat, E=np.asarray(mat.E) * fac, orthotropic=ortho,
                   law=f"{mat.law} (exponent {d_exponent:+.3f})")


def principal_peaks(e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Max and min principal strain (..., n_frames) of engineering Voigt strains
    (..., n_frames, 6) (xx yy zz yz xz xy): fe.recovery's closed form (the hot
    path: every sample x site x frame)."""
    from .fe.recovery import principal_values
    p = principal_values(e)
    return p[..., 0], p[..., 2]


@dataclass
class MonteCarloResult:
    """Site strain bands over the frames and the inputs that move each site."""
    sites: tuple
    percentiles: tuple
    e_max: np.ndarray  # (n_sites, n_pct, n_frames) max principal strain percentiles
    e_min: np.ndarray  # (n_sites, n_pct, n_frames)
    peak_max: np.ndarray  # (n_samples, n_sites) peak max principal strain of each sample
    peak_min: np.ndarray  # (n_samples, n_sites) peak min principal strain (most compressive)
    inputs: dict  # name -> (n_samples,) sampled input values
    ranking: dict  # site -> {input: {"spearman": r, "src2": share}, "_r2": R^2}
    n_samples: int
    seed: int
    timing_s: dict
    peak_frames: tuple | None = None  # with redundancy: (k_max, k_min) per site, the nominal peak frames


def rank_sensitivity(inputs: dict, y: np.ndarray) -> dict:
    """Per input: Spearman rank correlation with ``y`` and its share of the
    variance of y explained by a linear model of the standardised inputs
    (SRC^2, Saltelli et al. 2008); "_r2" the linear model's R^2."""
    names = [k for k, v in inputs.items() if np.ptp(v) > 0]
    if not names or np.ptp(y) == 0:
        return {"_r2": 0.0}
    X = np.column_stack([(inputs[k] - inputs[k].mean()) / inputs[k].std() for k in names])
    ys = (y - y.mean()) / y.std()
    beta, *_ = np.linalg.lstsq(X, ys, rcond=None)
    r2 = 1.0 - np.mean((ys - X @ beta) ** 2)
    from scipy.stats import rankdata
    ry = rankdata(y)
    out = {}
    for k, name in enumerate(names):
        rx = rankdata(inputs[name])
        out[name] = {"spearman": float(np.corrcoef(rx, ry)[0, 1]), "src2": float(beta[k] ** 2)}
    out["_r2"] = float(r2)
    return out


def monte_carlo_sites(unit_strains: np.ndarray, C: np.ndarray, terms: LoadTerms, landmarks: np.ndarray, *,
                      site_names, n_samples: int = 1000, seed: int = 0, landmark_sd_m: float = LANDMARK_SD_M,
                      modulus_cv: float = MODULUS_PREFACTOR_CV, variants: list[np.ndarray] | None = None,
                      variant_inputs: dict | None = None, chunk: int = 50,
                      percentiles=PERCENTILES, redundancy=None) -> MonteCarloResult:
    """Bands of the site strains over the frames under registration and modulus
    uncertainty.

    ``unit_strains`` (n_sites, 6, k) gauge strains per unit case for the nominal
    material, or a list of such arrays, one per material variant (``variants``:
    each from its own factorization; sample i uses variant i mod len); ``C``
    (k, n_frames) the nominal coefficients; ``terms`` from :func:`load_terms`;
    ``landmarks`` (L, 3) the registration's landmarks in the body frame.
    ``variant_inputs``: name -> (n_variants,) the inputs each variant was drawn
    with (they enter the ranking). ``redundancy`` (msk.redundancy.RedundancyLoads):
    sample i takes the feasible muscle-force draw i of every frame (independent
    between frames: the bands per frame are right, a sample's time history is
    not one coherent solution), so with it the peak of a sample is its strain at
    the site's nominal peak frame (the peak bands of the stage are the envelope
    of the per-frame bands), and the redundancy enters the ranking as a scalar
    per sample: the strain change its draw alone makes there.
    Seeded: the same seed gives the same bands."""
    import time
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    R, t = registration_perturbations(landmarks, landmark_sd_m, n_samples, rng)
    # the modulus prefactor: E -> s E scales every strain by 1/s (force-controlled loads)
    s_mod = np.exp(rng.normal(0.0, modulus_cv, n_samples)) if modulus_cv > 0 else np.ones(n_samples)
    strains = variants if variants is not None else [unit_strains]
    which = np.arange(n_samples) % len(strains)
    n_sites, n_frames = unit_strains.shape[0], C.shape[1]
    e_max = np.empty((n_samples, n_sites, n_frames))
    e_min = np.empty_like(e_max)
    if redundancy is not None:
        # the sites' nominal peak frames and the redundancy-alone strain there
        e0max, e0min = principal_peaks(np.einsum("gik,kt->gti", unit_strains, C))
        k_max, k_min = e0max.argmax(axis=1), e0min.argmin(axis=1)
        red_max = np.empty((n_samples, n_sites))
        red_min = np.empty((n_samples, n_sites))
        g = np.arange(n_sites)
        eye, zero = np.broadcast_to(np.eye(3), (chunk, 3, 3)), np.zeros((chunk, 3))
    t1 = time.perf_counter()
    for a in range(0, n_samples, chunk):
        b = min(n_samples, a + chunk)
        dw = None
        if redundancy is not None:
            dw = redundancy.deltas(np.arange(a, b))
            Cr = perturbed_coefficients(terms, C, eye[:b - a], zero[:b - a], dw)
            er_max, er_min = principal_peaks(np.einsum("gik,skt->sgti", unit_strains, Cr))
            red_max[a:b] = er_max[:, g, k_max] - e0max[g, k_max]
            red_min[a:b] = er_min[:, g, k_min] - e0min[g, k_min]
        Cs = perturbed_coefficients(terms, C, R[a:b], t[a:b], dw)  # (s, k, n)
        for v, S in enumerate(strains):
            sel = np.flatnonzero(which[a:b] == v)
            if len(sel) == 0:
                continue
            e = np.einsum("gik,skt->sgti", S, Cs[sel]) / s_mod[a + sel][:, None, None, None]
            e_max[a + sel], e_min[a + sel] = principal_peaks(e)
    t2 = time.perf_counter()
    pct = np.asarray(percentiles, float)
    bands_max = np.percentile(e_max, pct, axis=0).transpose(1, 0, 2)
    bands_min = np.percentile(e_min, pct, axis=0).transpose(1, 0, 2)
    if redundancy is None:
        peak_max, peak_min = e_max.max(axis=2), e_min.min(axis=2)
    else:  # the strain at the nominal peak frame (a sample is not coherent over frames)
        peak_max, peak_min = e_max[:, g, k_max], e_min[:, g, k_min]
    rv = rotation_vector(R)
    inputs = {"rotation_x_rad": rv[:, 0], "rotation_y_rad": rv[:, 1], "rotation_z_rad": rv[:, 2],
              "translation_x_m": t[:, 0], "translation_y_m": t[:, 1], "translation_z_m": t[:, 2],
              "modulus_prefactor": s_mod}
    for name, vals in (variant_inputs or {}).items():
        inputs[name] = np.asarray(vals, float)[which]
    ranking = {}
    for i, name in enumerate(site_names):
        if redundancy is None:
            ranking[name] = {"e_max_peak": rank_sensitivity(inputs, peak_max[:, i]),
                             "e_min_peak": rank_sensitivity(inputs, -peak_min[:, i])}
            continue
        ranking[name] = {"e_max_peak": rank_sensitivity({**inputs, "muscle_redundancy": red_max[:, i]},
                                                        peak_max[:, i]),
                         "e_min_peak": rank_sensitivity({**inputs, "muscle_redundancy": -red_min[:, i]},
                                                        -peak_min[:, i])}
        # the redundancy's share of the peak-frame variance: its own over the total
        ranking[name]["e_max_peak"]["_redundancy_variance_share"] = float(
            red_max[:, i].var() / max(peak_max[:, i].var(), 1e-300))
        ranking[name]["e_min_peak"]["_redundancy_variance_share"] = float(
            red_min[:, i].var() / max(peak_min[:, i].var(), 1e-300))
    return MonteCarloResult(tuple(site_names), tuple(pct), bands_max, bands_min, peak_max, peak_min, inputs,
                            ranking, n_samples, seed, {"setup": t1 - t0, "samples": t2 - t1,
                                                       "total": time.perf_counter() - t0},
                            None if redundancy is None else (k_max, k_min))


# ---------------------------------------------------------------------------
# the runner's stage ([uncertainty] table)
# ---------------------------------------------------------------------------
def _is_density_based(mat) -> bool:
    return getattr(mat, "region", None) is not None and float(np.ptp(np.asarray(mat.E))) > 0


def _run_inputs(ctx, lh):
    """The model, coordinates, external loads and actuator files the run's SO
    used (the loads may come from the cache: generated files are written again
    into this run's work/)."""
    from pathlib import Path
    st, info = ctx.study, ctx.info.get("msk", {})
    work = ctx.out / "work"

    def found(p, *alt):
        for c in (p, *alt):
            if c is not None and Path(c).is_file():
                return Path(c)
        return None

    model = found(info.get("model"), lh.meta.get("model"),
                  ctx.out / "scale" / Path(str(info.get("model", "x"))).name)
    if model is None and st.subject.model is not None:
        model = st.path("subject", "model")
    coords = (st.path("trial", "coordinates") if st.trial.coordinates is not None else
              found(lh.meta.get("coordinates"), ctx.out / "ik" / Path(str(lh.meta.get("coordinates", "x"))).name))
    if st.trial.external_loads is not None:
        ext = st.path("trial", "external_loads")
    else:
        from .msk.setup_files import write_external_loads
        ext = write_external_loads(work / "external_loads.xml", st.path("trial", "grf"), dict(st.trial.grf_bodies))
    if isinstance(st.msk.actuators, list):
        acts = list(st.paths("msk", "actuators"))
    else:
        from .msk.setup_files import write_reserve_actuators
        acts = [write_reserve_actuators(work / "reserve_actuators.xml", model)]
    return model, coords, ext, acts


def redundancy_source(ctx, fe):
    """(RedundancyLoads or None, summary dict): feasible SO solutions of every
    frame of the run (``[uncertainty] muscle_redundancy``; default on when the
    loads came from this run's fast SO), carried to the load terms."""
    import time
    from .msk import redundancy as rd
    from .msk.storage import Storage
    st, u, lh = ctx.study, ctx.study.uncertainty, fe.lh
    from_so = st.loads is None and st.msk is not None and st.msk.so == "fast"
    want = u.muscle_redundancy if u.muscle_redundancy is not None else from_so
    if not want:
        return None, {"sampled": False, "note": "off ([uncertainty] muscle_redundancy = false)"
                      if u.muscle_redundancy is False else
                      "off: the loads did not come from this run's fast static optimisation (a table, a previous "
                      "run, OpenSim's SO or CMC), whose feasible set is not rebuilt here"}
    if not from_so:
        from .errors import InputError
        raise InputError(f"{st.source}: [uncertainty] muscle_redundancy = true needs loads from this run's fast "
                         "static optimisation ([msk] so = 'fast', no [loads] table)")
    t0 = time.perf_counter()
    model, coords, ext, acts = _run_inputs(ctx, lh)
    ctx.progress("uncertainty: SO feasible sets of every frame (fast SO's constraint)")
    expect = Storage(lh.time, lh.muscle_force.T, tuple(lh.muscle_names), {}, "load history", "load history")
    fs = rd.feasible_sets(model, coords, ext, acts, lh.time, lowpass_hz=st.trial.lowpass_hz,
                          activation_exponent=st.msk.activation_exponent, expect_forces=expect)
    sides = lh.meta.get("joint_sides", {})
    if any(j not in sides for j in lh.joint_names):  # which body a reaction acts on: never guessed
        from .errors import ModelError
        raise ModelError(f"{st.source}: the load history does not say on which side of "
                         f"{', '.join(j for j in lh.joint_names if j not in sides)} its reaction acts (an older "
                         "cached history): rerun with --no-cache for the muscle redundancy")
    joints = [(j, sides[j]) for j in lh.joint_names]
    W, frozen = rd.joint_reaction_maps(model, coords, lh.time, body=lh.body, joints=joints,
                                       joint_points=lh.joint_point, actuators=fs.actuators, actuator_files=acts,
                                       lowpass_hz=st.trial.lowpass_hz)
    for a in frozen:  # reserves of a loaded joint: held at their SO value (module docstring of msk.redundancy)
        i = fs.actuators.index(a)
        fs.lb[:, i] = fs.ub[:, i] = fs.x0[:, i]
    t_sets = time.perf_counter() - t0
    ctx.progress(f"uncertainty: hit-and-run, {u.samples} draws per frame x {fs.n_frames} frames "
                 f"({u.redundancy_chains} chains, burn-in {u.redundancy_burn_in}, thinning {u.redundancy_thin})")
    ch = rd.hit_and_run(fs.G, fs.tau, fs.lb, fs.ub, fs.x0, u.samples, rng=np.random.default_rng([u.seed, 2]),
                        burn_in=u.redundancy_burn_in, thin=u.redundancy_thin, chains=u.redundancy_chains)
    loaded = fe.lm.description.get("loaded_joints", [fe.lm.description["loaded_joint"]])
    red = rd.redundancy_loads(lh, loaded, W, lh.joint_names, fs.actuators, ch.x, fs.x0, fs.fopt, ch)
    info = {"sampled": True, "method": "hit-and-run (Smith 1984) on {x: G x = tau, lb <= x <= ub} per frame, "
                                       "uniform; after Martelli et al. 2015 (Interface Focus 5:20140094)",
            "frames": fs.n_frames, "frames_sampled": int(ch.sampled.sum()), "draws_per_frame": u.samples,
            "chains": ch.chains, "burn_in": ch.burn_in, "thin": ch.thin,
            "actuators": len(fs.actuators), "null_space_dim_max": int(fs.G.shape[2] - min(
                np.linalg.matrix_rank(g) for g in fs.G)),
            "bounds": "muscles: their control range; residuals/reserves: their own finite range, else "
                      "|x| <= max(1, 2 |x_SO|); reserves of a loaded joint held at SO: " + (", ".join(frozen) or "none"),
            "notes": fs.notes, "max_equality_violation_rel": ch.max_equality_violation,
            "min_margin": float(ch.margin.min()), "seconds_sets": t_sets, "seconds": ch.seconds,
            "seconds_per_frame": ch.seconds / max(fs.n_frames, 1),
            "draws": "draw i of every frame: independent between frames (per-frame bands; no coherent history)"}
    info.update(joint_reaction_bands(lh, joints, W, red, ch))
    return red, info


def joint_reaction_bands(lh, joints, W, red, ch) -> dict:
    """The resultant of each joint's reaction on the bone over the draws: the
    nominal peak, the per-frame 2.5/50/97.5 % at the nominal peak frame and the
    envelope of the per-frame 97.5 %, in N and BW; and the mixing check: the
    97.5 % of the first half of the chains against the second half's."""
    out = {}
    for j, (name, _) in enumerate(joints):
        F0 = lh.joint_force[j]  # (n, 3)
        dF = np.einsum("nai,nsa->nsi", W[j][..., :3][:, red.index], red.dF)  # (n, S, 3)
        mag = np.linalg.norm(F0[:, None, :] + dF, axis=2)
        nom = np.linalg.norm(F0, axis=1)
        k = int(nom.argmax())
        p = np.percentile(mag, [2.5, 50, 97.5], axis=1)  # (3, n)
        C = ch.chains
        # draw s is of chain s % C: the first half of the chains against the second
        half = (np.arange(mag.shape[1]) % C < C // 2) if C > 1 else (np.arange(mag.shape[1]) < mag.shape[1] // 2)
        pa, pb = np.percentile(mag[:, half], 97.5, axis=1), np.percentile(mag[:, ~half], 97.5, axis=1)
        bw = lh.body_weight
        out[f"{name}_resultant"] = {
            "nominal_peak_N": float(nom[k]), "nominal_peak_BW": float(nom[k] / bw), "peak_frame_time_s": float(lh.time[k]),
            "at_peak_frame_p2.5_p50_p97.5_N": p[:, k].tolist(),
            "at_peak_frame_p2.5_p50_p97.5_BW": (p[:, k] / bw).tolist(),
            "envelope_peak_p97.5_N": float(p[2].max()), "envelope_peak_p97.5_BW": float(p[2].max() / bw),
            "mixing_p97.5_half_chains_max_diff_N": float(np.abs(pa - pb).max()),
            "mixing_p97.5_half_chains_max_diff_of_band": float((np.abs(pa - pb) / np.maximum(p[2] - p[0], 1e-9)).max())}
    return out


def uncertainty_stage(ctx, fe) -> dict:
    """Monte Carlo bands of the site strains for a finished static run
    (runner.FEState after post): results/uncertainty.csv, results/
    uncertainty_ranking.csv, report/uncertainty.png; returns the summary entry."""
    import csv
    import time
    u = ctx.study.uncertainty
    gauges = fe.result["gauges"]
    t0 = time.perf_counter()
    S0 = gauges.strains(fe.sol.U)
    variants, vin, note = None, None, None
    if u.exponent_sd > 0 and u.material_variants > 1 and _is_density_based(fe.mat):
        from .runner import solve_stage
        rng = np.random.default_rng([u.seed, 1])
        db = rng.normal(0.0, u.exponent_sd, u.material_variants)
        db[0] = 0.0  # the nominal material is one of the variants
        variants = [S0]
        for k, d in enumerate(db[1:], start=1):
            ctx.progress(f"uncertainty: material variant {k}/{len(db) - 1} (exponent {d:+.3f}): refactorization")
            sol = solve_stage(ctx, fe.mesh, exponent_variant(fe.mat, float(d)), fe.lm, ctx.study.run.solver,
                              name=f"solve_exponent_{k}")
            variants.append(gauges.strains(sol.U))
        vin = {"modulus_exponent_delta": db}
    elif u.exponent_sd > 0 and not _is_density_based(fe.mat):
        note = "homogeneous material: the density-modulus exponent does not apply (prefactor only)"
    t_var = time.perf_counter() - t0
    red, red_info = redundancy_source(ctx, fe)
    terms = load_terms(fe.lh, fe.lm)
    L = np.array([np.asarray(v, float) for v in fe.reg.landmarks_body.values()])
    names = list(gauges.names)
    r = monte_carlo_sites(S0, fe.C, terms, L, site_names=names, n_samples=u.samples, seed=u.seed,
                          landmark_sd_m=u.landmark_sd_mm * 1e-3, modulus_cv=u.modulus_cv, variants=variants,
                          variant_inputs=vin, redundancy=red)
    d = ctx.out
    t = fe.lh.time
    with open(d / "results" / "uncertainty.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time", "site"] + [f"{m}_p{p:g}_ue" for m in ("e_max_principal", "e_min_principal")
                                       for p in r.percentiles])
        for i, s in enumerate(names):
            for k in range(len(t)):
                w.writerow([f"{t[k]:.5f}", s] + [f"{1e6 * v:.3f}" for v in r.e_max[i, :, k]]
                           + [f"{1e6 * v:.3f}" for v in r.e_min[i, :, k]])
    with open(d / "results" / "uncertainty_ranking.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["site", "measure", "input", "spearman", "src2", "linear_r2"])
        for s, by in r.ranking.items():
            for meas, rk in by.items():
                for inp, v in rk.items():
                    if not inp.startswith("_"):
                        w.writerow([s, meas, inp, f"{v['spearman']:.4f}", f"{v['src2']:.4f}", f"{rk['_r2']:.4f}"])
    figure = _figure(d / "report" / "uncertainty.png", t, names, r, fe.result.get("x_axis"))
    peaks = {}
    for i, s in enumerate(names):
        top = max((k for k in r.ranking[s]["e_max_peak"] if not k.startswith("_")),
                  key=lambda k: r.ranking[s]["e_max_peak"][k]["src2"], default=None)
        if red is None:
            pmax = [float(1e6 * np.percentile(r.peak_max[:, i], q)) for q in r.percentiles]
            pmin = [float(1e6 * np.percentile(r.peak_min[:, i], q)) for q in r.percentiles]
        else:  # envelope of the per-frame bands (a sample is not one coherent solution over frames)
            pmax = [float(1e6 * v) for v in r.e_max[i].max(axis=1)]
            pmin = [float(1e6 * v) for v in r.e_min[i].min(axis=1)]
        peaks[s] = {"peak_e_max_principal_ue_p2.5_p50_p97.5": pmax,
                    "peak_e_min_principal_ue_p2.5_p50_p97.5": pmin,
                    "largest_input_of_peak_e_max": top}
        if red is not None:
            peaks[s]["redundancy_variance_share_peak_e_max"] = r.ranking[s]["e_max_peak"][
                "_redundancy_variance_share"]
            peaks[s]["redundancy_variance_share_peak_e_min"] = r.ranking[s]["e_min_peak"][
                "_redundancy_variance_share"]
    out = {"n_samples": r.n_samples, "seed": r.seed, "landmark_sd_mm": u.landmark_sd_mm,
           "landmarks": list(fe.reg.landmarks_body), "modulus_prefactor_cv": u.modulus_cv,
           "exponent_sd": u.exponent_sd, "material_variants": 1 if variants is None else len(variants),
           "timing_s": {"material_variants": t_var, **r.timing_s}, "sites": peaks,
           "figure": figure, "method": "bonestrain.uncertainty (superposition; registration by landmark noise "
                                       "-> rigid fit -> loads moved; modulus prefactor and exponent"
                                       + ("; muscle-force redundancy by hit-and-run on the SO feasible set)"
                                          if red is not None else ")"),
           "muscle_redundancy": red_info,
           "not_sampled": ("the density-modulus calibration's own phantom error; the muscle model's parameters "
                           "(F_opt, moment arms) are those of the model" if red is not None else
                           f"muscle-force redundancy ({red_info.get('note', 'off')})")}
    if red is not None:
        out["peak_definition"] = ("with the redundancy: peak bands = envelope over frames of the per-frame "
                                  "percentiles; ranking = strain at the site's nominal peak frame")
        out["timing_s"]["redundancy_sampling"] = red_info["seconds"]
    if note:
        out["note"] = note
    return out


def _figure(path, t, names, r: MonteCarloResult, x_axis=None):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    x, xlabel = (x_axis if x_axis is not None else (t, "time (s)"))
    n = len(names)
    fig, axes = plt.subplots(1, n, figsize=(2.8 * n, 3.0), sharey=True, squeeze=False)
    for i, (ax, s) in enumerate(zip(axes[0], names)):
        for band, col in ((r.e_max[i], "C3"), (r.e_min[i], "C0")):
            ax.fill_between(x, 1e6 * band[0], 1e6 * band[-1], color=col, alpha=0.3, lw=0)
            ax.plot(x, 1e6 * band[1], color=col, lw=1.2)
        ax.set_title(s)
        ax.set_xlabel(xlabel)
    axes[0][0].set_ylabel("principal strain (µε): median, 95 % band")
    fig.suptitle(f"Monte Carlo, {r.n_samples} samples (registration, modulus)", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path.name


def report_html(unc: dict) -> str:
    """The report's section: the bands figure and the peak bands with the input
    that moves each site's peak most."""
    import html
    rows = "".join(
        f"<tr><td>{html.escape(s)}</td>"
        + "".join(f"<td>{v:.0f}</td>" for v in d["peak_e_max_principal_ue_p2.5_p50_p97.5"])
        + "".join(f"<td>{v:.0f}</td>" for v in d["peak_e_min_principal_ue_p2.5_p50_p97.5"])
        + f"<td>{html.escape(str(d['largest_input_of_peak_e_max']))}</td></tr>"
        for s, d in unc["sites"].items())
    return (f"<h2>Uncertainty (Monte Carlo, {unc['n_samples']} samples, seed {unc['seed']})</h2>"
            f"<p>Registration: landmark noise {unc['landmark_sd_mm']:g} mm (1 SD) on {len(unc['landmarks'])} "
            f"landmarks; modulus prefactor CV {unc['modulus_prefactor_cv']:g}; exponent SD {unc['exponent_sd']:g} "
            f"over {unc['material_variants']} material variant(s). Not sampled: {html.escape(unc['not_sampled'])}. "
            f"Samples took {unc['timing_s']['samples']:.1f} s after the unit solves.</p>"
            f"<img src='{unc['figure']}'>"
            "<table border='1'><tr><th>site</th><th colspan=3>peak max principal (µε) 2.5/50/97.5 %</th>"
            "<th colspan=3>peak min principal (µε) 2.5/50/97.5 %</th><th>largest input (SRC²)</th></tr>"
            f"{rows}</table><p>Ranking of every input: results/uncertainty_ranking.csv.</p>"
            + _redundancy_html(unc))


def _redundancy_html(unc: dict) -> str:
    """The muscle-force redundancy's paragraph: method, chains, the joint
    reactions' spread over the feasible set (the nominal is SO's minimum)"""
    import html
    red = unc.get("muscle_redundancy") or {}
    if not red.get("sampled"):
        return ""
    rows = "".join(
        f"<tr><td>{html.escape(k.removesuffix('_resultant'))}</td><td>{v['nominal_peak_BW']:.2f}</td>"
        + "".join(f"<td>{b:.2f}</td>" for b in v["at_peak_frame_p2.5_p50_p97.5_BW"])
        + f"<td>{v['envelope_peak_p97.5_BW']:.2f}</td><td>{v['mixing_p97.5_half_chains_max_diff_of_band']:.2f}</td></tr>"
        for k, v in red.items() if k.endswith("_resultant"))
    return (f"<h3>Muscle-force redundancy</h3><p>{html.escape(red['method'])}: {red['draws_per_frame']} draws per "
            f"frame over {red['frames_sampled']} of {red['frames']} frames, {red['chains']} chains, burn-in "
            f"{red['burn_in']}, thinning {red['thin']}; {html.escape(red['bounds'])}. {html.escape(red['draws'])}: "
            f"{html.escape(unc.get('peak_definition', ''))}. Static optimisation's answer is the minimum of its "
            "cost, at the low end of the feasible set: the bands need not bracket it.</p>"
            "<table border='1'><tr><th>joint reaction (resultant)</th><th>SO peak (BW)</th>"
            "<th colspan=3>at that frame over the feasible set, 2.5/50/97.5 % (BW)</th>"
            "<th>envelope of the per-frame 97.5 % (BW)</th><th>mixing: half-chain 97.5 % difference / band</th></tr>"
            f"{rows}</table>")
