"""Whether a faster setting computes what fp32 computes: the one comparison the library, its tests and the benchmarks
(``bench.py``'s learner check, ``gpu_check.py``'s CUDA numerics) judge a setting by.

- ``TOLERANCES`` / ``tolerance(dtype)``: the ``(rtol, atol)`` each precision is held to.
- ``compare_outputs(ref, got, rtol, atol, setting)``: two results of the same computation (tensors or numbers, alone
  or in tuples, lists, dicts), compared element by element (``FastPathCheck``).
- ``check_against_fp32(fn, inputs, rtol=..., atol=...)``: run ``fn`` in plain fp32 and in a fast setting on the same
  inputs and the same random draws, then ``compare_outputs``.

Why: a faster update is only worth having if its losses match fp32's to a stated tolerance.

Example:
    >>> import torch
    >>> from resact_bench.perf.fastpath import select_fast_path
    >>> conv = torch.nn.Conv2d(3, 4, 3)
    >>> x = torch.rand(2, 3, 8, 8)
    >>> check = check_against_fp32(lambda x: conv(x).square().mean(), (x,), rtol=1e-4, atol=1e-6,
    ...                            fast=select_fast_path("cpu", bf16="off"), modules=(conv,))
    >>> check.passed, check.setting
    (True, 'channels_last')
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from typing import Any

import torch

from resact_bench.perf.fastpath import FastPath, select_fast_path

__all__ = ["TOLERANCES", "FastPathCheck", "check_against_fp32", "compare_outputs", "tolerance"]

TOLERANCES: dict[str, tuple[float, float]] = {
    "fp32": (1e-3, 1e-5),  # another layout or device: summation order only (~1e-6 relative), grown by two Adam steps
    "tf32": (2e-2, 1e-3),  # 10-bit mantissa in matmuls and convolutions
    "bf16": (5e-2, 1e-2),  # 8-bit mantissa (~4e-3 relative per op)
}
"""``(rtol, atol)`` of ``torch.allclose`` on every loss, per precision."""


def tolerance(dtype: torch.dtype) -> tuple[float, float]:
    """``TOLERANCES`` for a setting's autocast dtype: fp32's for ``torch.float32``, bf16's for a 16-bit one."""
    return TOLERANCES["fp32"] if dtype == torch.float32 else TOLERANCES["bf16"]


@dataclasses.dataclass(frozen=True)
class FastPathCheck:
    """The outcome of ``compare_outputs``: per output, the largest absolute and relative differences."""

    passed: bool
    """Every element of every output satisfies ``|fast - ref| <= atol + rtol * |ref|`` (``torch.allclose``), and
    none is NaN or infinite where the other is not."""
    max_abs_diff: float
    max_rel_diff: float
    """max over all elements of ``|fast - ref| / |ref|`` (0 where both are 0, inf where only ``ref`` is 0)."""
    max_norm_rel_diff: float
    """max over outputs of ``||fast - ref|| / ||ref||`` (Euclidean norms over the output's elements): the figure to
    read for gradients and other vectors, where elements near 0 make the element-wise ratio meaningless."""
    outputs: dict[str, dict[str, float]]
    """Name -> ``{"ref": <mean of ref>, "fast": <mean of fast>, "max_abs_diff", "max_rel_diff", "norm_rel_diff",
    "passed"}``."""
    rtol: float
    atol: float
    setting: str
    """The compared setting's name, e.g. ``channels_last+bf16``."""

    def __str__(self) -> str:
        rows = ", ".join(
            f"{k}: rel {v['max_rel_diff']:.2e}, norm rel {v['norm_rel_diff']:.2e}" for k, v in self.outputs.items()
        )
        verdict = "passed" if self.passed else "FAILED"
        return (
            f"{self.setting} vs fp32 {verdict} (rtol {self.rtol:g}, atol {self.atol:g}): max rel diff "
            f"{self.max_rel_diff:.2e}, max abs diff {self.max_abs_diff:.2e}, max norm rel diff "
            f"{self.max_norm_rel_diff:.2e} [{rows}]"
        )

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _named_outputs(value: Any, prefix: str = "") -> dict[str, torch.Tensor]:
    """Flatten a tensor / number / tuple / list / dict result into ``name -> float64 tensor``."""
    if isinstance(value, torch.Tensor):
        return {prefix or "output": value.detach().to(torch.float64).cpu()}
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return {prefix or "output": torch.tensor(float(value), dtype=torch.float64)}
    if isinstance(value, Mapping):
        out = {}
        for key, item in value.items():
            out.update(_named_outputs(item, f"{prefix}.{key}" if prefix else str(key)))
        return out
    if isinstance(value, (tuple, list)):
        out = {}
        for i, item in enumerate(value):
            out.update(_named_outputs(item, f"{prefix}[{i}]" if prefix else f"[{i}]"))
        return out
    raise TypeError(
        f"check_against_fp32: fn must return tensors or numbers (alone, or in a tuple, list or dict), got "
        f"{type(value).__name__}"
    )


def _check_tolerance(rtol: float, atol: float) -> None:
    for name, value in (("rtol", rtol), ("atol", atol)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or value < 0:
            raise ValueError(f"check_against_fp32: {name} must be a number >= 0, got {value!r}")


def compare_outputs(ref: Any, got: Any, rtol: float, atol: float, setting: str = "fast") -> FastPathCheck:
    """Compare ``got`` with the reference ``ref`` element by element (``torch.allclose(got, ref, rtol, atol)``).

    ``ref`` and ``got`` are results of the same computation: a tensor or number, or a tuple, list or dict of them
    (outputs are named by key/position, e.g. ``[1].losses/actor_loss``), with the same names and shapes.

    Raises:
        ValueError: A tolerance is negative, or the two results differ in their names or shapes.
    """
    _check_tolerance(rtol, atol)
    ref, got = _named_outputs(ref), _named_outputs(got)
    if ref.keys() != got.keys():
        raise ValueError(f"check_against_fp32: fn returned {sorted(ref)} in fp32 but {sorted(got)} in the fast setting")
    outputs, passed, max_abs, max_rel, max_norm = {}, True, 0.0, 0.0, 0.0
    for name, r in ref.items():
        g = got[name]
        if r.shape != g.shape:
            raise ValueError(
                f"check_against_fp32: output {name} has shape {tuple(r.shape)} in fp32, {tuple(g.shape)} fast"
            )
        diff = (g - r).abs()
        both_zero = (diff == 0) & (r == 0)
        rel = torch.where(both_zero, torch.zeros_like(diff), diff / r.abs())
        ok = bool(torch.allclose(g, r, rtol=rtol, atol=atol)) if r.numel() else True
        o_abs = float(diff.max()) if r.numel() else 0.0
        o_rel = float(rel.max()) if r.numel() else 0.0
        ref_norm, diff_norm = float(r.norm()), float(diff.norm())
        o_norm = diff_norm / ref_norm if ref_norm > 0 else (0.0 if diff_norm == 0 else math.inf)
        if math.isnan(o_abs) or math.isnan(o_rel) or math.isnan(o_norm):
            ok, o_abs, o_rel, o_norm = False, math.inf, math.inf, math.inf
        outputs[name] = {
            "ref": float(r.mean()) if r.numel() else 0.0,
            "fast": float(g.mean()) if g.numel() else 0.0,
            "max_abs_diff": o_abs,
            "max_rel_diff": o_rel,
            "norm_rel_diff": o_norm,
            "passed": ok,
        }
        passed &= ok
        max_abs, max_rel, max_norm = max(max_abs, o_abs), max(max_rel, o_rel), max(max_norm, o_norm)
    return FastPathCheck(passed, max_abs, max_rel, max_norm, outputs, float(rtol), float(atol), setting)


@contextlib.contextmanager
def _memory_format(modules: Sequence[torch.nn.Module], channels_last: bool) -> Iterator[None]:
    """Give ``modules`` the memory format for one run, then restore every parameter and buffer exactly."""
    saved = [(t, t.data) for m in modules for t in [*m.parameters(), *m.buffers()]]
    fmt = torch.channels_last if channels_last else torch.contiguous_format
    try:
        for m in modules:
            m.to(memory_format=fmt)
        yield
    finally:
        for t, data in saved:
            t.data = data


def _run(fn, inputs, modules, channels_last, context, seed):
    fmt = torch.channels_last if channels_last else torch.contiguous_format
    args = [x.contiguous(memory_format=fmt) if isinstance(x, torch.Tensor) and x.dim() == 4 else x for x in inputs]
    with torch.random.fork_rng(devices=[]), _memory_format(modules, channels_last), context:
        torch.manual_seed(seed)  # the same random draws (SAC's rsample) in both runs
        return _named_outputs(fn(*args))


def check_against_fp32(
    fn: Callable[..., Any],
    inputs: Iterable[Any],
    rtol: float,
    atol: float,
    *,
    fast: FastPath | None = None,
    modules: Sequence[torch.nn.Module] = (),
    seed: int = 0,
) -> FastPathCheck:
    """Run ``fn(*inputs)`` in plain fp32 and in the ``fast`` setting; compare the results (``compare_outputs``).

    The reference run: 4-d inputs and ``modules`` in the contiguous format, no autocast. The fast run: the same
    values, in channels_last if ``fast.channels_last``, inside ``fast.autocast()``. Both runs start from
    ``torch.manual_seed(seed)`` (inside ``torch.random.fork_rng``, so the caller's generator is untouched), so sampled
    noise is the same. The modules' parameters and buffers are restored exactly after each run.

    Args:
        fn: Computes what to compare, e.g. an agent's losses on a fixed batch: a tensor or number, or a tuple, list or
            dict of them (outputs are named by key/position). It must have no side effects that change the second run
            (no optimizer step); for gradients use ``torch.autograd.grad``, which does not accumulate into ``.grad``.
        inputs: The arguments of ``fn``; tensors among them are reformatted per run, never modified.
        rtol, atol: The tolerance, as in ``torch.allclose`` (``tolerance(fast.dtype)``: the library's).
        fast: The setting to check; default ``select_fast_path()`` (note: that applies no thread counts).
        modules: The modules ``fn`` uses (their memory format is set per run).
        seed: The seed of both runs.
    """
    if fast is None:
        fast = select_fast_path()
    _check_tolerance(rtol, atol)
    inputs = tuple(inputs)
    modules = tuple(modules)
    ref = _run(fn, inputs, modules, False, contextlib.nullcontext(), seed)
    got = _run(fn, inputs, modules, fast.channels_last, fast.autocast(), seed)
    return compare_outputs(ref, got, rtol, atol, fast.name)
