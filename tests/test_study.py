"""`bonestrain msk STUDY.toml`."""
import json
import os
import subprocess
import sys

STUDY = """
[msk]
model = "data:opensim-gait2392/subject01_simbody_adjusted.osim"
coordinates = "data:opensim-gait2392/subject01_walk1_ik.mot"
external_loads = "data:opensim-gait2392/subject01_walk1_grf.xml"
actuators = ["data:opensim-gait2392/gait2392_SO_Residual_Actuators.xml"]
setup_joint_reaction = "data:opensim-gait2392/setup_JointReaction.xml"
time = [1.0, 1.1]
{extra}
"""


def _run(tmp_path, extra=""):
    st = tmp_path / "study.toml"
    st.write_text(STUDY.format(extra=extra))
    return subprocess.run([sys.executable, "-m", "bonestrain.cli", "msk", str(st), "--out", str(tmp_path / "o")],
                          capture_output=True, text=True, env=dict(os.environ), timeout=600)


def test_msk_study_writes_loads(data_root, tmp_path):
    r = _run(tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    s = json.loads((tmp_path / "o/loads/summary.json").read_text())
    assert s["frames"] == 7 and s["free_body_residual_max_BW"] < 0.02
    assert 2.0 < s["peak_joint_reactions_BW"]["knee_r"] < 6.0
    assert (tmp_path / "o/loads/load_history.png").is_file() and (tmp_path / "o/loads/load_history.npz").is_file()


def test_msk_study_errors_are_one_line(data_root, tmp_path):
    r = _run(tmp_path, 'so = "fastest"')
    err = [l for l in r.stderr.splitlines() if l.startswith("bonestrain: error")]
    assert r.returncode == 2 and len(err) == 1 and "so = 'fastest'" in err[0]
    r = _run(tmp_path, 'body = "tibia_x"')
    err = [l for l in r.stderr.splitlines() if l.startswith("bonestrain: error")]
    assert r.returncode == 2 and len(err) == 1 and "tibia_x" in err[0]
    assert not (tmp_path / "o").exists()


def test_msk_study_opensim_so_agrees_with_fast(data_root, tmp_path):
    """Both SO routes through the same chain give the same knee reaction."""
    peaks = {}
    for so in ("fast", "opensim"):
        d = tmp_path / so
        d.mkdir()
        r = _run(d, f'so = "{so}"\nsetup_static_optimization = '
                    '"data:opensim-gait2392/setup_static_optimization.xml"')
        assert r.returncode == 0, r.stderr[-2000:]
        peaks[so] = json.loads((d / "o/loads/summary.json").read_text())["peak_joint_reactions_BW"]["knee_r"]
    assert abs(peaks["fast"] - peaks["opensim"]) < 0.01 * peaks["opensim"]


SCALED = """
[msk]
markers = "data:opensim-gait2392/subject01_walk1.trc"
setup_inverse_kinematics = "data:opensim-gait2392/subject01_Setup_IK.xml"
external_loads = "data:opensim-gait2392/subject01_walk1_grf.xml"
actuators = ["data:opensim-gait2392/gait2392_SO_Residual_Actuators.xml"]
setup_joint_reaction = "data:opensim-gait2392/setup_JointReaction.xml"
time = [1.0, 1.1]
{extra}
[scale]
setup = "data:opensim-gait2392/subject01_Setup_Scale.xml"
generic_model = "data:opensim-gait2392/gait2392_millard2012muscle.osim"
marker_set = "data:opensim-gait2392/gait2392_Scale_MarkerSet.xml"
static_markers = "data:opensim-gait2392/subject01_static.trc"
mass_kg = 72.6
"""


def test_msk_study_from_markers_scale_ik_so_jra(data_root, tmp_path):
    """The whole chain from the static and walking marker trials: scale -> IK -> SO -> JRA."""
    st = tmp_path / "study.toml"
    st.write_text(SCALED.format(extra=""))
    r = subprocess.run([sys.executable, "-m", "bonestrain.cli", "msk", str(st), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, env=dict(os.environ), timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    s = json.loads((tmp_path / "o/loads/summary.json").read_text())
    assert (tmp_path / "o/scale/scaled.osim").is_file() and (tmp_path / "o/ik/ik.mot").is_file()
    # IK over the window: OpenSim's reference IK has a weighted RMS of 11.35 mm on average
    assert s["ik_marker_rms_mm"]["weighted_mean"] < 12.0
    assert s["frames"] == 7 and s["free_body_residual_max_BW"] < 0.02
    assert 2.0 < s["peak_joint_reactions_BW"]["knee_r"] < 6.0
    st.write_text(SCALED.format(extra='model = "data:opensim-gait2392/subject01.osim"'))
    r = subprocess.run([sys.executable, "-m", "bonestrain.cli", "msk", str(st), "--out", str(tmp_path / "p")],
                       capture_output=True, text=True, env=dict(os.environ), timeout=600)
    assert r.returncode == 2 and "model and a [scale] table both given" in r.stderr
