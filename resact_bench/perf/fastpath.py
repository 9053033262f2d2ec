"""The learner's fast setting: memory format, autocast dtype and threads, chosen once per run.

- ``FastPath`` / ``select_fast_path(device, bf16="off", ...)``: the chosen setting, with ``prepare(...)``
  (channels_last) and ``autocast()`` (a context manager).
- ``to_channels_last(*modules_or_tensors)``: put modules and 4-d tensors in ``torch.channels_last``.

The pieces it combines live beside it: the dtype and its reason in ``resact_bench.perf.precision``, the thread counts
in ``resact_bench.perf.threads``, and the check that a setting computes what fp32 computes in
``resact_bench.perf.fp32_check``. Why channels_last by default: oneDNN's preferred layout for convolutions, equal to
fp32 to rounding; its speed-up is measured in ``benchmarks/README.md`` ("learner").

Example:
    >>> fast = select_fast_path("cpu", bf16="off")
    >>> fast.dtype, fast.channels_last, fast.name
    (torch.float32, True, 'channels_last')
"""

from __future__ import annotations

import contextlib
import dataclasses
from typing import Any

import torch

from resact_bench.perf.precision import allow_tf32, autocast, precision
from resact_bench.perf.threads import set_threads

__all__ = ["FastPath", "select_fast_path", "to_channels_last"]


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
