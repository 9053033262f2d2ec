"""How the benchmarks time a call: blocks of calls after one warm-up call, the best and the median block, and the CPU
time the process used beside the wall time (``benchmarks/README.md``, "How the timings are taken").

- ``blocks(fn, repeats, number)``: the seconds per call and CPU seconds per call of each block.
- ``measure(fn, repeats, number=None)``: the best and median block (``timeit``'s convention) and ``cores_used``.
- ``measure_interleaved({name: fn}, repeats)``: ``measure`` for figures compared with each other, blocks in turn.
- ``torch_threads(n)``: run a block of code with ``n`` torch intra-op threads; ``thread_counts(quick)``: which.

Imports no torch at load: ``shared_cores.py`` sets each worker's thread variables before torch starts.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["blocks", "measure", "measure_interleaved", "thread_counts", "torch_threads"]


def _calls_per_block(fn: Callable[[], Any], number: int | None, target_s: float) -> int:
    """Make the warm-up call; ``number``, or enough calls for a block to last about ``target_s``."""
    start = time.perf_counter()
    fn()
    first = time.perf_counter() - start
    return number or max(1, min(10_000, math.ceil(target_s / max(first, 1e-9))))


def _block(fn: Callable[[], Any], number: int) -> tuple[float, float]:
    start, start_cpu = time.perf_counter(), time.process_time()
    for _ in range(number):
        fn()
    return (time.perf_counter() - start) / number, (time.process_time() - start_cpu) / number


def _blocks(fn: Callable[[], Any], repeats: int, number: int) -> tuple[list[float], list[float]]:
    timed = [_block(fn, number) for _ in range(repeats)]
    return [wall for wall, _ in timed], [cpu for _, cpu in timed]


def blocks(fn: Callable[[], Any], repeats: int, number: int) -> tuple[list[float], list[float]]:
    """Wall and CPU seconds per call of ``fn`` in each of ``repeats`` blocks of ``number`` calls (one warm-up call
    first). CPU time is this process's, all threads (torch's, llvmpipe's)."""
    fn()  # warm-up
    return _blocks(fn, repeats, number)


def _summary(wall: list[float], cpu: list[float], repeats: int, number: int) -> dict[str, Any]:
    best = int(np.argmin(wall))
    return {
        "best_s": wall[best],
        "median_s": float(np.median(wall)),
        "repeats": repeats,
        "number": number,
        "cores_used": cpu[best] / wall[best],
    }  # process CPU time (all threads) / wall time, in the best block


def measure(fn: Callable[[], Any], repeats: int, number: int | None = None, target_s: float = 0.2) -> dict[str, Any]:
    """Best and median over ``repeats`` blocks of the mean seconds per call of ``fn`` (one warm-up call first).

    ``number`` calls per block; None: enough calls for a block to last about ``target_s`` (from the warm-up's time).
    ``cores_used``: this process's CPU time (all its threads: torch's, llvmpipe's) over wall time, in the best block.
    """
    number = _calls_per_block(fn, number, target_s)
    return _summary(*_blocks(fn, repeats, number), repeats, number)


def measure_interleaved(
    fns: dict[str, Callable[[], Any]], repeats: int, number: int | None = None, target_s: float = 0.2
) -> dict[str, dict[str, Any]]:
    """``measure`` for several functions compared with each other, their blocks taken in turn (a, b, c, a, b, c ...):
    on a shared machine the load drifts, and interleaving spreads the drift over all of them alike."""
    numbers = {name: _calls_per_block(fn, number, target_s) for name, fn in fns.items()}  # warm-up, calls per block
    wall: dict[str, list[float]] = {name: [] for name in fns}
    cpu: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            w, c = _block(fn, numbers[name])
            wall[name].append(w)
            cpu[name].append(c)
    return {name: _summary(wall[name], cpu[name], repeats, numbers[name]) for name in fns}


def thread_counts(quick: bool) -> list[int]:
    """torch intra-op thread counts to measure: the current count, and 1 beside it (not in --quick)."""
    import torch

    current = torch.get_num_threads()
    return [current] if quick else sorted({current, 1}, reverse=True)


class torch_threads:
    """``with torch_threads(n):`` run with ``n`` intra-op threads, then restore the count."""

    def __init__(self, n: int) -> None:
        self.n = n

    def __enter__(self) -> None:
        import torch

        self.before = torch.get_num_threads()
        torch.set_num_threads(self.n)

    def __exit__(self, *exc: object) -> None:
        import torch

        torch.set_num_threads(self.before)
