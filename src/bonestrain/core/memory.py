"""How the process takes memory from the system, for runs that allocate and
free arrays of hundreds of MB stage after stage (issue 22).

Measured on the demo (warm CT cache, 2 cores, ``benchmarks/run_profile.py``):
a third of the run's time was the kernel's, not ours (17 s of system time in
a 50 s run). Two defaults made it so:

- NumPy asks for transparent huge pages on every array of 4 MB or more
  (``madvise(MADV_HUGEPAGE)``); where the kernel's THP mode is "madvise" each
  such fault may stall on memory compaction: a stiffness assembly measured
  0.8 s of user time and 0.1-4 s of system time, varying with how fragmented
  the host's memory was;
- glibc serves every block above its mmap threshold (at most 32 MB) with a
  fresh mapping and unmaps it on free, so each stage's big temporaries fault
  their pages in again.

:func:`tune_allocator` turns the first off and keeps blocks up to
``MMAP_THRESHOLD`` in the heap (reused, not faulted in again), trimming the
heap's top above ``TRIM_THRESHOLD``: the same run took 38 s (system 5 s) with
the same peak RSS (2.9 GB); keeping every block (no threshold) gave 34 s but
3.4 GB. It changes no number, only where the bytes come from.
"""
from __future__ import annotations

import ctypes
import sys

MMAP_THRESHOLD = 256 * 2**20  # blocks up to this come from the heap (glibc M_MMAP_THRESHOLD)
TRIM_THRESHOLD = 512 * 2**20  # free memory above this at the heap's top goes back (M_TRIM_THRESHOLD)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's <malloc.h>

_done = False


def tune_allocator() -> dict:
    """Once per process: NumPy's huge-page advice off, glibc's thresholds as
    above (Linux with glibc; elsewhere nothing changes). Returns what was set."""
    global _done
    out = {"numpy_hugepage": None, "malloc": None}
    if _done or not sys.platform.startswith("linux"):
        return out
    _done = True
    try:
        from numpy._core import multiarray as ma
    except ImportError:  # NumPy 1.x
        from numpy.core import multiarray as ma
    setter = getattr(ma, "_set_madvise_hugepage", None)
    if setter is not None:
        setter(False)
        out["numpy_hugepage"] = False
    try:
        libc = ctypes.CDLL("libc.so.6")
        ok = libc.mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1 and \
            libc.mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1
        out["malloc"] = {"mmap_threshold": MMAP_THRESHOLD, "trim_threshold": TRIM_THRESHOLD} if ok else None
    except (OSError, AttributeError):  # not glibc
        pass
    return out


def release_free_memory() -> bool:
    """Give the heap's free pages back to the system (glibc ``malloc_trim(0)``),
    after a cyclic-garbage pass so that what Python still held is free too.

    With ``MMAP_THRESHOLD`` at 256 MB a stage's big temporaries (the element
    matrices of an assembly, the solver's blocks) come from the heap, and their
    pages stay resident after they are freed wherever a live block sits above
    them. The next factorization's factor (mapped by MKL, not taken from the
    heap) then lands on top: measured on the demo's stiffness, 600 MB of free
    heap after a factorization and its solves went back with one call. Called
    before every factorization and when a factor is released (fe.solvers),
    where the pages would otherwise lie under the next factor; not where every
    stage ends, which lowered no peak (demo: 2541 against 2533 MB) and made the
    next stage fault its pages in again. It costs a walk of the heap
    (milliseconds) and changes no number. Returns whether it ran (glibc)."""
    import gc
    gc.collect()
    if not sys.platform.startswith("linux"):
        return False
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc
        return False
    return True
