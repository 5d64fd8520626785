"""Figures and the HTML report of a run (matplotlib, Agg backend)."""
from __future__ import annotations

import csv
import html
from importlib import resources
from pathlib import Path

import numpy as np

SITE_COLOURS = {"AM": "tab:red", "AL": "tab:orange", "LA": "tab:green", "PL": "tab:blue", "PM": "tab:purple",
                "ST": "tab:brown"}


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _cycle_percent(t, events):
    t0, t1 = events["right_heel_strike_s"], events["next_right_heel_strike_s"]
    return 100 * (t - t0) / (t1 - t0)


def figure_sites(path: Path, t, hist, events) -> Path:
    plt = _plt()
    x = _cycle_percent(t, events)
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2), sharex=True)
    labels = {"e_max_principal": "max principal strain (µε)", "e_min_principal": "min principal strain (µε)",
              "gamma_max": "max shear strain (µε)"}
    for ax, key in zip(axes, labels):
        for s, h in hist.items():
            ax.plot(x, h[key] * 1e6, color=SITE_COLOURS.get(s), label=s, lw=1.6)
        ax.axvline(_cycle_percent(events["right_toe_off_s"], events), color="0.5", ls="--", lw=1)
        ax.set_ylabel(labels[key])
        ax.set_xlabel("right gait cycle (%)")
        ax.grid(alpha=0.3)
    axes[0].legend(ncol=6, fontsize=8, loc="upper left")
    fig.suptitle("Tibial mid-shaft strains, gait2392 subject01 walk1 (dashed: toe off)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def figure_reactions(path: Path, lh, events) -> Path:
    plt = _plt()
    x = _cycle_percent(lh.time, events)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    bw = lh.body_weight
    for j, name in enumerate(lh.joint_names):
        for d, ax_name in enumerate("xyz"):
            axes[0].plot(x, lh.joint_force[j][:, d] / bw, label=f"{name} F{ax_name}",
                         ls="-" if j == 0 else "--")
    axes[0].set_ylabel("joint reaction on tibia_r (BW), tibia_r frame")
    axes[0].legend(fontsize=7, ncol=2)
    top = np.argsort(-lh.muscle_force.max(axis=1))[:8]
    for i in top:
        axes[1].plot(x, lh.muscle_force[i] / bw, label=lh.muscle_names[i])
    axes[1].set_ylabel("muscle force (BW)")
    axes[1].legend(fontsize=7, ncol=2)
    for ax in axes:
        ax.set_xlabel("right gait cycle (%)")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def figure_ankle(path: Path, lh, ankle, events) -> Path:
    plt = _plt()
    x = _cycle_percent(lh.time, events)
    fig, ax = plt.subplots(figsize=(7, 4))
    bw = lh.body_weight
    for d, c in zip(range(3), ("tab:red", "tab:green", "tab:blue")):
        ax.plot(x, ankle["opensim_ankle_force_N"][:, d] / bw, color=c, label=f"OpenSim F{'xyz'[d]}")
        ax.plot(x, ankle["fe_ankle_force_N"][:, d] / bw, color=c, ls="--", label=f"FE support F{'xyz'[d]}")
    ax.plot(x, np.linalg.norm(ankle["difference_N"], axis=1) / bw, color="k", lw=1, label="|difference|")
    ax.set_xlabel("right gait cycle (%)")
    ax.set_ylabel("ankle reaction on tibia_r (BW)")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def figure_strain_map(path: Path, mesh, field, sites, lm=None) -> Path:
    """Surface map of max principal strain at the AM peak frame, seen from the
    anterior, medial and posterior sides: front-facing surface triangles drawn
    back to front (painter's algorithm), body frame y up."""
    plt = _plt()
    from matplotlib import cm, colors
    from matplotlib.collections import PolyCollection
    f = mesh.surface_faces
    p = mesh.points
    val = field["e_max_principal"][f].mean(axis=1)
    norm = colors.Normalize(vmin=0, vmax=np.percentile(val, 99))
    tri = p[f]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    # directions towards the viewer; the viewer's right is (-cam) x up
    views = (("anterior", np.array([1.0, 0, 0])), ("medial", np.array([0, 0, -1.0])),
             ("posterior", np.array([-1.0, 0, 0])))
    fig, axes = plt.subplots(1, 3, figsize=(9, 8))
    for ax, (title, cam) in zip(axes, views):
        right = np.cross(-cam, [0.0, 1.0, 0.0])
        front = nrm @ cam > 0
        order = np.argsort(tri[front].mean(axis=1) @ cam)  # far first
        t2 = tri[front][order]
        xy = np.stack([t2 @ right, t2[..., 1]], axis=-1)
        pc = PolyCollection(xy, facecolors=cm.viridis(norm(val[front][order])), edgecolors="face", linewidths=0.2)
        ax.add_collection(pc)
        for s, nd in sites.items():
            q = p[nd].mean(axis=0)
            if (q - p.mean(axis=0)) @ cam > -0.002:
                ax.plot(q @ right, q[1], "o", color=SITE_COLOURS.get(s), ms=6, mec="w", label=s)
        ax.set_xlim((p @ right).min() - 0.005, (p @ right).max() + 0.005)
        ax.set_ylim(p[:, 1].min() - 0.005, p[:, 1].max() + 0.005)
        ax.set_aspect("equal")
        ax.set_axis_off()
        ax.set_title(f"{title} view")
        ax.legend(loc="lower center", fontsize=7, ncol=3, frameon=False)
    fig.colorbar(cm.ScalarMappable(norm=norm, cmap="viridis"), ax=axes, shrink=0.7,
                 label="max principal strain (µε)")
    fig.suptitle(f"t = {field['time']:.3f} s (AM peak)")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def figure_sections(path: Path, t, sections, events) -> Path:
    plt = _plt()
    x = _cycle_percent(t, events)
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    for lev, S in sections.items():
        if lev not in (0.2, 0.37, 0.5, 0.8):
            continue
        axes[0].plot(x, S[0], label=f"{100 * lev:.0f}%")
        axes[1].plot(x, np.hypot(S[3], S[4]), label=f"{100 * lev:.0f}%")
        axes[2].plot(x, S[5], label=f"{100 * lev:.0f}%")
    for ax, lab in zip(axes, ("axial force N (N, + tension)", "bending moment |M| (N m)", "torsion T (N m)")):
        ax.set_ylabel(lab)
        ax.set_xlabel("right gait cycle (%)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _published(name):
    text = resources.files("bonestrain").joinpath(f"data/reference/{name}").read_text()
    return list(csv.DictReader(text.splitlines()))


def comparison_rows(summary: dict) -> tuple[list, list]:
    """Rows comparing our peaks with the seeds' published walking values (another
    subject's data: context, never a target)."""
    strains = []
    ours = summary["sites"]
    key = {"max_principal": "peak_e_max_principal_ue", "min_principal": "peak_e_min_principal_ue",
           "max_shear": "peak_gamma_max_ue"}
    for r in _published("published_peak_strains.csv"):
        if r["bone"] != "tibia" or "walking" not in r["activity"]:
            continue
        site = {"staple": "ST", "medial staple": "ST", "medial": "AM"}.get(r["site"], r["site"])
        site = site if site in ours else None
        if site is None or r["measure"] not in key:
            continue
        strains.append((r["study"], r["kind"], r["site"], r["measure"], r["value_microstrain"], r["sd_microstrain"],
                        f"{ours[site][key[r['measure']]]:.0f} ({site})"))
    joints = []
    jr = summary["peak_joint_reactions"]
    for r in _published("published_joint_reactions.csv"):
        j = r["joint"].split()[0]
        if "walking" in r["activity"] and r["peak_bw"] and j in ("knee", "ankle"):
            joints.append((r["study"], r["activity"], r["joint"], r["peak_bw"], f"{jr[j + '_r']['peak_BW']:.2f}"))
    return strains, joints


def _table(head, rows) -> str:
    h = "".join(f"<th>{html.escape(str(c))}</th>" for c in head)
    b = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><tr>{h}</tr>{b}</table>"


def write_report(d: Path, lh, hist, sections, summary, ankle, mesh, field, sites, lm) -> Path:
    rep = d / "report"
    rep.mkdir(exist_ok=True)
    ev = summary["events"]
    figure_sites(rep / "sites.png", lh.time, hist, ev)
    figure_reactions(rep / "loads.png", lh, ev)
    figure_ankle(rep / "ankle_reaction.png", lh, ankle, ev)
    figure_sections(rep / "sections.png", lh.time, sections, ev)
    figure_strain_map(rep / "strain_map.png", mesh, field, sites, lm)
    strains, joints = comparison_rows(summary)
    site_rows = [(s, f"{v['peak_e_max_principal_ue']:.0f}", f"{v['peak_e_min_principal_ue']:.0f}",
                  f"{v['peak_gamma_max_ue']:.0f}", f"{v['peak_e_max_principal_rate_ue_per_s']:.0f}")
                 for s, v in summary["sites"].items()]
    jr_rows = [(j, f"{v['peak_BW']:.2f}", f"{v['time_of_peak_s']:.3f}", v["side"])
               for j, v in summary["peak_joint_reactions"].items()]
    eq = summary["equilibrium"]
    an = summary["ankle_reaction_fe_vs_opensim"]
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>bonestrain report</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:auto}}table{{border-collapse:collapse;margin:8px 0}}
td,th{{border:1px solid #bbb;padding:3px 8px;font-size:13px}}img{{max-width:100%}}</style></head><body>
<h1>bonestrain: tibial strain during walking</h1>
<p>{html.escape(summary['subject']['model'])}, trial {summary['subject']['trial']}, body weight
{summary['subject']['body_weight_N']:.0f} N; {summary['frames']} frames
{summary['time_window_s'][0]:.3f}-{summary['time_window_s'][1]:.3f} s. FE: {summary['model']['n_elements']} {summary['model']['element']},
{summary['model']['n_dof']} DOF, {html.escape(summary['model']['material'])}, solver {summary['model']['solver']}.</p>
<h2>Peak strains at the mid-shaft sites</h2>{_table(['site', 'max principal (µε)', 'min principal (µε)', 'max shear (µε)', 'max principal rate (µε/s)'], site_rows)}
<img src="sites.png">
<h2>Comparison with published walking values (other subjects: context, not targets)</h2>
{_table(['study', 'kind', 'site', 'measure', 'published (µε)', 'SD', 'this run'], strains)}
<h2>Joint reactions on tibia_r</h2>{_table(['joint', 'peak (BW)', 'time (s)', 'convention'], jr_rows)}
{_table(['study', 'activity', 'joint', 'published peak (BW)', 'this run (BW)'], joints)}
<img src="loads.png">
<h2>Checks</h2><ul>
<li>Global equilibrium, applied loads vs reactions: max relative force residual {eq['max_relative_force_residual']:.2e}</li>
<li>Tibia free-body residual from OpenSim loads: {summary['free_body_residual_max']['force_N']:.3g} N</li>
<li>Ankle: FE support reaction vs OpenSim ankle reaction, max difference {an['max_difference_N']:.1f} N
({an['max_difference_BW']:.3f} BW); after removing the tibia's weight and inertia m(g-a_G): {an['max_difference_minus_inertia_N']:.2f} N</li>
<li>Registration: scale {summary['registration']['scale']:.3f}, RMS surface residual {summary['registration']['rms_surface_residual_mm']:.2f} mm</li>
<li>Boundary conditions: {html.escape(summary['boundary_conditions']['strategy'])}</li></ul>
<img src="ankle_reaction.png"><h2>Sections</h2><img src="sections.png">
<h2>Strain map</h2><img src="strain_map.png">
</body></html>"""
    (rep / "index.html").write_text(page)
    return rep / "index.html"
