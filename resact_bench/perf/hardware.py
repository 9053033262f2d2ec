"""What this machine is: its CPU, the cores this process may use, its load, its GPUs. One module, so the thread policy,
the bf16 choice, a run's ``provenance.json`` and the benchmarks' ``machine`` records read the machine the same way.

- ``cpu_model()``: the CPU's model name.
- ``cpu_flags()``: its feature flags (``avx512_bf16``, ``amx_bf16``, ...), None where unreadable.
- ``available_cores()``: the cores this process may run on; ``logical_cores()``: the machine's.
- ``load_average()``: the 1, 5 and 15 minute load averages.
- ``gpu_names()``: the CUDA devices torch sees.

Imports nothing heavy (torch only inside ``gpu_names``): ``resact_bench.perf.threads`` reads it before torch loads.
"""

from __future__ import annotations

import os
import platform

__all__ = ["available_cores", "cpu_flags", "cpu_model", "gpu_names", "load_average", "logical_cores"]

_CPUINFO = "/proc/cpuinfo"


def cpu_model() -> str:
    """The CPU model name (``/proc/cpuinfo``, else ``platform``)."""
    try:
        with open(_CPUINFO) as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown CPU"


def cpu_flags() -> frozenset[str] | None:
    """The CPU feature flags from ``/proc/cpuinfo`` (``flags`` on x86, ``Features`` on Arm); None where unreadable."""
    try:
        with open(_CPUINFO) as f:
            for line in f:
                key, _, value = line.partition(":")
                if key.strip() in ("flags", "Features"):
                    return frozenset(value.split())
    except OSError:
        pass
    return None


def available_cores() -> int:
    """CPU cores this process may run on (its affinity mask where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover (macOS, Windows)
        return os.cpu_count() or 1


def logical_cores() -> int | None:
    """The machine's logical cores (``os.cpu_count()``; None where it cannot tell), whatever this process may use."""
    return os.cpu_count()


def load_average() -> list[float] | None:
    """The 1, 5 and 15 minute load averages, rounded (None where the OS has none): beside every timing, since on
    shared cores a figure is only as good as the load it was taken under."""
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except (OSError, AttributeError):  # pragma: no cover (Windows)
        return None


def gpu_names() -> list[str]:
    """The names of the CUDA devices torch sees (empty without CUDA)."""
    import torch

    return (
        [torch.cuda.get_device_name(i) for i in range(torch.cuda.device_count())] if torch.cuda.is_available() else []
    )
