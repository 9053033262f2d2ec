"""Every global RNG a training run draws from, captured and put back, so that a resumed run draws what an
uninterrupted one draws (the policy's samples, the augmentations, the random actions before learning starts).

- ``rng_state()``: Python's, NumPy's, torch's CPU and CUDA generators, in types torch's safe loader reads (a
  checkpoint holds it, ``training_state``).
- ``set_rng_state(state)``: put them back.
- ``rng_state_problem(state)``, ``bit_generator_problem(state)``: why such a state (or a NumPy bit generator's, as
  ``Generator.bit_generator.state`` gives it) cannot be put back, tried on generators of their own; or None.
"""

from __future__ import annotations

import random
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

__all__ = ["bit_generator_problem", "rng_state", "rng_state_problem", "set_rng_state"]


def rng_state() -> dict[str, Any]:
    """The state of every global RNG a training run uses, in types the safe loader reads (NumPy's key as a list)."""
    kind, key, pos, has_gauss, cached = np.random.get_state()
    state = {
        "python": random.getstate(),
        "numpy": (kind, key.tolist(), int(pos), int(has_gauss), float(cached)),
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: Mapping[str, Any]) -> None:
    """Restore what ``rng_state()`` returned."""
    _apply(state, random, np.random, torch.default_generator)
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _apply(state: Mapping[str, Any], python: Any, numpy: Any, torch_generator: Any) -> None:
    """``set_rng_state``'s work, on the given generators."""
    python.setstate(tuple(tuple(v) if isinstance(v, list) else v for v in state["python"]))
    kind, key, pos, has_gauss, cached = state["numpy"]
    numpy.set_state((kind, np.asarray(key, dtype=np.uint32), int(pos), int(has_gauss), float(cached)))
    torch_generator.set_state(state["torch"])


def rng_state_problem(state: Any) -> str | None:
    """Why ``set_rng_state(state)`` would fail (tried on generators of their own: the global ones are untouched), or
    None."""
    if not isinstance(state, Mapping):
        return f"is a {type(state).__name__}, not a dict"
    try:
        _apply(state, random.Random(), np.random.RandomState(), torch.Generator())
    except (KeyError, TypeError, ValueError, OverflowError, RuntimeError) as err:
        return f"cannot be put back ({type(err).__name__}: {str(err).strip()[:200]})"
    cuda = state.get("cuda", [])
    if not isinstance(cuda, (list, tuple)) or not all(
        isinstance(t, torch.Tensor) and t.dtype == torch.uint8 and t.dim() == 1 for t in cuda
    ):
        return "has a 'cuda' that is not a list of uint8 tensors"
    return None


def bit_generator_problem(state: Any) -> str | None:
    """Why ``state`` cannot be a NumPy bit generator's ``state`` (tried on a bit generator of its own), or None."""
    name = state.get("bit_generator") if isinstance(state, Mapping) else None
    kind = getattr(np.random, name, None) if name in ("PCG64", "PCG64DXSM", "MT19937", "Philox", "SFC64") else None
    if kind is None:
        return f"is not a NumPy bit generator's state (its bit_generator is {str(name)[:40]!r})"
    try:
        kind().state = dict(state)
    except (KeyError, TypeError, ValueError, OverflowError) as err:
        return f"cannot be put back ({type(err).__name__}: {str(err).strip()[:200]})"
    return None
