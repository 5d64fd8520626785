"""Output directories that appear whole or not at all."""
from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path

from .errors import InputError


@contextlib.contextmanager
def atomic_output_dir(out: str | Path):
    """Yield a temporary sibling folder of ``out``; rename it to ``out`` when the
    block succeeds, delete it when anything fails (no half-written results)."""
    out = Path(out).resolve()
    if out.exists() and any(out.iterdir()):
        raise InputError(f"{out}: output directory exists and is not empty")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    try:
        yield tmp
        if out.exists():
            out.rmdir()
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def read_lines(path: str | Path) -> list[str]:
    """Lines of a text file; an unreadable file is an InputError naming it."""
    try:
        return Path(path).read_text().splitlines()
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None


@contextlib.contextmanager
def working_dir(path):
    """Run a block in ``path`` as the current directory (None: stay), for
    libraries that write where they stand (OpenSim's tools, PARDISO's
    out-of-core files)."""
    if path is None:
        yield
        return
    old = os.getcwd()
    os.chdir(path)
    try:
        yield
    finally:
        os.chdir(old)
