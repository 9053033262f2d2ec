"""Every global RNG a training run draws from, captured and put back, so that a resumed run draws what an
uninterrupted one draws (the policy's samples, the augmentations, the random actions before learning starts).

- ``rng_state()``: Python's, NumPy's, torch's CPU and CUDA generators, in types torch's safe loader reads (a
  checkpoint holds it, ``training_state``).
- ``set_rng_state(state)``: put them back.
"""

from __future__ import annotations

import random
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

__all__ = ["rng_state", "set_rng_state"]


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
    random.setstate(tuple(tuple(v) if isinstance(v, list) else v for v in state["python"]))
    kind, key, pos, has_gauss, cached = state["numpy"]
    np.random.set_state((kind, np.asarray(key, dtype=np.uint32), int(pos), int(has_gauss), float(cached)))
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
