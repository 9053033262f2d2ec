"""Stopping a training run without losing it: SIGINT (Ctrl-C) and SIGTERM keep the work and say how to go on.

- ``StopSignals``: handlers for SIGINT and SIGTERM. The first signal only asks the run to stop (``requested``: the
  signal's number) and prints what happens next, which the run supplies (``TrainingRun`` finishes the episode, takes
  a checkpoint there, writes its records and exits 130 or 143). A second signal, or one while nothing is yet worth
  saving, stops at once (``os._exit``): one line saying what was kept, no traceback, and none of the EGL contexts'
  errors at interpreter exit. While ``critical()`` is held (a checkpoint being written) a second signal waits for it.
  Installed only in a script's main thread: a notebook keeps its Ctrl-C, which interrupts a cell.
- ``resume_command(argv)``: the command line that resumes this run: the same flags, ``--resume`` added,
  ``--overwrite`` dropped.
- ``exit_status(signum)``: 128 + the signal's number, the shell's convention (130 for SIGINT, 143 for SIGTERM).

Why: a checkpoint of a run is only exact at an episode boundary (the next episode starts from a seeded reset; the
simulator's state mid-episode is not saved), so a signal cannot simply raise where it lands, as ``KeyboardInterrupt``
does: that left a traceback, a run that could not be resumed, and before the first update a deleted run directory.
"""

from __future__ import annotations

import contextlib
import os
import shlex
import signal
import sys
from collections.abc import Callable, Iterator, Sequence
from typing import Any

__all__ = ["StopSignals", "exit_status", "resume_command", "signal_name"]

SIGNALS = (signal.SIGINT, signal.SIGTERM)


def exit_status(signum: int) -> int:
    """The exit status of a process stopped by signal ``signum``: 128 + its number (130: SIGINT, 143: SIGTERM)."""
    return 128 + int(signum)


def signal_name(signum: int) -> str:
    """``"SIGINT (Ctrl-C)"``, ``"SIGTERM"``."""
    name = signal.Signals(signum).name
    return f"{name} (Ctrl-C)" if signum == signal.SIGINT else name


def resume_command(argv: Sequence[str] | None = None, python: str = "python") -> str:
    """The command that resumes the run started by ``argv`` (``sys.argv``): the same flags, ``--resume`` added once,
    ``--overwrite`` dropped (it would move the run aside, and a resume refuses it).

    Example:
        >>> resume_command(["agents/rad.py", "--env", "dmc/finger_spin", "--overwrite", "--out-dir", "my runs"])
        "python agents/rad.py --env dmc/finger_spin --out-dir 'my runs' --resume"
    """
    script, *args = list(sys.argv if argv is None else argv)
    dropped = {"--overwrite", "--no-overwrite", "--resume", "--no-resume"}
    kept = [arg for arg in args if arg not in dropped and not arg.startswith(("--overwrite=", "--resume="))]
    return shlex.join([python, script, *kept, "--resume"])


class StopSignals:
    """SIGINT and SIGTERM handlers for one run (see the module's docstring); ``restore()`` puts the old ones back.

    Args:
        on_request: Called (in the signal handler) with the signal's number at the first signal, while the run can
            stop cleanly; returns the line to print (what happens next, how long it takes, that a second signal stops
            at once).
        on_hard_stop: Called at the second signal (or the first one while ``graceful`` is False); returns the line to
            print before ``os._exit``: what was kept (the last checkpoint) and how to go on.
    """

    def __init__(self, on_request: Callable[[int], str], on_hard_stop: Callable[[int], str]):
        self.requested: int | None = None
        self.graceful = False  # False until the run can stop cleanly (TrainingRun.start): a signal stops at once
        self._on_request, self._on_hard_stop = on_request, on_hard_stop
        self._critical = 0
        self._hard_pending: int | None = None
        self._previous: dict[int, Any] = {}
        if not getattr(sys.modules.get("__main__"), "__file__", None):
            return  # an interactive session (a notebook's kernel): its Ctrl-C interrupts a cell, it does not end it
        for signum in SIGNALS:
            try:
                self._previous[signum] = signal.signal(signum, self._handle)
            except ValueError:  # not the main thread (a run inside a sweep's worker thread): leave signals alone
                break

    @property
    def installed(self) -> bool:
        return bool(self._previous)

    def _handle(self, signum: int, frame: Any) -> None:
        if self.requested is None and self.graceful:
            self.requested = signum
            _say(self._on_request(signum))
            return
        if self._critical:  # a checkpoint is being written: stop right after it
            self._hard_pending = signum
            return
        self.hard_stop(signum)

    def hard_stop(self, signum: int) -> None:
        """Print what was kept and end the process now, with 128 + ``signum``."""
        try:
            line = self._on_hard_stop(signum)
        except Exception as err:  # never a traceback from here
            line = f"{signal_name(signum)}: stopped ({type(err).__name__} while saying what was kept: {err})"
        _say(line)
        os._exit(exit_status(signum))

    @contextlib.contextmanager
    def critical(self) -> Iterator[None]:
        """A second signal during this block (a checkpoint being written) stops the run right after it."""
        self._critical += 1
        try:
            yield
        finally:
            self._critical -= 1
        if not self._critical and self._hard_pending is not None:
            self.hard_stop(self._hard_pending)

    def restore(self) -> None:
        """Put back the handlers found at construction."""
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        self._previous = {}


def _say(line: str) -> None:
    """One line on stderr, on a line of its own: the progress bar before it ends with a carriage return, not a newline
    (on a terminal and in a log alike)."""
    try:
        sys.stdout.flush()
        sys.stderr.write(f"\n{line}\n")
        sys.stderr.flush()
    except (OSError, ValueError):  # a closed or broken stderr: nothing to say it on
        pass
