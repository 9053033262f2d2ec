"""Shared helpers of the agent tests: the agent files, importing one as a module, running one as a subprocess."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from resact_bench import agent_files
from resact_bench.agent_files import AGENTS, AGENTS_DIR  # noqa: F401 (AGENTS: the roster the agent tests share)

REPO = Path(__file__).resolve().parents[2]

_modules: dict[str, object] = {}


def load_agent(name: str):
    """``agents/<name>.py`` imported as a module (``agent_files.load_agent``: its ``__main__`` block does not run),
    once per test session."""
    if name not in _modules:
        _modules[name] = agent_files.load_agent(name)
    return _modules[name]


@pytest.fixture(scope="session")
def agent():
    """``agent("rad_resact")``: the imported agent file."""
    return load_agent


def run_agent(name: str, flags: list[str], *, timeout: float = 300, threads: int | None = None):
    """Run ``python agents/<name>.py <flags>`` from the repository root; return the CompletedProcess."""
    env = dict(os.environ)
    if threads is not None:  # torch reads it at start: one intra-op thread per run when runs share the CPU
        env["OMP_NUM_THREADS"] = env["MKL_NUM_THREADS"] = str(threads)
    return subprocess.run(
        [sys.executable, str(AGENTS_DIR / f"{name}.py"), *flags],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


@pytest.fixture(scope="session")
def agent_runner():
    """``agent_runner("rad", ["--env", ...])``: run an agent file as a subprocess (``run_agent``)."""
    return run_agent
