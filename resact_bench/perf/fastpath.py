"""The CPU fast path for the learner, as small pieces, and the check that it computes what fp32 computes.

- ``bf16_support(device)``: whether bf16 autocast pays off on this device, and the reason, in words
  (``cpu_flags()``, ``cpu_model()``: what it reads).
- ``precision(bf16, device)``: the update's dtype for a ``--bf16`` choice (``"off"``, the default: fp32), and why;
  ``allow_tf32(device)``: TF32 for fp32 matmuls and convolutions on CUDA, as the official code had.
- ``FastPath`` / ``select_fast_path(device, bf16="off", ...)``: the chosen setting (memory format, autocast dtype,
  threads), with ``prepare(...)`` (channels_last) and ``autocast()`` (a context manager).
- ``to_channels_last(*modules_or_tensors)``: put modules and 4-d tensors in ``torch.channels_last``.
- ``autocast(dtype, device)``: ``torch.autocast`` for bf16/fp16, a no-op context for fp32.
- ``set_threads(num_threads, interop_threads)``: torch's intra-op and inter-op thread counts, with clear errors;
  ``available_cores()``: the cores this process may use; ``thread_settings()``: all of it, for the record.
- ``check_against_fp32(fn, inputs, rtol=..., atol=...)``: run ``fn`` in plain fp32 and in the fast setting on the
  same inputs and the same random draws; report the largest differences (``FastPathCheck``).

Why: channels_last + bf16 autocast was measured at 2.3x a plain fp32 pixel-SAC update on a CPU with bf16
in hardware. On a CPU without it (AVX2 only, as the AMD EPYC of ``benchmarks/README.md``) oneDNN runs bf16
convolutions on reference kernels: a 4-conv RAD encoder's forward + backward at batch 64 took 6-7x *longer* in bf16
than in fp32 there. So "bf16 where supported" is decided per machine, and the decision recorded with its reason. And
a faster update is only worth having if its losses match fp32's to a stated tolerance: ``check_against_fp32``.

Example:
    >>> import torch
    >>> fast = select_fast_path("cpu", bf16="off")
    >>> fast.dtype, fast.channels_last
    (torch.float32, True)
    >>> conv = torch.nn.Conv2d(3, 4, 3)
    >>> x = torch.rand(2, 3, 8, 8)
    >>> check = check_against_fp32(lambda x: conv(x).square().mean(), (x,), rtol=1e-4, atol=1e-6, fast=fast,
    ...                            modules=(conv,))
    >>> check.passed
    True
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import platform
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from typing import Any

import torch

__all__ = [
    "FastPath",
    "FastPathCheck",
    "autocast",
    "available_cores",
    "allow_tf32",
    "bf16_support",
    "check_against_fp32",
    "cpu_flags",
    "cpu_model",
    "precision",
    "select_fast_path",
    "set_threads",
    "thread_settings",
    "to_channels_last",
]

# CPU flags (Linux /proc/cpuinfo names) meaning bf16 arithmetic in hardware: AVX512-BF16 (Cooper Lake, Zen 4 and
# later), AMX-BF16 (Sapphire Rapids and later); "bf16" is the Arm (aarch64) feature name.
_NATIVE_BF16_FLAGS = ("avx512_bf16", "amx_bf16", "bf16")


def cpu_flags() -> frozenset[str] | None:
    """The CPU feature flags from ``/proc/cpuinfo`` (``flags`` on x86, ``Features`` on Arm); None where unreadable."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                key, _, value = line.partition(":")
                if key.strip() in ("flags", "Features"):
                    return frozenset(value.split())
    except OSError:
        pass
    return None


def _mkldnn_bf16_supported() -> bool | None:
    """oneDNN's own answer (torch's private op, the one torch's tests use); None where this torch lacks it."""
    op = getattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", None)
    try:
        return bool(op()) if op is not None else None
    except RuntimeError:
        return None


def bf16_support(device: str | torch.device = "cpu") -> tuple[bool, str]:
    """Whether bf16 autocast is expected to beat fp32 on ``device``, and why, in one sentence.

    CPU: yes only with bf16 arithmetic in hardware (a CPU flag in ``_NATIVE_BF16_FLAGS``) and oneDNN (mkldnn)
    available and reporting bf16 support. oneDNN also "supports" bf16 on AVX-512 CPUs without such a flag, by emulation,
    which is no faster than fp32; AVX2-only CPUs fall back to reference kernels, several times slower.
    CUDA: ``torch.cuda.is_bf16_supported()`` (Ampere and later).
    """
    device = torch.device(device)
    if device.type == "cuda":
        if not torch.cuda.is_available():
            return False, "CUDA is not available"
        if torch.cuda.is_bf16_supported():
            return True, f"{torch.cuda.get_device_name(device)} supports bf16"
        return False, f"{torch.cuda.get_device_name(device)} has no bf16 support (needs compute capability >= 8.0)"
    if device.type != "cpu":
        return False, f"bf16 autocast is not chosen automatically on {device.type} devices"
    capability = torch.backends.cpu.get_cpu_capability()
    if not torch.backends.mkldnn.is_available():
        return False, "this torch build has no oneDNN (mkldnn), so bf16 convolutions have no fast kernels"
    flags = cpu_flags()
    native = sorted(set(_NATIVE_BF16_FLAGS) & flags) if flags is not None else None
    onednn = _mkldnn_bf16_supported()
    if native:
        if onednn is False:
            return False, f"the CPU has {'/'.join(native)} but oneDNN reports no bf16 support in this torch build"
        return True, f"the CPU has bf16 in hardware ({'/'.join(native)}; torch CPU capability {capability})"
    if native is None:  # no /proc/cpuinfo (macOS, Windows): trust oneDNN
        if onednn:
            return True, f"oneDNN reports bf16 support (CPU flags unreadable; torch CPU capability {capability})"
        return False, f"oneDNN reports no bf16 support (torch CPU capability {capability})"
    model = cpu_model()
    if onednn:
        return False, (
            f"the CPU ({model}, torch capability {capability}) has no bf16 in hardware (no avx512_bf16/amx_bf16 flag): "
            "oneDNN would emulate bf16 with AVX-512, no faster than fp32"
        )
    return False, (
        f"the CPU ({model}, torch capability {capability}) has no bf16 in hardware (no avx512_bf16/amx_bf16 flag) and "
        "oneDNN reports no bf16 support: bf16 convolutions would run on reference kernels, several times slower than "
        "fp32"
    )


def cpu_model() -> str:
    """The CPU model name (``/proc/cpuinfo``, else ``platform``)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown CPU"


# ---------------------------------------------------------------------------------------------------------------------
# The pieces


def to_channels_last(*items: Any) -> Any:
    """Put ``torch.nn.Module``s (in place, like ``.to``) and 4-d tensors (a copy) in ``torch.channels_last``.

    Other tensors are returned unchanged. Returns the one item, or a tuple of them in order.

    Example:
        >>> import torch
        >>> x = to_channels_last(torch.zeros(2, 3, 4, 5))
        >>> x.is_contiguous(memory_format=torch.channels_last), x.shape
        (True, torch.Size([2, 3, 4, 5]))
    """
    out = []
    for item in items:
        if isinstance(item, torch.nn.Module):
            out.append(item.to(memory_format=torch.channels_last))
        elif isinstance(item, torch.Tensor):
            out.append(item.contiguous(memory_format=torch.channels_last) if item.dim() == 4 else item)
        else:
            raise TypeError(f"to_channels_last: expected torch.nn.Module or torch.Tensor, got {type(item).__name__}")
    return out[0] if len(out) == 1 else tuple(out)


def autocast(
    dtype: torch.dtype = torch.bfloat16, device: str | torch.device = "cpu"
) -> contextlib.AbstractContextManager:
    """``torch.autocast(device_type, dtype)`` for ``bfloat16``/``float16``; a no-op context for ``float32``."""
    if dtype == torch.float32:
        return contextlib.nullcontext()
    if dtype not in (torch.bfloat16, torch.float16):
        raise ValueError(f"autocast: dtype must be torch.float32, torch.bfloat16 or torch.float16, got {dtype}")
    return torch.autocast(device_type=torch.device(device).type, dtype=dtype)


def set_threads(num_threads: int | None = None, interop_threads: int | None = None) -> tuple[int, int]:
    """Set torch's intra-op (``torch.set_num_threads``) and inter-op thread counts; None leaves one as it is.

    Returns the counts in force afterwards. torch fixes the inter-op pool at its first parallel op: asking for another
    count after that raises ``RuntimeError`` saying so (asking for the current count is fine).

    Which counts: the intra-op count should not exceed the cores this process may use (``os.sched_getaffinity``).
    On a machine shared with other jobs, OpenMP's default busy-waiting is the trap: when another process holds a core,
    every parallel region waits a scheduler slice for the descheduled thread. ``OMP_WAIT_POLICY=PASSIVE`` in the
    environment *before Python starts* (libgomp reads it when torch loads) avoids it; so does one thread. Measured on
    the 2-core machine of ``benchmarks/README.md`` with another job running: a batch-128 crop took 996 ms at 2 threads,
    3 ms at 2 threads with PASSIVE, 2-3 ms at 1 thread. ``thread_settings()`` records what was in force.
    """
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


def available_cores() -> int:
    """CPU cores this process may run on (its affinity mask where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover (macOS, Windows)
        return os.cpu_count() or 1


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
        >>> settings = thread_settings()
        >>> settings["torch_threads"] == torch.get_num_threads(), "OMP_WAIT_POLICY" in settings["env"]
        (True, True)
    """
    try:
        load = [round(x, 2) for x in os.getloadavg()]
    except (OSError, AttributeError):  # pragma: no cover
        load = None
    return {
        "torch_threads": torch.get_num_threads(),
        "torch_interop_threads": torch.get_num_interop_threads(),
        "available_cores": available_cores(),
        "loadavg": load,
        "env": {name: os.environ.get(name) for name in _THREAD_ENV},
    }


# ---------------------------------------------------------------------------------------------------------------------
# The chosen setting


@dataclasses.dataclass(frozen=True)
class FastPath:
    """A learner setting: memory format, autocast dtype, threads; and why the dtype was chosen."""

    device: torch.device
    channels_last: bool
    """Modules and 4-d inputs in ``torch.channels_last`` (oneDNN's preferred layout for convolutions)."""
    dtype: torch.dtype
    """The autocast dtype; ``torch.float32`` means no autocast."""
    reason: str
    """Why ``dtype``: the device's bf16 support in words (``bf16_support``), or that it was forced or turned off."""
    num_threads: int
    interop_threads: int

    @property
    def name(self) -> str:
        """Short label, e.g. ``channels_last+bf16`` or ``fp32``."""
        parts = (["channels_last"] if self.channels_last else []) + (
            [] if self.dtype == torch.float32 else [str(self.dtype).removeprefix("torch.").replace("bfloat16", "bf16")]
        )
        return "+".join(parts) or "fp32"

    def prepare(self, *items: Any) -> Any:
        """``to_channels_last(*items)`` if this setting uses channels_last, else the items unchanged."""
        if self.channels_last:
            return to_channels_last(*items)
        return items[0] if len(items) == 1 else items

    def autocast(self) -> contextlib.AbstractContextManager:
        """The autocast context of this setting (a no-op for fp32)."""
        return autocast(self.dtype, self.device)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (for run records and benchmark files)."""
        return {
            "name": self.name,
            "device": str(self.device),
            "channels_last": self.channels_last,
            "dtype": str(self.dtype).removeprefix("torch."),
            "reason": self.reason,
            "num_threads": self.num_threads,
            "interop_threads": self.interop_threads,
        }


def precision(bf16: str, device: str | torch.device = "cpu") -> tuple[torch.dtype, str]:
    """The update's dtype for a ``--bf16`` choice on ``device``, and why: ``"off"`` (the default): fp32, the official
    code's precision; ``"on"``: bf16 whatever the device; ``"auto"``: bf16 iff ``bf16_support(device)``."""
    if bf16 not in ("auto", "on", "off"):
        raise ValueError(f"bf16 must be 'auto', 'on' or 'off', got {bf16!r}")
    supported, why = bf16_support(device)
    if bf16 == "off":
        return torch.float32, f"fp32 (bf16='off', the default); for reference: {why}"
    if bf16 == "on":
        return torch.bfloat16, f"bf16 forced (bf16='on'); {why}"
    return (
        (torch.bfloat16, f"bf16 (bf16='auto'): {why}") if supported else (torch.float32, f"fp32 (bf16='auto'): {why}")
    )


def allow_tf32(device: str | torch.device) -> bool:
    """On CUDA, let fp32 matmuls use TF32 tensor cores, as convolutions already do by cuDNN's default: what the
    official code, on torch 1.7, got on Ampere and later. Returns whether it applies; a no-op elsewhere. It uses
    ``torch.set_float32_matmul_precision("high")``, the public switch across torch versions."""
    if torch.device(device).type != "cuda":
        return False
    torch.set_float32_matmul_precision("high")
    return True


def select_fast_path(
    device: str | torch.device = "cpu",
    *,
    bf16: str = "off",
    channels_last: bool = True,
    num_threads: int | None = None,
    interop_threads: int | None = None,
) -> FastPath:
    """Choose the fast setting for ``device``; apply the thread counts (``set_threads``) if given.

    Args:
        device: Where the learner runs.
        bf16: ``"off"`` (default): fp32, with TF32 on CUDA (``allow_tf32``); ``"on"``: bf16 autocast whatever the
            device; ``"auto"``: bf16 autocast iff ``bf16_support(device)`` says it pays off (``precision``).
        channels_last: Use ``torch.channels_last`` for modules and 4-d inputs (a layout change: results equal fp32 to
            rounding).
        num_threads, interop_threads: Passed to ``set_threads``; None keeps torch's current counts.

    ``select_fast_path(bf16="off", channels_last=False)`` is the plain fp32 reference.
    """
    if not isinstance(channels_last, bool):
        raise TypeError(f"select_fast_path: channels_last must be a bool, got {channels_last!r}")
    device = torch.device(device)
    try:
        dtype, reason = precision(bf16, device)
    except ValueError as err:
        raise ValueError(f"select_fast_path: {err}") from None
    if dtype == torch.float32 and allow_tf32(device):
        reason += "; TF32 allowed for matmuls and convolutions"
    threads, interop = set_threads(num_threads, interop_threads)
    return FastPath(device, channels_last, dtype, reason, threads, interop)


# ---------------------------------------------------------------------------------------------------------------------
# The check


@dataclasses.dataclass(frozen=True)
class FastPathCheck:
    """The outcome of ``check_against_fp32``: per output, the largest absolute and relative differences."""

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
    """The fast setting's name, e.g. ``channels_last+bf16``."""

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
    """Run ``fn(*inputs)`` in plain fp32 and in the ``fast`` setting; compare the results element by element.

    The reference run: 4-d inputs and ``modules`` in the contiguous format, no autocast. The fast run: the same
    values, in channels_last if ``fast.channels_last``, inside ``fast.autocast()``. Both runs start from
    ``torch.manual_seed(seed)`` (inside ``torch.random.fork_rng``, so the caller's generator is untouched), so sampled
    noise is the same. The modules' parameters and buffers are restored exactly after each run.

    Args:
        fn: Computes what to compare, e.g. an agent's losses on a fixed batch: a tensor or number, or a tuple, list or
            dict of them (outputs are named by key/position). It must have no side effects that change the second run
            (no optimizer step); for gradients use ``torch.autograd.grad``, which does not accumulate into ``.grad``.
        inputs: The arguments of ``fn``; tensors among them are reformatted per run, never modified.
        rtol, atol: The tolerance, as in ``torch.allclose``.
        fast: The setting to check; default ``select_fast_path()`` (note: that applies no thread counts).
        modules: The modules ``fn`` uses (their memory format is set per run).
        seed: The seed of both runs.
    """
    if fast is None:
        fast = select_fast_path()
    for name, value in (("rtol", rtol), ("atol", atol)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or value < 0:
            raise ValueError(f"check_against_fp32: {name} must be a number >= 0, got {value!r}")
    inputs = tuple(inputs)
    modules = tuple(modules)
    ref = _run(fn, inputs, modules, False, contextlib.nullcontext(), seed)
    got = _run(fn, inputs, modules, fast.channels_last, fast.autocast(), seed)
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
    return FastPathCheck(passed, max_abs, max_rel, max_norm, outputs, float(rtol), float(atol), fast.name)
