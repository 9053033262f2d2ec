"""The errors resact-bench raises for bad input, as one small hierarchy.

Each message says what was wrong and what would be right:

- ``ResactBenchError``: base of all of them.
- ``UnknownTaskError``: a task name that is not registered (suggests the closest names).
- ``DuplicateTaskError``: registering a name that exists, without ``override=True``.
- ``InvalidOverrideError``: a ``make()`` override or table entry with an unknown key, a wrong type, or a bad value.
- ``SimulatorNotInstalledError``: a known task whose simulator package is missing (names the pip command).
- ``RenderingBackendError``: no headless OpenGL backend works (names the system packages to install), or a process
  forked after its parent rendered with MuJoCo would hang (names the start method that works).
- ``InvalidActionError``: an action of the wrong shape or type, or with NaN or infinity (names the action space).
- ``ResetNeededError``: ``step()`` before ``reset()``, or after the episode ended (a ``gymnasium.error.ResetNeeded``).
- ``ClosedEnvError``: ``step()`` or ``reset()`` after ``close()`` (a ``gymnasium.error.ClosedEnvironmentError``).
- ``UnknownPresetError``: a ``--preset`` name that is not defined (lists the presets).
- ``RunDirLockedError``: a run directory that another live process is writing (names its pid, host, start time).
- ``UnsafeLockFileError``: a ``run.lock`` that is a symlink, a FIFO, a device or a hard link (never opened).
- ``ResumeError``: a ``--resume`` of a run that cannot be continued (finished, or results without a checkpoint).
- ``CheckpointError``: a checkpoint that is empty, truncated, corrupted or of an unknown format (says what to do).
- ``DiskFullError``: the disk filled up while a checkpoint or a record was written (names the ``--resume`` step).
- ``NonFiniteLossError``: a training loss became NaN or infinite (names the last good checkpoint).
- ``NonFiniteActionError``: the policy gave a NaN or infinite action while its losses were finite.
- ``AnalysisError``: a run directory or agent an analysis cannot use.
- ``InputError``: a file of a results folder the leaderboard does not read (a symlink out of it, a FIFO, too large).
- ``AgentFileError``: an agent file without a name the library calls (``agent_files.AgentFile``; says which, and what
  it should be).

Import-light (no torch, no NumPy, no gymnasium until one of its two subclasses is used), so the leaderboard and the
sweep can raise and catch these without the learning stack.
"""

from __future__ import annotations

__all__ = [
    "ResactBenchError",
    "UnknownTaskError",
    "DuplicateTaskError",
    "InvalidOverrideError",
    "SimulatorNotInstalledError",
    "RenderingBackendError",
    "InvalidActionError",
    "ResetNeededError",  # noqa: F822 (made on first use, __getattr__)
    "ClosedEnvError",  # noqa: F822
    "UnknownPresetError",
    "RunDirLockedError",
    "UnsafeLockFileError",
    "ResumeError",
    "CheckpointError",
    "DiskFullError",
    "NonFiniteLossError",
    "NonFiniteActionError",
    "AnalysisError",
    "InputError",
    "AgentFileError",
]


class ResactBenchError(Exception):
    """Base class of the errors raised by resact-bench."""


class UnknownTaskError(ResactBenchError, KeyError):
    """A task name that is not in the registry."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class DuplicateTaskError(ResactBenchError, ValueError):
    """A task registered twice without ``override=True``."""


class InvalidOverrideError(ResactBenchError, ValueError):
    """An override or table field that is unknown, of the wrong type, or out of range."""


class SimulatorNotInstalledError(ResactBenchError, ImportError):
    """A registered task whose simulator is not installed."""


class RenderingBackendError(ResactBenchError, RuntimeError):
    """No headless OpenGL backend could be started."""


class InvalidActionError(ResactBenchError, ValueError):
    """An action that is not a finite array of the action space's shape; nothing of it reached the simulator."""


# The two errors that are also Gymnasium's are made on first use (PEP 562): importing gymnasium costs about 250 ms,
# which the leaderboard, the sweep and an agent's first line must not pay.
_GYMNASIUM_ERRORS = {
    "ResetNeededError": (
        "ResetNeeded",
        "``step()`` before the first ``reset()`` or after ``terminated``/``truncated`` without a ``reset()``.",
    ),
    "ClosedEnvError": ("ClosedEnvironmentError", "``step()`` or ``reset()`` on an env that was closed."),
}


def __getattr__(name: str) -> type:
    if name not in _GYMNASIUM_ERRORS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from gymnasium import error as gym_error

    base, doc = _GYMNASIUM_ERRORS[name]
    made = type(name, (ResactBenchError, getattr(gym_error, base)), {"__doc__": doc, "__module__": __name__})
    return globals().setdefault(name, made)  # one class even if two threads get here at once


def __dir__() -> list[str]:
    return sorted({*globals(), *_GYMNASIUM_ERRORS})


class UnknownPresetError(ResactBenchError, ValueError):
    """A ``--preset`` name that is not in ``PRESETS``."""


class RunDirLockedError(ResactBenchError, FileExistsError):
    """A run directory locked by another live process (a run in progress)."""


class UnsafeLockFileError(ResactBenchError, OSError):
    """``run.lock`` is not a regular file of its own (a symlink, a FIFO, a device, a hard link): never opened."""


class ResumeError(ResactBenchError, FileExistsError):
    """``--resume`` found a run directory that cannot be continued (results but no checkpoint, or a finished run)."""


class CheckpointError(ResactBenchError, ValueError):
    """A checkpoint file that cannot be trusted: empty, cut short, bytes changed, or of an unknown format."""


class DiskFullError(ResactBenchError, OSError):
    """No space was left on the device while a checkpoint or a record was written; the message names the folder and
    the env step ``--resume`` continues from."""


class NonFiniteLossError(ResactBenchError, FloatingPointError):
    """A training loss became NaN or infinite."""


class NonFiniteActionError(ResactBenchError, FloatingPointError):
    """The policy gave a NaN or infinite action while its losses were still finite."""


class AnalysisError(ResactBenchError, ValueError):
    """A run directory or agent that an analysis cannot use; the message is one line saying what would work."""


class InputError(ResactBenchError, ValueError):
    """A file of the input tree that is not read: why, in words (the caller names the file)."""


class AgentFileError(ResactBenchError, TypeError):
    """An agent file that lacks a name of ``resact_bench.agent_files.AgentFile``."""
