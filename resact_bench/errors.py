"""The errors resact-bench raises for bad input, as one small hierarchy.

Each message says what was wrong and what would be right:

- ``ResactBenchError``: base of all of them.
- ``UnknownTaskError``: a task name that is not registered (suggests the closest names).
- ``DuplicateTaskError``: registering a name that exists, without ``override=True``.
- ``InvalidOverrideError``: a ``make()`` override or table entry with an unknown key, a wrong type, or a bad value.
- ``SimulatorNotInstalledError``: a known task whose simulator package is missing (names the pip command).
- ``RenderingBackendError``: no headless OpenGL backend works (names the system packages to install).
"""

from __future__ import annotations

__all__ = [
    "ResactBenchError",
    "UnknownTaskError",
    "DuplicateTaskError",
    "InvalidOverrideError",
    "SimulatorNotInstalledError",
    "RenderingBackendError",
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
