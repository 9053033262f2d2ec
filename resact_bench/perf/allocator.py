"""The C allocator's policy for a training run: freed tensor memory is kept for the next update, not handed back.

torch's CPU tensors come from ``malloc``. glibc serves an allocation above its mmap threshold (128 KiB at start, raised
only up to 32 MiB as large blocks are freed) with a fresh ``mmap`` and unmaps it when freed, and it returns a free
heap top above its trim threshold to the OS. An update of the paper's size allocates and frees the same activation
and gradient tensors every time (a batch-128 feature map of the first conv layer is 27.5 MB at 84 px, 46 MB at
108 px), so each update faulted its memory in afresh, page by page, zeroed by the kernel. Keeping freed blocks removes
those faults; at small sizes (tensors under 32 MiB) it gains nothing (``benchmarks/README.md``, "Allocator", has the
page faults and seconds per update). The numbers are unchanged: only where the memory comes from.

The policy, one call, at any time before the run's first update (``TrainingRun`` makes it)::

    from resact_bench.perf.allocator import keep_freed_memory
    print(keep_freed_memory())  # "allocator: glibc malloc keeps freed blocks up to 1024 MiB for reuse ..."

It sets glibc's ``M_MMAP_THRESHOLD`` and ``M_TRIM_THRESHOLD`` to 1 GiB (``mallopt``; an mmap threshold of 32 MiB
where an older glibc refuses more), so the blocks an update frees stay in the heap for the next one. The cost: the
process keeps its peak heap until it exits, which is what its next update needs anyway. It leaves the allocator alone
where the environment already tunes it (``MALLOC_*_`` variables, ``GLIBC_TUNABLES`` with ``glibc.malloc``; a
preloaded jemalloc, tcmalloc or mimalloc in ``LD_PRELOAD``) and where the C library is not glibc (macOS, musl,
Windows): the line it returns says which.
"""

from __future__ import annotations

import ctypes
import os
import platform

__all__ = ["FALLBACK_BYTES", "KEPT_BYTES", "PRELOADED_ALLOCATORS", "TUNING_ENV", "applied_policy", "keep_freed_memory"]

KEPT_BYTES = 1 << 30
"""The mmap and trim thresholds the policy sets: blocks up to 1 GiB come from (and go back to) the heap."""

FALLBACK_BYTES = 32 << 20
"""The largest mmap threshold glibc before 2.35 accepts, set where it refuses ``KEPT_BYTES``."""

TUNING_ENV = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "MALLOC_TOP_PAD_", "MALLOC_MMAP_MAX_")
"""glibc's own environment variables for these settings: a user who sets one has chosen, and is left alone."""

PRELOADED_ALLOCATORS = ("jemalloc", "tcmalloc", "mimalloc")
"""Allocators that replace malloc when named in ``LD_PRELOAD``: then glibc's thresholds are not the ones in use."""

_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # mallopt's parameter numbers (glibc <malloc.h>)

_applied: str | None = None  # keep_freed_memory's last line in this process


def applied_policy() -> str:
    """What ``keep_freed_memory`` did in this process (its line), for a run's provenance; or that it was not called."""
    return _applied or "allocator: as the C library starts it (keep_freed_memory was not called)"


def _chosen_elsewhere() -> str | None:
    """Why the allocator is someone else's choice in this process, or None."""
    tuned = [name for name in TUNING_ENV if name in os.environ]
    if tuned:
        return f"{', '.join(tuned)} set in the environment"
    if "glibc.malloc" in os.environ.get("GLIBC_TUNABLES", ""):
        return "GLIBC_TUNABLES sets glibc.malloc"
    preload = os.environ.get("LD_PRELOAD", "")
    if any(name in preload for name in PRELOADED_ALLOCATORS):
        return f"LD_PRELOAD replaces malloc ({preload})"
    return None


def keep_freed_memory() -> str:
    """Raise glibc's mmap and trim thresholds to ``KEPT_BYTES`` unless the allocator is chosen elsewhere.

    Returns one line saying what it did and why, to print (``applied_policy`` gives it again). Safe to call more
    than once; changes no number a run computes.
    """
    global _applied
    _applied = _keep_freed_memory()
    return _applied


def _keep_freed_memory() -> str:
    chosen = _chosen_elsewhere()
    if chosen:
        return f"allocator: left as it is ({chosen})"
    libc_name, _ = platform.libc_ver()
    if platform.system() != "Linux" or libc_name != "glibc":
        return f"allocator: left as it is (not glibc: {platform.system()} {libc_name or 'libc'})"
    libc = ctypes.CDLL(None)
    mallopt = getattr(libc, "mallopt", None)
    if mallopt is None:  # pragma: no cover (glibc always has it)
        return "allocator: left as it is (this C library has no mallopt)"
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    # glibc before 2.35 refuses an mmap threshold above 32 MiB (HEAP_MAX_SIZE / 2): then the most it takes
    kept = next((size for size in (KEPT_BYTES, FALLBACK_BYTES) if mallopt(_M_MMAP_THRESHOLD, size) == 1), None)
    if kept is None or mallopt(_M_TRIM_THRESHOLD, KEPT_BYTES) != 1:
        return "allocator: left as it is (glibc refused the mmap and trim thresholds)"
    return (
        f"allocator: glibc malloc keeps freed blocks up to {kept >> 20} MiB for reuse (mmap and trim thresholds "
        "raised), so an update does not fault its tensors in afresh (set MALLOC_MMAP_THRESHOLD_ to choose otherwise)"
    )
