"""Issue 19's behaviour-unchanged check for shipped examples that no other test
runs as shipped: every number they write equals (1e-9 relative to the quantity's
largest magnitude) the number pinned with bf15a5f, before the stages redesign
(tests/data/pins/README.md). The longer ones (dropjump_dj1_cmc, moco_walk_emg:
3 minutes each) are checked by scripts/pin_examples.py, not here."""
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _pins():
    spec = importlib.util.spec_from_file_location("pin_examples", ROOT / "scripts" / "pin_examples.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
@pytest.mark.parametrize("name", ["mouse_tibia_substitute", "walk1_load_carriage"])
def test_the_example_gives_the_numbers_pinned_before_the_redesign(name, data_root, tmp_path):
    out = tmp_path / name
    r = subprocess.run([sys.executable, "-m", "bonestrain.cli", "run", f"example:{name}", "--out", str(out),
                        "--quiet"], capture_output=True, text=True, env=dict(os.environ), timeout=1200)
    assert r.returncode == 0, r.stderr[-3000:]
    pins = _pins()
    pinned = json.loads((ROOT / "tests" / "data" / "pins" / f"{name}.json").read_text())["numbers"]
    assert len(pinned) > 100
    now = {k: v for k, v in pins.pinned_numbers(out).items() if k in pinned}
    assert set(now) == set(pinned)  # every pinned quantity is still written
    assert pins.compare(pinned, now, 1e-9) == []


def test_a_force_residual_is_judged_on_the_loads_of_its_record():
    """A residual in N (N m) of an equilibrium check is round-off of the loads
    beside it: a change of 1.5e-12 of a 4 kN load passes, a change of 1e-8 of
    it (4e-5 N) does not, and a quantity that is no residual is still judged
    relative to itself."""
    pins = _pins()
    rec = "results/summary.json/checks/equilibrium/"
    pinned = {rec + "max_force_residual_N": 2.65e-08, rec + "max_net_applied_force_N": 3988.5,
              rec + "max_moment_residual_Nm": 9.0e-09, rec + "support_reaction_max_moment_Nm": 17.6,
              "results/summary.json/x/peak_N": 100.0}
    ok = dict(pinned, **{rec + "max_force_residual_N": 3.26e-08, rec + "max_moment_residual_Nm": 1.08e-08})
    assert pins.compare(pinned, ok, 1e-9) == []
    bad = dict(ok, **{rec + "max_force_residual_N": 4e-05})
    assert [b.split(":")[0] for b in pins.compare(pinned, bad, 1e-9)] == [rec + "max_force_residual_N"]
    bad = dict(ok, **{rec + "max_moment_residual_Nm": 1e-7})
    assert [b.split(":")[0] for b in pins.compare(pinned, bad, 1e-9)] == [rec + "max_moment_residual_Nm"]
    assert pins.compare(pinned, dict(ok, **{"results/summary.json/x/peak_N": 100.0 + 1e-6}), 1e-9) != []
