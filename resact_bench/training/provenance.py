"""Where and with what something ran: git, host, CPU and GPU, threads, package versions. One module, so a run's
``provenance.json`` and a benchmark's ``machine`` record state the same facts the same way.

- ``git_state(directory)``: ``git_commit`` and ``git_dirty`` of the checkout holding ``directory``.
- ``package_version(name)`` / ``resact_bench_version()``: installed distribution versions.
- ``host()``: ``hostname``, ``cpu`` (the model name) and ``python``.
- ``device_facts(device)``: torch version, device, its GPU, bf16 support.
- ``threads()``: torch's thread counts, usable cores, load average, threading variables.
- ``perf.allocator.applied_policy()`` (in ``run_provenance``): whether freed tensor memory is kept for reuse.
- ``precision_of(bf16, device)``: the update's precision for a ``--bf16`` choice, and why.
- ``run_provenance(device, source, bf16)``: the content of a run's ``provenance.json`` (``docs/run_records.md``).
- ``utc_now()``: the timestamp format of every run record.

The machine itself is probed by ``resact_bench.perf.hardware``, as the thread policy and the bf16 choice probe it.
torch (and ``resact_bench.perf.precision``) is imported only inside the functions that report device facts, so
importing this module needs no learning stack: ``records`` and the leaderboard stay torch-free.
"""

from __future__ import annotations

import datetime
import importlib.metadata
import platform
import socket
import subprocess
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from resact_bench.perf.allocator import applied_policy
from resact_bench.perf.hardware import cpu_model
from resact_bench.training.records import SCHEMA_VERSION

if TYPE_CHECKING:
    import torch

__all__ = [
    "git_state",
    "package_version",
    "resact_bench_version",
    "host",
    "device_facts",
    "threads",
    "precision_of",
    "run_provenance",
    "utc_now",
]


def utc_now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="milliseconds")


def _git(directory: Path, *args: str) -> str | None:
    try:
        out = subprocess.run(
            ["git", "-C", str(directory), *args], capture_output=True, text=True, timeout=10, check=False
        )
    except (OSError, subprocess.SubprocessError):  # no git, or it hung
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def git_state(directory: str | Path) -> dict[str, Any]:
    """``git_commit`` (``HEAD`` of the checkout holding ``directory``, a file or folder; None outside one or without
    git) and ``git_dirty`` (tracked files differ from it; untracked files do not count; None without a commit)."""
    directory = Path(directory)
    directory = directory if directory.is_dir() else directory.parent
    commit = _git(directory, "rev-parse", "HEAD")
    status = _git(directory, "status", "--porcelain", "--untracked-files=no") if commit else None
    return {"git_commit": commit, "git_dirty": None if status is None else bool(status)}


def package_version(name: str) -> str | None:
    """The installed version of distribution ``name`` (e.g. ``"dm-control"``); None if it is not installed."""
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


def resact_bench_version() -> str:
    """This package's version: the installed distribution's, else (a checkout on ``sys.path``) ``__version__``."""
    root = sys.modules["resact_bench"]  # imported before any of its submodules, this one included

    return package_version("resact-bench") or getattr(root, "__version__", "unknown")


def host() -> dict[str, Any]:
    """``hostname``, ``cpu`` (the model name: ``/proc/cpuinfo``, else ``platform``) and ``python``."""
    return {"hostname": socket.gethostname(), "cpu": cpu_model(), "python": platform.python_version()}


def device_facts(device: str | torch.device) -> dict[str, Any]:
    """``torch_version``, ``device``, ``gpu`` (its name; None on CPU), and what ``--bf16 auto`` would decide there:
    ``bf16_supported`` and ``bf16_reason`` (``resact_bench.perf.precision.bf16_support``)."""
    import torch

    from resact_bench.perf.precision import bf16_support

    device = torch.device(device)
    supported, reason = bf16_support(device)
    return {
        "torch_version": torch.__version__,
        "device": str(device),
        "gpu": torch.cuda.get_device_name(device) if device.type == "cuda" else None,
        "bf16_supported": supported,
        "bf16_reason": reason,
    }


def threads() -> dict[str, Any]:
    """torch's intra- and inter-op threads, the cores this process may use, the load average and the threading
    environment variables (``resact_bench.perf.threads.thread_settings``): what a timing needs beside it."""
    from resact_bench.perf.threads import thread_settings

    return thread_settings()


def precision_of(bf16: str | None, device: str | torch.device) -> tuple[str, str]:
    """``("fp32" or "bf16", why)`` for a ``--bf16`` choice on ``device``; None: an agent without the flag (fp32)."""
    if bf16 is None:
        return "fp32", "the agent has no --bf16 flag"
    from resact_bench.perf.precision import precision

    dtype, reason = precision(bf16, device)
    return str(dtype).removeprefix("torch.").replace("bfloat16", "bf16").replace("float32", "fp32"), reason


def run_provenance(device: str | torch.device, source: str | Path, bf16: str | None = None) -> dict[str, Any]:
    """A run's ``provenance.json``: where and with what it ran. ``source`` is a file or folder in the git checkout to
    describe (the agent file); ``bf16`` the run's ``--bf16`` choice (None: an agent without the flag, fp32)."""
    return {
        "schema": SCHEMA_VERSION,
        **git_state(source),
        "resact_bench_version": resact_bench_version(),
        **host(),
        **device_facts(device),
        # the update's precision this run chose (--bf16; fp32 by default), and the threads torch runs with
        **dict(zip(("precision", "precision_reason"), precision_of(bf16, device))),
        "threads": threads(),
        "allocator": applied_policy(),  # resact_bench.perf.allocator: whether freed tensor memory is kept for reuse
        "started_at": utc_now(),
        "argv": list(sys.argv),
    }
