"""The update's precision: whether bf16 pays off on a device, the dtype a ``--bf16`` choice gives, TF32 on CUDA, and
the autocast context.

- ``bf16_support(device)``: whether bf16 autocast is expected to beat fp32 on ``device``, and the reason, in words.
- ``precision(bf16, device)``: the update's dtype for a ``--bf16`` choice (``"off"``, the default: fp32), and why.
- ``allow_tf32(device)``: TF32 for fp32 matmuls and convolutions on CUDA, as the official code had.
- ``autocast(dtype, device)``: ``torch.autocast`` for bf16/fp16, a no-op context for fp32.

Why per machine: bf16 is fast only with bf16 arithmetic in hardware; elsewhere oneDNN emulates it or falls back to
reference kernels, slower than fp32 (``benchmarks/README.md``, "Figures behind the code's choices", has the
measurements). So the choice is made from the CPU's flags (``resact_bench.perf.hardware``) and recorded with its
reason.
"""

from __future__ import annotations

import contextlib

import torch

from resact_bench.perf import hardware

__all__ = ["allow_tf32", "autocast", "bf16_support", "precision"]

# CPU flags (Linux /proc/cpuinfo names) meaning bf16 arithmetic in hardware: AVX512-BF16 (Cooper Lake, Zen 4 and
# later), AMX-BF16 (Sapphire Rapids and later); "bf16" is the Arm (aarch64) feature name.
_NATIVE_BF16_FLAGS = ("avx512_bf16", "amx_bf16", "bf16")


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
    flags = hardware.cpu_flags()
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
    model = hardware.cpu_model()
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


def autocast(
    dtype: torch.dtype = torch.bfloat16, device: str | torch.device = "cpu"
) -> contextlib.AbstractContextManager:
    """``torch.autocast(device_type, dtype)`` for ``bfloat16``/``float16``; a no-op context for ``float32``."""
    if dtype == torch.float32:
        return contextlib.nullcontext()
    if dtype not in (torch.bfloat16, torch.float16):
        raise ValueError(f"autocast: dtype must be torch.float32, torch.bfloat16 or torch.float16, got {dtype}")
    return torch.autocast(device_type=torch.device(device).type, dtype=dtype)
