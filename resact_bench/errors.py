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
- ``RunDirLockedError``: a run directory that another live process is writing (names its pid, host, start time).
- ``CheckpointError``: a checkpoint that is empty, truncated, corrupted or of an unknown format (says what to do).
- ``AgentFileError``: an agent file without a name the library calls (``agent_files.AgentFile``; says which, and what
  it should be).
"""

from __future__ import annotations

import gymnasium as gym

__all__ = [
    "ResactBenchError",
    "UnknownTaskError",
    "DuplicateTaskError",
    "InvalidOverrideError",
    "SimulatorNotInstalledError",
    "RenderingBackendError",
    "InvalidActionError",
    "ResetNeededError",
    "ClosedEnvError",
    "RunDirLockedError",
    "CheckpointError",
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


class ResetNeededError(ResactBenchError, gym.error.ResetNeeded):
    """``step()`` before the first ``reset()`` or after ``terminated``/``truncated`` without a ``reset()``."""


class ClosedEnvError(ResactBenchError, gym.error.ClosedEnvironmentError):
    """``step()`` or ``reset()`` on an env that was closed."""


class RunDirLockedError(ResactBenchError, FileExistsError):
    """A run directory locked by another live process (a run in progress)."""


class CheckpointError(ResactBenchError, ValueError):
    """A checkpoint file that cannot be trusted: empty, cut short, bytes changed, or of an unknown format."""


class AgentFileError(ResactBenchError, TypeError):
    """An agent file that lacks a name of ``resact_bench.agent_files.AgentFile``."""
