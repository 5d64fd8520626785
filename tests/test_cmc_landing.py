"""The CMC setup generated from a model (msk.cmc_setup): every free coordinate
tracked and actuated, residuals on the root joint only, sized from the trial."""
import xml.etree.ElementTree as ET

import pytest

from bonestrain.msk import cmc_setup as cs


def _free_coordinates(model):
    state = model.initSystem()
    c = model.getCoordinateSet()
    return {c.get(i).getName() for i in range(c.getSize())
            if not c.get(i).getLocked(state) and not c.get(i).isConstrained(state)}


def test_actuator_sizes_follow_hicks_limits():
    roles = [cs.CoordinateRole("pelvis_ty", "residual_force", True),
             cs.CoordinateRole("pelvis_tilt", "residual_moment", False),
             cs.CoordinateRole("knee_angle_r", "reserve", False),
             cs.CoordinateRole("arm_flex_r", "unmuscled", False),
             cs.CoordinateRole("lumbar_extension", "driven", False)]
    s = cs.actuator_sizes(roles, 2000.0, 0.9, id_peaks={"pelvis_tilt": 400.0})
    # 5 % of the peak external force; 1 % of COM height x peak external force
    assert s["residual_pelvis_ty"][1] == pytest.approx(100.0)
    assert s["residual_pelvis_tilt"][1] == pytest.approx(18.0)
    # bounds: at least 20 x the limit, and twice the inverse-dynamics residual
    assert s["residual_pelvis_ty"][2] == pytest.approx(cs.RESIDUAL_CONTROL_BOUND)
    assert s["residual_pelvis_tilt"][1] * s["residual_pelvis_tilt"][2] == pytest.approx(800.0)
    assert s["reserve_knee_angle_r"][1] == cs.RESERVE_OPTIMAL_FORCE_NM
    assert s["reserve_arm_flex_r"][1] == cs.UNMUSCLED_OPTIMAL_FORCE_NM
    assert "reserve_lumbar_extension" not in s  # the model's own actuator drives it


@pytest.mark.slow
def test_generated_setup_covers_every_free_coordinate(data_root, tmp_path):
    """On the OpenCap model of DJ1: a task per free coordinate (not the patella's
    coupled knee_angle_r_beta), residuals on exactly the pelvis's six, every other
    free coordinate driven by a generated reserve or by the model's own actuator."""
    import opensim as osim

    from bonestrain.msk.opensim_run import redirect_log
    redirect_log(tmp_path / "opensim.log")
    model_path = data_root / "opencap-dropjump/final.osim"
    setup, actuators, info = cs.write_cmc_setup(tmp_path / "s", model_path, 1984.0)
    model = osim.Model(str(model_path))
    free = _free_coordinates(model)
    assert "knee_angle_r_beta" not in free and len(free) == 33
    tasks = {e.find("coordinate").text.strip() for e in ET.parse(setup.parent / "cmc_tasks.xml").iter("CMC_Joint")}
    assert tasks == free
    acts = {e.get("name"): e.find("coordinate").text.strip()
            for e in ET.parse(actuators).iter("CoordinateActuator")}
    residuals = {c for n, c in acts.items() if n.startswith("residual_")}
    assert residuals == {f"pelvis_{x}" for x in ("tx", "ty", "tz", "tilt", "list", "rotation")}
    fs = model.getForceSet()
    own = {osim.CoordinateActuator.safeDownCast(fs.get(i)).get_coordinate() for i in range(fs.getSize())
           if osim.CoordinateActuator.safeDownCast(fs.get(i)) is not None}
    assert set(acts.values()) | own == free and not set(acts.values()) & own
    # every generated actuator and every muscle has a control constraint
    names = {e.get("name") for e in ET.parse(setup.parent / "cmc_control_constraints.xml").iter("ControlLinear")}
    assert set(acts) <= names and model.getMuscles().getSize() + len(acts) == len(names)
    assert info["time_window_s"] == pytest.approx(0.01)
    # the setup loads in OpenSim and names its files
    tool = osim.CMCTool(str(setup), False)
    assert tool.getTaskSetFileName() == "cmc_tasks.xml" and tool.getTimeWindow() == pytest.approx(0.01)


@pytest.mark.slow
def test_cmc_tracks_through_the_landing_impact(data_root, tmp_path):
    """The example's CMC (generated setup, GRFs low-passed at the kinematics'
    6 Hz) runs through DJ1's GRF peak at 1.46 s, where it stopped with the
    measured impact ("cannot generate the forces", six setups tried): the knee
    reaction comes back over the impact. A short window (~2 min here)."""
    import json
    import os
    import subprocess
    import sys
    out = tmp_path / "cmc"
    r = subprocess.run([sys.executable, "-m", "bonestrain.cli", "msk", "example:dropjump_dj1_cmc", "--out", str(out),
                        "--set", "trial.time=[1.42, 1.50]", "--quiet"], capture_output=True, text=True,
                       env=dict(os.environ), timeout=1200)
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads((out / "loads/summary.json").read_text())
    assert s["grf_lowpass"]["cutoff_hz"] == 6.0
    assert s["grf_lowpass"]["peak_vertical_N_filtered"] < s["grf_lowpass"]["peak_vertical_N_measured"]
    t = s["cmc_window_s"]  # what CMC recorded: from 1.45 s (its first 30 ms settle the muscle states)
    assert t[0] < 1.46 < t[1]
    # a landing's knee reaction: several body weights (SO on the measured GRFs: 15.6 BW)
    assert 3.0 < s["peak_joint_reactions_BW"]["walker_knee_r"] < 30.0
    assert "too short" in s["cmc_tracking"]["note"]  # 50 ms of output: the example's 0.3 s holds the lags
