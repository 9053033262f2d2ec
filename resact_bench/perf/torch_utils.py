"""Torch set-up shared by the agents.

- ``seed_everything``: seed Python, NumPy and torch, and choose deterministic kernels.
- ``resolve_device``: turn ``--device`` ("auto", "cpu", "cuda", "cuda:N") into a ``torch.device``, or say why not.

Why here: every agent needs both, and the details (cuBLAS workspace, cuDNN flags, a CPU-only torch build) are easy
to get subtly wrong eight times.
"""

from __future__ import annotations

import os
import random
import re

import numpy as np
import torch

__all__ = ["resolve_device", "seed_everything"]


def seed_everything(seed: int, deterministic: bool = True) -> None:
    """Seed ``random``, ``numpy`` and ``torch`` (all devices); with ``deterministic``, pick deterministic kernels.

    Deterministic mode sets ``torch.use_deterministic_algorithms(True, warn_only=True)`` (an op without a
    deterministic kernel warns instead of ending the run), ``cudnn.deterministic = True``, ``cudnn.benchmark = False``
    and, if unset, ``CUBLAS_WORKSPACE_CONFIG=:4096:8``, which cuBLAS reads when CUDA starts: call this before the first
    CUDA op. On CPU the same seed then gives the same run; on GPU it gives the same run on the same hardware and
    software, as far as torch's kernels allow. ``deterministic=False`` restores torch's defaults.

    Example:
        >>> seed_everything(7, deterministic=False); a = (random.random(), np.random.rand(), torch.rand(1))
        >>> seed_everything(7, deterministic=False); a == (random.random(), np.random.rand(), torch.rand(1))
        True
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be an int, got {type(seed).__name__} {seed!r}")
    random.seed(int(seed))
    np.random.seed(int(seed) % 2**32)  # the legacy global generator only takes 32 bits
    torch.manual_seed(int(seed))  # seeds every CUDA device too
    if deterministic:
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
    if deterministic or torch.are_deterministic_algorithms_enabled():  # the call imports torch._inductor (~2 s)
        torch.use_deterministic_algorithms(bool(deterministic), warn_only=True)
    torch.backends.cudnn.deterministic = bool(deterministic)
    torch.backends.cudnn.benchmark = False


_DEVICE_RE = re.compile(r"auto|cpu|cuda(:\d+)?")


def resolve_device(device: str | torch.device = "auto") -> torch.device:
    """``"auto"``: ``cuda:0`` if CUDA is available, else ``cpu``. ``"cpu"``, ``"cuda"`` (= ``cuda:0``), ``"cuda:N"``.

    Example:
        >>> resolve_device("cpu")
        device(type='cpu')
        >>> resolve_device("gpu")
        Traceback (most recent call last):
        ValueError: device must be 'auto', 'cpu', 'cuda' or 'cuda:N', got 'gpu'

    Raises:
        ValueError: ``device`` is none of the forms above.
        RuntimeError: CUDA is asked for but not available (the message says why: a CPU-only torch build, or no GPU
            visible to a CUDA build), or ``cuda:N`` names a GPU that does not exist.
    """
    text = str(device)
    if _DEVICE_RE.fullmatch(text) is None:
        raise ValueError(f"device must be 'auto', 'cpu', 'cuda' or 'cuda:N', got {device!r}")
    if text == "auto":
        return torch.device("cuda:0" if torch.cuda.is_available() else "cpu")
    if text == "cpu":
        return torch.device("cpu")
    if not torch.cuda.is_available():
        why = (
            f"this torch ({torch.__version__}) is a CPU-only build"
            if torch.version.cuda is None
            else f"this torch (CUDA {torch.version.cuda}) sees no GPU (check the driver and CUDA_VISIBLE_DEVICES)"
        )
        raise RuntimeError(f"device {text!r} was requested but CUDA is not available: {why}. Use 'cpu' or 'auto'.")
    index = int(text.split(":")[1]) if ":" in text else 0
    if index >= torch.cuda.device_count():
        raise RuntimeError(
            f"device {text!r} was requested but only {torch.cuda.device_count()} CUDA device(s) are visible "
            f"(cuda:0 .. cuda:{torch.cuda.device_count() - 1})"
        )
    return torch.device("cuda", index)
