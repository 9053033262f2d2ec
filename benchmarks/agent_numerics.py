"""An agent's losses in two settings, compared: the harness of ``bench.py``'s learner check, ``gpu_check.py``'s
numerics and ``tests/agents/test_fast_path.py``. Every comparison is ``resact_bench.perf.fp32_check``'s.

- ``check_agent_fast_path(module, agent_args, fast, batch_size)``: two updates (critic only, then with the delayed
  actor) from the same weights on the same fixed batches, plain fp32 against ``fast``, in this process.
- ``update_losses(module, agent_args, batches, device, kind, channels_last)``: every loss of those updates on one
  device in one precision (``fp32``, ``tf32``, ``bf16``), the random numbers drawn on the CPU (``cpu_randomness``),
  so runs on different devices can be compared (``compare_losses``).
- ``small_args(module, quick, batch)``, ``fixed_batches``, ``fill(buffer, image_size)``: the inputs.

Imports only the library (``tests/`` loads this file by its path).
"""

from __future__ import annotations

import contextlib
import copy
import functools
from collections.abc import Iterator
from typing import Any

import numpy as np
import torch

from resact_bench.agent_files import FRAME_STACK, make_agent_learner, synthetic_replay
from resact_bench.perf.fastpath import FastPath, select_fast_path
from resact_bench.perf.fp32_check import TOLERANCES, FastPathCheck, check_against_fp32, compare_outputs, tolerance

__all__ = [
    "check_agent_fast_path",
    "compare_losses",
    "cpu_randomness",
    "fill",
    "fixed_batches",
    "learner_modules",
    "small_args",
    "update_losses",
]


def learner_modules(learner: dict[str, Any]) -> list[torch.nn.Module]:
    return [obj for obj in learner.values() if isinstance(obj, torch.nn.Module)]


def small_args(module: Any, quick: bool, batch: int) -> Any:
    """The agent's defaults at ``batch``; in --quick 32 px inputs (RAD's translate: 32 px in a 40 px canvas)."""
    fields = module.Args.__dataclass_fields__
    if not quick:
        return module.Args(batch_size=batch)
    sizes = dict(image_size=40, crop_size=32, translate_size=40) if "translate_size" in fields else dict(image_size=32)
    return module.Args(batch_size=batch, **sizes)


def check_agent_fast_path(
    module: Any, agent_args: Any, fast: FastPath, batch_size: int, updates: int = 2, seed: int = 0
) -> FastPathCheck:
    """``check_against_fp32`` on an agent's losses: ``updates`` updates (the first critic-only, the second with the
    actor and temperature: RAD's delayed actor) from the same weights on the same fixed batches, fp32 against
    ``fast``; every loss of every update is compared, at ``tolerance(fast.dtype)``."""
    learner = make_agent_learner(module, agent_args, seed)
    buffer = synthetic_replay(agent_args.image_size or 84, seed=seed)
    batches = [buffer.sample(batch_size) for _ in range(updates)]

    def losses():
        trained = copy.deepcopy(learner)  # each run starts from the same weights and optimizer states
        return [module.update(batch, step, agent_args, **trained) for step, batch in enumerate(batches, start=1)]

    rtol, atol = tolerance(fast.dtype)
    return check_against_fp32(losses, (), rtol, atol, fast=fast, modules=learner_modules(learner), seed=seed)


# ---------------------------------------------------------------------------------------------------------------------
# Across devices: the same random numbers, a chosen fp32 precision


@contextlib.contextmanager
def cpu_randomness(module: Any, seed: int) -> Iterator[None]:
    """Draw the update's random numbers on the CPU, whatever the device: SAC's reparameterised noise
    (``torch.distributions.Normal.rsample``) and the agent file's augmentations (their offsets, from a CPU
    generator). Runs on different devices then see the same numbers."""
    import torch.distributions.normal as normal_module

    noise = torch.Generator().manual_seed(seed)
    offsets = torch.Generator().manual_seed(seed + 1)
    original = normal_module._standard_normal

    def standard_normal(shape, dtype, device):
        return torch.randn(shape, generator=noise, dtype=torch.float32).to(device=device, dtype=dtype)

    patched = {}
    for name in ("random_translate", "random_crop", "random_shift"):
        fn = getattr(module, name, None)
        if fn is not None:
            patched[name] = fn
            setattr(module, name, functools.partial(fn, generator=offsets))
    normal_module._standard_normal = standard_normal
    try:
        yield
    finally:
        normal_module._standard_normal = original
        for name, fn in patched.items():
            setattr(module, name, fn)


@contextlib.contextmanager
def float32_precision(kind: str) -> Iterator[None]:
    """``fp32``: strict fp32 (no TF32 anywhere); ``tf32``: TF32 matmuls and convolutions (the agents' CUDA setting);
    ``bf16``: fp32 outside the autocast. The previous switches are restored."""
    before = (torch.get_float32_matmul_precision(), torch.backends.cudnn.allow_tf32)
    torch.set_float32_matmul_precision("high" if kind == "tf32" else "highest")
    torch.backends.cudnn.allow_tf32 = kind == "tf32"
    try:
        yield
    finally:
        torch.set_float32_matmul_precision(before[0])
        torch.backends.cudnn.allow_tf32 = before[1]


def fixed_batches(agent_args: Any, count: int, seed: int = 0) -> list[Any]:
    buffer = synthetic_replay(agent_args.image_size or 84, seed=seed)
    return [buffer.sample(agent_args.batch_size) for _ in range(count)]


def to_device(batch: Any, device: str) -> Any:
    return type(batch)(*[t.to(device) for t in batch])


def update_losses(
    module: Any, agent_args: Any, batches: list[Any], device: str, kind: str, channels_last: bool, seed: int = 0
) -> dict[str, float]:
    """Every loss of ``len(batches)`` updates from the weights of ``seed``, on ``device`` in precision ``kind``."""
    with float32_precision("tf32" if kind == "tf32" else "fp32"):
        fast = select_fast_path(device, bf16="on" if kind == "bf16" else "off", channels_last=channels_last)
        with float32_precision("tf32" if kind == "tf32" else "fp32"):  # select_fast_path allowed TF32 on CUDA: undo
            learner = make_agent_learner(module, agent_args, seed=seed, device=device)
            fast.prepare(*learner_modules(learner))
            out = {}
            with cpu_randomness(module, seed):
                for step, batch in enumerate(batches, start=1):
                    with fast.autocast():
                        losses = module.update(to_device(batch, device), step, agent_args, **learner)
                    out.update({f"[{step}].{k}": float(v) for k, v in losses.items()})
    return out


def compare_losses(ref: dict[str, float], got: dict[str, float], kind: str, setting: str) -> dict[str, Any]:
    """``compare_outputs`` of two ``update_losses`` at ``TOLERANCES[kind]``, as a row: ``status``, the largest
    differences, the tolerance and ``losses`` (per loss: both values and their differences)."""
    rtol, atol = TOLERANCES[kind]
    try:
        check = compare_outputs(ref, got, rtol, atol, setting)
    except ValueError as err:
        return {"status": f"failed: {err}"}
    return {
        "status": "passed" if check.passed else "failed",
        "max_abs_diff": check.max_abs_diff,
        "max_rel_diff": check.max_rel_diff,
        "rtol": rtol,
        "atol": atol,
        "losses": check.outputs,
    }


def fill(buffer: Any, image_size: int, steps: int = 120, episode: int = 40, seed: int = 0) -> Any:
    """``synthetic_replay``'s content, into ``buffer`` (a host buffer or one keeping its frames on a device)."""
    rng = np.random.default_rng(seed)
    frame = (3, image_size, image_size)
    for t in range(steps):
        if t % episode == 0:
            stack = np.concatenate([rng.integers(0, 256, frame, dtype=np.uint8)] * FRAME_STACK)
            buffer.reset(stack)
        stack = np.concatenate([stack[3:], rng.integers(0, 256, frame, dtype=np.uint8)])
        buffer.add(
            rng.uniform(-1, 1, 6).astype(np.float32), float(rng.standard_normal()), stack, False, (t + 1) % episode == 0
        )
    return buffer
