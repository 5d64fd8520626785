"""The end-to-end demo on a short window, and its bad-input behaviour."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from bonestrain.pipeline import DemoConfig, run_demo

SHORT = dict(mesh_size_m=5e-3, element_order=1, t_start=1.0, t_end=1.1)


@pytest.fixture(scope="module")
def demo(data_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "out"
    run_demo(out, DemoConfig(**SHORT), quiet=True)
    return out


def test_output_contract(demo):
    for f in ("manifest.json", "model/mesh.vtu", "loads/load_history.csv", "results/sites.csv",
              "results/summary.json", "results/sections.csv", "report/index.html", "report/sites.png",
              "report/strain_map.png"):
        assert (demo / f).is_file(), f
    man = json.loads((demo / "manifest.json").read_text())
    assert set(man["timings_s"]) >= {"msk", "fe_model", "registration", "fe_solve", "post"}
    assert len(man["inputs"]["surface"]["sha256"]) == 64
    head = (demo / "results/sites.csv").read_text().splitlines()[0].split(",")
    assert head[:5] == ["time", "site", "e_max_principal_ue", "e_min_principal_ue", "gamma_max_ue"]
    assert "e_max_principal_ue_per_s" in head


def test_equilibrium_and_ankle_reaction(demo):
    s = json.loads((demo / "results/summary.json").read_text())
    assert s["equilibrium"]["max_relative_force_residual"] < 1e-6
    a = s["ankle_reaction_fe_vs_opensim"]
    # the FE support reaction differs from OpenSim's ankle reaction by the tibia's
    # weight and inertia, which the held-ankle model does not apply: once those are
    # removed the two agree (an independent check of frames, points and signs)
    assert a["max_difference_N"] > 1.0
    assert a["max_difference_minus_inertia_N"] < 0.05


def test_strains_physiological_and_sections_consistent(demo):
    s = json.loads((demo / "results/summary.json").read_text())
    for site, v in s["sites"].items():
        assert 20 < v["peak_gamma_max_ue"] < 5000, site
    assert set(s["sites"]) == {"AM", "AL", "LA", "PL", "PM", "ST"}
    rows = [r.split(",") for r in (demo / "results/sections.csv").read_text().splitlines()[1:]]
    mid = np.array([[float(x) for x in r[2:]] for r in rows if r[1] == "50"])
    # mid stance: the shaft is in compression (N < 0) of the order of body weights
    assert (mid[:, 0] < 0).all() and np.abs(mid[:, 0]).max() > s["subject"]["body_weight_N"]


def _cli(args, env_extra=None, cwd=None):
    env = dict(os.environ, **(env_extra or {}))
    return subprocess.run([sys.executable, "-m", "bonestrain.cli", *args], capture_output=True, text=True,
                          env=env, cwd=cwd, timeout=600)


def _no_leftovers(folder, name):
    return not any(p.name.startswith(name) or p.name.startswith("." + name) for p in folder.iterdir())


def test_unknown_muscle_one_line_error_no_output(data_root, tmp_path):
    r = _cli(["demo", "--out", str(tmp_path / "o"), "--t-start", "1.0", "--t-end", "1.05", "--mesh-size", "6",
              "--muscles", "soleus_r,tib_antt_r", "--quiet"])
    assert r.returncode == 2
    err = [l for l in r.stderr.splitlines() if l.startswith("bonestrain: error")]
    assert len(err) == 1 and "tib_antt_r" in err[0]
    assert _no_leftovers(tmp_path, "o")


def test_missing_data_file_one_line_error(tmp_path):
    r = _cli(["demo", "--out", str(tmp_path / "o"), "--quiet"], {"BONESTRAIN_DATA": str(tmp_path / "empty")})
    assert r.returncode == 2
    err = [l for l in r.stderr.splitlines() if l.startswith("bonestrain: error")]
    assert len(err) == 1 and "BONESTRAIN_DATA" in err[0] and "opensim-gait2392" in err[0]
    assert _no_leftovers(tmp_path, "o")


def test_non_watertight_surface_error_no_output(data_root, tmp_path):
    import meshio
    from bonestrain.mesh.surface import read_matlab_triangulation
    s = read_matlab_triangulation(data_root / "bones-lhdl-ct/tibia_no_fib_r.mat")
    stl = tmp_path / "holed_tibia.stl"
    meshio.Mesh(s.points * 1e3, [("triangle", s.faces[10:])]).write(stl)
    r = _cli(["demo", "--out", str(tmp_path / "o"), "--t-start", "1.0", "--t-end", "1.05",
              "--surface", str(stl), "--quiet"])
    assert r.returncode == 2
    err = [l for l in r.stderr.splitlines() if l.startswith("bonestrain: error")]
    assert len(err) == 1 and "holed_tibia.stl" in err[0] and "not watertight" in err[0]
    assert _no_leftovers(tmp_path, "o")
