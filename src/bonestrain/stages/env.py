"""What every stage is handed besides its artifacts and its study table: the
run's (temporary) output folder, the stage cache, the log, the timings, the
input-file record and the warning/gate helpers. Nothing else of a run is
shared between stages: what a stage makes, it returns as an artifact."""
from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..core import log as blog
from ..core.cache import StageCache
from ..core.errors import InputError
from ..core.provenance import input_digest

_log = blog.get_logger(__name__)


def peak_rss_mb() -> float:
    """The process's peak resident memory so far, MB (Linux reports kB)."""
    import resource
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


@dataclass
class StageEnv:
    out: Path  # the run's temporary output folder (renamed into place at the end)
    cache: StageCache
    source: str = ""  # the study file, for messages
    force: bool = False  # [run] force: a failed plausibility gate warns instead of stopping
    timings: dict = field(default_factory=dict)
    peak_rss_mb: dict = field(default_factory=dict)  # stage -> the process's peak RSS at its end (MB)
    inputs: dict = field(default_factory=dict)  # name -> {path, sha256}
    warnings: list = field(default_factory=list)

    def __post_init__(self):
        if self.cache is None:  # no stage cache: every stage computed
            from ..core.cache import StageCache
            self.cache = StageCache(None)
        # a damaged cache entry recomputed, a stage not cached: one line in the summary's warnings
        self.cache.warn = self.warn

    @property
    def work(self) -> Path:
        """Scratch files of the tools (OpenSim setups, SO/JRA outputs): out/work."""
        w = self.out / "work"
        w.mkdir(parents=True, exist_ok=True)
        return w

    def folder(self, name: str) -> Path:
        p = self.out / name
        p.mkdir(parents=True, exist_ok=True)
        return p

    def warn(self, msg: str) -> None:
        """A warning the summary keeps and the log shows, once each (the loads'
        diagnostics are read by two stages: the demo's terminal showed them twice)."""
        if msg in self.warnings:
            return
        self.warnings.append(msg)
        _log.warning(msg)

    def gate(self, msg: str) -> None:
        """A failed plausibility gate: an error, or with [run] force a warning
        that the summary keeps (a forced run says so)."""
        if self.force:
            self.warn(f"FORCED past a failed check: {msg}")
        else:
            raise InputError(f"{msg} (set [run] force = true to go on anyway)")

    def input_file(self, name: str, path: Path) -> str:
        """Record an input of the run (manifest.json) and return its digest."""
        h = input_digest(Path(path))
        self.inputs[name] = {"path": str(path), "sha256": h}
        return h

    @contextlib.contextmanager
    def stage(self, name: str):
        """Log records of the block carry ``name``; its wall time goes to ``timings``."""
        t = time.perf_counter()
        blog.set_stage(name)
        try:
            yield
        finally:
            self.timings[name] = time.perf_counter() - t
            # the process's peak resident memory so far (monotonic): the stage
            # where it rises is the one that needs the memory (issue 22)
            self.peak_rss_mb[name] = peak_rss_mb()
