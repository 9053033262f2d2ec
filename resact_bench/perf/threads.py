"""CPU thread policy of a training run: torch's intra-op threads and OpenMP's waiting, so that runs sharing cores
do not collapse.

torch's CPU ops run on OpenMP (libgomp), whose idle threads spin by default. When another process holds a core, every
parallel region waits for a descheduled thread while its partner spins out the scheduler slice: runs sharing cores
then take several times their fair share, and passive waiting avoids it (``benchmarks/README.md``, "Shared cores",
has the measurements behind this policy).

The policy, two calls:

- ``set_openmp_env()``: **first thing, before ``import torch``** (libgomp reads its settings once, when torch loads
  it): ``OMP_WAIT_POLICY=PASSIVE`` in the environment, so that idle OpenMP threads sleep instead of spinning, unless
  the environment already sets ``OMP_WAIT_POLICY`` or ``GOMP_SPINCOUNT``. Imports nothing heavy; safe to call more
  than once; child processes inherit it.
- ``configure_threads(device, requested=None) -> str``: after ``import torch``, before the first torch op of the
  run: sets torch's intra-op thread count and returns one line saying what and why, to print. ``requested`` (a
  ``--threads`` flag) wins; else ``OMP_NUM_THREADS`` from the environment; else, on a CPU device, all the cores this
  process may use when OpenMP waits passively, and 1 thread when it spins (``set_openmp_env`` came too late), since a
  spinning pool of 2 is what collapses; on a CUDA device 1 thread (the learner runs on the GPU; several runs on one
  machine then do not oversubscribe its cores; a choice, not measured here, where no GPU was lent).

In an agent file or its scaffolding::

    from resact_bench.perf.threads import configure_threads, set_openmp_env
    set_openmp_env()                            # before anything imports torch
    import torch
    ...
    print(configure_threads(device, requested))  # once the device is known, before building the networks

``policy_env(device)`` gives the environment variables that reproduce the policy in a subprocess that does not call
these functions (the benchmarks use it on agents). ``set_threads(num_threads, interop_threads)`` sets torch's counts
with clear errors; ``thread_settings()`` records what is in force (a run's ``provenance.json``, the benchmarks).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping
from typing import Any

from resact_bench.perf.hardware import available_cores, load_average

__all__ = [
    "WAIT_ENV",
    "configure_threads",
    "openmp_waits_passively",
    "policy_env",
    "set_openmp_env",
    "set_threads",
    "thread_settings",
]

WAIT_ENV = ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")
"""Environment variables that decide how libgomp's idle threads wait; read once, when libgomp loads."""

# Whether set_openmp_env() put OMP_WAIT_POLICY=PASSIVE in the environment, and whether libgomp was loaded then.
_set_by_us: bool = False
_set_too_late: bool = False


def _libgomp_loaded() -> bool:
    """Whether GNU OpenMP is mapped into this process already (then its wait policy is fixed)."""
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as maps:
            return any("libgomp" in line for line in maps)
    except OSError:  # pragma: no cover (no procfs): torch loads libgomp with itself
        return "torch" in sys.modules


def set_openmp_env() -> bool:
    """``OMP_WAIT_POLICY=PASSIVE`` unless ``OMP_WAIT_POLICY`` or ``GOMP_SPINCOUNT`` is set; call before importing torch.

    Returns whether the environment now asks for passive waiting. Calling it after torch (or anything else that loads
    libgomp) was imported still sets the variable for child processes, but not for this one: ``configure_threads``
    then knows, and says so.
    """
    global _set_by_us, _set_too_late
    if not any(name in os.environ for name in WAIT_ENV):
        os.environ["OMP_WAIT_POLICY"] = "PASSIVE"
        _set_by_us, _set_too_late = True, _libgomp_loaded()
    return os.environ.get("OMP_WAIT_POLICY", "").strip().upper() == "PASSIVE"


def openmp_waits_passively() -> bool:
    """Whether this process's OpenMP threads sleep when idle: ``OMP_WAIT_POLICY=PASSIVE`` was in the environment when
    libgomp loaded (set by ``set_openmp_env`` before that, or from outside the process), or ``GOMP_SPINCOUNT=0``.

    A variable found in the environment that ``set_openmp_env`` did not set is taken to have been there at start.
    """
    if _set_by_us:
        return not _set_too_late
    if os.environ.get("OMP_WAIT_POLICY", "").strip().upper() == "PASSIVE":
        return True
    return os.environ.get("GOMP_SPINCOUNT", "").strip() == "0"


def _device_type(device: Any) -> str:
    return getattr(device, "type", None) or str(device).split(":")[0]


def _check_requested(requested: int | None) -> int | None:
    if requested is not None and (isinstance(requested, bool) or not isinstance(requested, int) or requested < 1):
        raise ValueError(f"configure_threads: requested must be an int >= 1 or None, got {requested!r}")
    return requested


def _from_env(environ: Mapping[str, str]) -> int | None:
    value = environ.get("OMP_NUM_THREADS", "").strip()
    return int(value) if value.isdigit() and int(value) >= 1 else None


def _choose(device: Any, requested: int | None, passive: bool, environ: Mapping[str, str]) -> tuple[int, str]:
    """The intra-op thread count, and why."""
    cores = available_cores()
    wait = "passive OpenMP waiting" if passive else "spinning OpenMP threads"
    if requested is not None:
        return requested, f"as requested, {wait}"
    env_threads = _from_env(environ)
    if env_threads is not None:
        return env_threads, f"OMP_NUM_THREADS={env_threads} from the environment, {wait}"
    if _device_type(device) == "cuda":
        return 1, (
            "the learner runs on the GPU: 1 thread for the host's small ops keeps runs sharing this machine's "
            f"{cores} cores from oversubscribing them"
        )
    if passive or cores == 1:
        return cores, (
            f"the {cores} cores this process may use, with passive OpenMP waiting "
            "(OMP_WAIT_POLICY=PASSIVE): a job sharing these cores costs a fair share, not a collapse"
        )
    how = (
        "torch was loaded before resact_bench.perf.threads.set_openmp_env()"
        if _set_by_us
        else "OMP_WAIT_POLICY is not PASSIVE"
    )
    return 1, (
        f"1 of {cores} cores: OpenMP threads spin-wait here ({how}), and {cores} spinning threads make runs "
        "sharing these cores several times slower; set OMP_WAIT_POLICY=PASSIVE before torch loads to use them "
        "all"
    )


def configure_threads(device: Any = "cpu", requested: int | None = None) -> str:
    """Set torch's intra-op threads for a run on ``device`` (the module's docstring has the policy); return why, as
    one line to print (``"torch threads: N (reason)"``).

    Call after ``import torch`` and before the run's first torch op; ``set_openmp_env()`` belongs before the import.

    Raises:
        ValueError: ``requested`` is not an int >= 1 or None.
    """
    import torch

    requested = _check_requested(requested)
    passive = openmp_waits_passively()
    threads, reason = _choose(device, requested, passive, os.environ)
    torch.set_num_threads(threads)
    return f"torch threads: {torch.get_num_threads()} ({reason})"


def policy_env(
    device: Any = "cpu", requested: int | None = None, environ: Mapping[str, str] | None = None
) -> dict[str, str]:
    """The environment variables that give a subprocess the thread policy without calling these functions:
    ``OMP_WAIT_POLICY=PASSIVE`` (unless ``environ`` decides the waiting already) and ``OMP_NUM_THREADS``, as
    ``set_openmp_env`` then ``configure_threads(device, requested)`` would choose them there.

    Example:
        >>> policy_env("cpu", environ={})["OMP_WAIT_POLICY"]
        'PASSIVE'
    """
    environ = dict(os.environ if environ is None else environ)
    requested = _check_requested(requested)
    out: dict[str, str] = {}
    if not any(name in environ for name in WAIT_ENV):
        out["OMP_WAIT_POLICY"] = "PASSIVE"
    merged = {**environ, **out}
    passive = (
        merged.get("OMP_WAIT_POLICY", "").strip().upper() == "PASSIVE"
        or merged.get("GOMP_SPINCOUNT", "").strip() == "0"
    )
    threads, _ = _choose(device, requested, passive, merged)
    out["OMP_NUM_THREADS"] = str(threads)
    return out


def set_threads(num_threads: int | None = None, interop_threads: int | None = None) -> tuple[int, int]:
    """Set torch's intra-op (``torch.set_num_threads``) and inter-op thread counts; None leaves one as it is.

    Returns the counts in force afterwards. torch fixes the inter-op pool at its first parallel op: asking for another
    count after that raises ``RuntimeError`` saying so (asking for the current count is fine). Which counts: at most
    the cores this process may use; on shared cores, with passive OpenMP waiting (the module's docstring).
    """
    import torch

    for name, value in (("num_threads", num_threads), ("interop_threads", interop_threads)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
            raise ValueError(f"set_threads: {name} must be an int >= 1 or None, got {value!r}")
    if num_threads is not None:
        torch.set_num_threads(num_threads)
    if interop_threads is not None and interop_threads != torch.get_num_interop_threads():
        try:
            torch.set_num_interop_threads(interop_threads)
        except RuntimeError as err:
            raise RuntimeError(
                f"set_threads: cannot change torch's inter-op threads from {torch.get_num_interop_threads()} to "
                f"{interop_threads}: torch fixes them at the first parallel op; call set_threads before any torch work "
                f"({err})"
            ) from None
    return torch.get_num_threads(), torch.get_num_interop_threads()


# Environment variables that steer CPU threads, read by libraries at load time (OpenMP, MKL, Mesa's llvmpipe).
_THREAD_ENV = (
    "OMP_NUM_THREADS",
    "OMP_WAIT_POLICY",
    "GOMP_SPINCOUNT",
    "KMP_BLOCKTIME",
    "MKL_NUM_THREADS",
    "LP_NUM_THREADS",
)


def thread_settings() -> dict[str, Any]:
    """torch's thread counts, the cores this process may use, the load average, and the threading environment
    variables (None where unset): what a timing needs beside it.

    Example:
        >>> import torch
        >>> settings = thread_settings()
        >>> settings["torch_threads"] == torch.get_num_threads(), "OMP_WAIT_POLICY" in settings["env"]
        (True, True)
    """
    import torch

    return {
        "torch_threads": torch.get_num_threads(),
        "torch_interop_threads": torch.get_num_interop_threads(),
        "available_cores": available_cores(),
        "loadavg": load_average(),
        "env": {name: os.environ.get(name) for name in _THREAD_ENV},
    }
