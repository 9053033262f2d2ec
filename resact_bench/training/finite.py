"""A stop on losses that are no longer finite, pointing at the last good checkpoint.

- ``check_finite(losses, env_steps, run_dir)``: raises ``NonFiniteLossError`` naming the loss, the step and the last
  good checkpoint, which stays usable (it is only ever replaced by a complete newer one).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from resact_bench.errors import NonFiniteLossError
from resact_bench.training.checkpoint import saved_env_steps
from resact_bench.training.records import CHECKPOINT_NAME

__all__ = ["check_finite"]


def check_finite(losses: Mapping[str, Any], env_steps: int, run_dir: str | os.PathLike | None = None) -> None:
    """Raise ``NonFiniteLossError`` if any loss is NaN or infinite, saying where the last good checkpoint is."""
    bad = {}
    for name, value in losses.items():
        number = float(value.detach()) if isinstance(value, torch.Tensor) else float(value)
        if not math.isfinite(number):
            bad[name] = number
    if not bad:
        return
    where = ""
    if run_dir is not None:
        path = Path(run_dir) / CHECKPOINT_NAME
        if path.is_file():
            saved = saved_env_steps(path)
            where = (
                f" The last good checkpoint is {path} (env step {saved}); it is untouched and --resume continues "
                "from it."
            )
        else:
            where = f" No checkpoint was taken yet in {run_dir}."
    names = ", ".join(f"{k}={v}" for k, v in bad.items())
    raise NonFiniteLossError(
        f"training stopped: loss {names} at env step {env_steps}.{where} Lower the learning rates or check the "
        "rewards and observations for NaN."
    )
