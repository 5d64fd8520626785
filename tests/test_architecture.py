"""The shape of the package (issue 19, docs/architecture.md): imports point down
the layers of pyproject's import-linter contract, no module takes another's
``_private`` names, and modules and functions stay small or say why not."""
from __future__ import annotations

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "src" / "bonestrain"
LINT = Path(sys.executable).with_name("lint-imports")

#: docs/architecture.md's size limits: above them a module or function carries a
#: ``# size: <reason>`` line (a module: in its first 30 lines; a function: on the
#: line after its signature or in its first 5 lines)
MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 80


def _lint(src_root: Path) -> subprocess.CompletedProcess:
    if not LINT.exists():
        pytest.skip("import-linter is not installed (pip install -e .[test])")
    return subprocess.run([str(LINT), "--config", str(ROOT / "pyproject.toml"), "--no-cache"],
                          cwd=src_root, capture_output=True, text=True, timeout=300,
                          env={"PYTHONPATH": str(src_root), "PATH": "/usr/bin:/bin"})


def test_every_import_points_down_the_layers():
    r = _lint(ROOT / "src")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert "1 kept, 0 broken" in r.stdout


def test_the_layers_contract_catches_an_upward_import(tmp_path):
    # the contract is not vacuous: one lazy import of the orchestrator from core breaks it
    shutil.copytree(PKG, tmp_path / "bonestrain", ignore=shutil.ignore_patterns("__pycache__", "data", "examples"))
    errors = tmp_path / "bonestrain" / "core" / "errors.py"
    errors.write_text(errors.read_text() + "\n\ndef _upward():\n    from ..orchestrator import run_study\n")
    r = _lint(tmp_path)
    assert r.returncode != 0
    assert "bonestrain.core.errors -> bonestrain.orchestrator" in r.stdout


def _module_name(path: Path, pkg: Path) -> str:
    parts = list(path.relative_to(pkg.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _resolved(node: ast.ImportFrom, path: Path, pkg: Path) -> str:
    if not node.level:
        return node.module or ""
    base = _module_name(path, pkg).split(".")
    if path.name != "__init__.py":
        base = base[:-1]
    base = base[:len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def private_imports(pkg: Path = PKG) -> list[str]:
    """``from bonestrain.x import _name`` across modules (dunder names allowed)."""
    out = []
    for path in sorted(pkg.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and _resolved(node, path, pkg).startswith("bonestrain"):
                out += [f"{path.relative_to(pkg)}:{node.lineno} imports {_resolved(node, path, pkg)}.{a.name}"
                        for a in node.names if a.name.startswith("_") and not a.name.startswith("__")]
    return out


@pytest.mark.slow
def test_no_module_imports_another_modules_private_names():
    assert private_imports() == []


def test_the_private_import_scan_finds_one(tmp_path):
    (tmp_path / "bonestrain").mkdir()
    (tmp_path / "bonestrain" / "a.py").write_text("from .b import _hidden\nfrom . import __version__\n")
    assert private_imports(tmp_path / "bonestrain") == ["a.py:1 imports bonestrain.b._hidden"]


def oversized(pkg: Path = PKG) -> list[str]:
    out = []
    for path in sorted(pkg.rglob("*.py")):
        lines = path.read_text().splitlines()
        if len(lines) > MAX_MODULE_LINES and not any("# size:" in s for s in lines[:30]):
            out.append(f"{path.relative_to(pkg)}: {len(lines)} lines")
        for node in ast.walk(ast.parse("\n".join(lines))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                head = lines[node.lineno - 1:node.body[0].lineno + 5]
                if n > MAX_FUNCTION_LINES and not any("# size:" in s for s in head):
                    out.append(f"{path.relative_to(pkg)}:{node.lineno} {node.name}: {n} lines")
    return out


def test_modules_and_functions_are_small_or_say_why():
    assert oversized() == []


def test_a_missing_extra_is_one_line_naming_it(tmp_path):
    """An optional part not installed (here OpenSim, shadowed by a module that
    cannot be imported): the command line names the pip extra, exit 2, no traceback."""
    from bonestrain.core.errors import missing_extra
    e = missing_extra(ModuleNotFoundError("No module named 'opensim'", name="opensim"))
    assert "bonestrain[msk]" in str(e)
    assert missing_extra(ModuleNotFoundError("No module named 'numpyy'", name="numpyy")) is None
    (tmp_path / "opensim").mkdir()
    (tmp_path / "opensim" / "__init__.py").write_text(
        "raise ModuleNotFoundError(\"No module named 'opensim'\", name='opensim')\n")
    import os
    env = {**os.environ, "PYTHONPATH": f"{tmp_path}{os.pathsep}{ROOT / 'src'}"}
    r = subprocess.run([sys.executable, "-m", "bonestrain.cli", "msk", "example:walk1_lhdl_tibia",
                        "--out", str(tmp_path / "o"), "--no-cache"], capture_output=True, text=True, env=env,
                       timeout=300)
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("bonestrain:")]
    assert r.returncode == 2, r.stderr[-2000:]
    assert lines == ["bonestrain: error: 'opensim' is not installed: pip install 'bonestrain[msk]' "
                     "(or bonestrain[all])"]
    assert "Traceback" not in r.stderr and not (tmp_path / "o").exists()


def test_the_loads_record_survives_the_run_folders_rename(tmp_path):
    """msk_run.json names the files of its own run relative to it: the run is
    written under a temporary name and renamed (core.outdir), and a later study
    reading ``from_run`` must find the scaled model and the generated loads."""
    import json

    import numpy as np

    from bonestrain.artifacts.loads import MskRun, _resolved_in_run, run_record_json
    partial = tmp_path / ".partial-run"
    (partial / "scale").mkdir(parents=True)
    (partial / "scale" / "model.osim").write_text("<OpenSimDocument/>")
    run = MskRun(source="musculoskeletal chain", window_s=(0.0, 1.0), events={},
                 model=str(partial / "scale" / "model.osim"), external_loads="/elsewhere/grf.xml",
                 actuators=(str(partial / "scale" / "model.osim"),))
    rec = run_record_json(run, partial)
    assert rec["model"] == "scale/model.osim" and rec["used"]["external_loads"] == "/elsewhere/grf.xml"
    final = tmp_path / "run"
    partial.rename(final)
    back = _resolved_in_run(json.loads(json.dumps(rec)), final)
    assert back["model"] == str(final / "scale" / "model.osim")
    assert back["used"]["actuators"] == [str(final / "scale" / "model.osim")]
    assert np.isfinite(run.window_s[1])


def test_public_functions_with_many_parameters_have_numpydoc():
    """Issue: every public function or method (a name in a module's ``__all__``;
    a class there: its public methods and ``__init__``) with more than five
    parameters (``self``/``cls`` not counted) carries numpydoc Parameters naming
    each one, and Returns unless it returns None. A class's ``__init__`` without
    its own docstring (a dataclass's) is documented in the class docstring."""
    import importlib
    import inspect
    import pkgutil
    import re

    import bonestrain

    mods = [bonestrain] + [importlib.import_module(m.name)
                           for m in pkgutil.walk_packages(bonestrain.__path__, "bonestrain.")]
    found = {}
    for mod in mods:
        for name in getattr(mod, "__all__", ()):
            obj = getattr(mod, name)
            if inspect.isfunction(obj):
                found[f"{obj.__module__}.{obj.__qualname__}"] = (obj, obj.__doc__)
            elif inspect.isclass(obj):
                for attr, v in vars(obj).items():
                    v = v.__func__ if isinstance(v, (staticmethod, classmethod)) else v
                    if inspect.isfunction(v) and (attr == "__init__" or not attr.startswith("_")):
                        doc = v.__doc__ or (obj.__doc__ if attr == "__init__" else None)
                        found[f"{obj.__module__}.{obj.__qualname__}.{attr}"] = (v, doc)

    def section(doc, title):
        """The entry lines of a numpydoc section: those at the header's indent."""
        lines = inspect.cleandoc(doc).splitlines()
        for i in range(len(lines) - 1):
            if lines[i].strip() == title and re.fullmatch(r"-{3,}", lines[i + 1].strip()):
                indent = len(lines[i]) - len(lines[i].lstrip())
                out = []
                for ln in lines[i + 2:]:
                    if ln.strip() and len(ln) - len(ln.lstrip()) <= indent:
                        if re.fullmatch(r"-{3,}", ln.strip()):  # the next section's underline
                            out.pop()
                            break
                        out.append(ln.strip())
                return out
        return None

    checked, bad = [], []
    for qual, (f, doc) in sorted(found.items()):
        sig = inspect.signature(f)
        params = [p for p in sig.parameters if p not in ("self", "cls")]
        if len(params) <= 5:
            continue
        checked.append(qual)
        entries = section(doc or "", "Parameters")
        if entries is None:
            bad.append(f"{qual}: no 'Parameters' section (header and dashed line)")
            continue
        named = {n.strip().lstrip("*") for e in entries for n in e.split(" : ")[0].split(",")}
        missing = [p for p in params if p not in named]
        if missing:
            bad.append(f"{qual}: Parameters does not name {', '.join(missing)}")
        if sig.return_annotation not in (None, "None") and not section(doc, "Returns"):
            bad.append(f"{qual}: no 'Returns' section")
    assert checked, "no public function with more than five parameters found: the scan is broken"
    assert not bad, "public functions with more than five parameters lack numpydoc:\n" + "\n".join(bad)


def test_the_allocator_tuning_keeps_big_blocks_in_the_heap():
    """Issue 22 (core/memory.py): in a fresh process, NumPy's huge-page advice
    is off and a freed 64 MB block is reused from the heap, so touching a new
    one of the same size faults (almost) no pages in; without the tuning it
    faults all of them in again."""
    import subprocess
    import sys
    code = """
import resource, sys, numpy as np
if sys.argv[1] == "tuned":
    from bonestrain.core.memory import tune_allocator
    print(tune_allocator()["numpy_hugepage"], end=" ")
a = np.ones(8 * 2**20); del a
f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
b = np.ones(8 * 2**20)
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0)
"""
    tuned = subprocess.run([sys.executable, "-c", code, "tuned"], capture_output=True, text=True, check=True).stdout
    plain = subprocess.run([sys.executable, "-c", code, "plain"], capture_output=True, text=True, check=True).stdout
    flag, faults = tuned.split()
    assert flag == "False"
    # 64 MB is 16384 pages of 4 kB, or 32 huge pages: at least 32 faults without the tuning
    assert int(faults) < 16 and int(plain) >= 32, (tuned, plain)


def test_released_heap_memory_goes_back_to_the_system():
    """Issue 22 (core/memory.py): with the tuned allocator, big temporaries
    come from the heap; freed under a live block they stay resident until
    ``release_free_memory`` (malloc_trim) hands their pages back."""
    import subprocess
    import sys
    code = """
import numpy as np
from bonestrain.core.memory import release_free_memory, tune_allocator
tune_allocator()
def rss():
    return int([ln for ln in open('/proc/self/status') if ln.startswith('VmRSS')][0].split()[1]) // 1024
big = [np.ones(8 * 2**20) for _ in range(6)]  # 6 x 64 MB from the heap (below its 256 MB mmap threshold)
# a live block above them keeps the heap's top from shrinking: 4 MB, so that no
# free chunk lower in the heap can take it (a small one landed below them in CI)
pin = np.ones(2**19)
del big
before = rss()
print(before, rss() if not release_free_memory() else rss())
"""
    before, after = map(int, subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                            check=True).stdout.split())
    assert before > 384, f"the freed 384 MB were already gone ({before} MB resident): the test's premise failed"
    assert before - after >= 300, (before, after)  # of the 384 MB freed
