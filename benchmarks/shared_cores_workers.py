"""``shared_cores.py``'s measurements that run in a subprocess with a thread policy's environment (OpenMP reads it
when torch loads): ``shared_cores.py --worker lone|loaded`` runs one and prints its result as a JSON line.

- ``worker_lone(config)``: seconds per update of an agent (``agent_files.seconds_per_update``).
- ``worker_loaded(config)``: ``deeprad_resact``'s host work (sampling, augmentation, the batch-1 policy forward),
  beside an official-style numpy translate loop (REFERENCE) and the previous ``random_translate`` (PREVIOUS).

Imports no torch at load: the parent process imports this file to know the workers.
"""

from __future__ import annotations

from typing import Any

import numpy as np

# beside this file (a script's folder is first on sys.path)
from timing import blocks

__all__ = ["WORKERS", "previous_translate", "reference_translate_loop", "worker_loaded", "worker_lone"]


def _timings(fn, repeats: int, number: int) -> dict[str, Any]:
    """Seconds per call of ``fn`` over ``repeats`` blocks of ``number`` calls (one warm-up call first)."""
    wall, cpu = blocks(fn, repeats, number)
    return {
        "median_s": float(np.median(wall)),
        "best_s": float(min(wall)),
        "blocks_s": wall,
        "cores_used": float(np.sum(cpu) / np.sum(wall)),
        "number": number,
    }


def worker_lone(config: dict[str, Any]) -> dict[str, Any]:
    import torch

    from resact_bench.agent_files import load_agent, seconds_per_update
    from resact_bench.perf.allocator import keep_freed_memory

    keep_freed_memory()  # as a training run does (TrainingRun): the update timed is a run's
    module = load_agent(config["agent"])
    agent_args = module.Args(
        batch_size=config["batch"], **({"image_size": config["image_size"]} if config.get("image_size") else {})
    )
    seconds = [
        seconds_per_update(module, agent_args, "cpu", updates=config["updates"]) for _ in range(config["repeats"])
    ]
    return {
        "seconds": seconds,
        "median_s": float(np.median(seconds)),
        "best_s": min(seconds),
        "torch_threads": torch.get_num_threads(),
    }


# REFERENCE: the official code's translate (RAD's data_augs.random_translate, which ResAct's code uses), numpy, one
# Python iteration per sample, called on o_t, o_{t+1} (and o_{t-1}) with the same offsets. Written here in our words.
def reference_translate_loop(imgs: list[np.ndarray], size: int, rng: np.random.Generator) -> list[np.ndarray]:
    """REFERENCE: each sample of each array pasted at one random offset per sample in a zero ``size`` canvas."""
    n, c, h, w = imgs[0].shape
    tops, lefts = rng.integers(0, size - h + 1, n), rng.integers(0, size - w + 1, n)
    outs = [np.zeros((n, c, size, size), dtype=x.dtype) for x in imgs]
    for out, x in zip(outs, imgs):
        for i in range(n):
            out[i, :, tops[i] : tops[i] + h, lefts[i] : lefts[i] + w] = x[i]
    return outs


# PREVIOUS: resact_bench.augment.random_translate before it had a host path: a zero pad, then one index_select over an
# as_strided view of all windows, which copies the windows one sample at a time, each copy a parallel region.
def previous_translate(imgs, size: int, generator):
    import torch
    import torch.nn.functional as F

    b, _, h, w = imgs[0].shape
    ph, pw = size - h, size - w
    top = ph - torch.randint(0, ph + 1, (b,), generator=generator)
    left = pw - torch.randint(0, pw + 1, (b,), generator=generator)
    outs = []
    for x in imgs:
        x = F.pad(x, (pw, pw, ph, ph)).contiguous()
        _, c, hh, ww = x.shape
        extent = (c - 1) * hh * ww + (size - 1) * ww + size
        windows = x.view(-1).as_strided((x.numel() - extent + 1, c, size, size), (1, hh * ww, ww, 1))
        outs.append(windows.index_select(0, torch.arange(b) * (c * hh * ww) + top * ww + left))
    return outs


def worker_loaded(config: dict[str, Any]) -> dict[str, Any]:
    import torch

    from resact_bench.agent_files import load_agent, prepared_learner, synthetic_replay
    from resact_bench.augment import center_crop, center_translate, random_translate

    module = load_agent(config["agent"])
    agent_args = module.Args(batch_size=config["batch"])
    size, crop, canvas = agent_args.image_size, agent_args.crop_size, agent_args.translate_size
    buffer = synthetic_replay(size, steps=200)
    gen = torch.Generator().manual_seed(0)
    rng = np.random.default_rng(0)
    batch = buffer.sample(config["batch"])
    frames = center_crop(batch.prev_obs, batch.obs, batch.next_obs, out_size=crop)
    arrays = [f.numpy() for f in frames]
    learner, fast = prepared_learner(module, agent_args, bf16="off")
    actor = learner["actor"]
    obs = {
        "pixels": batch.obs[0].numpy(),
        "prev_pixels": batch.prev_obs[0].numpy(),
        "prev_action": batch.prev_action[0].numpy(),
    }

    def sample_augment():
        b = buffer.sample(config["batch"])
        cropped = center_crop(b.prev_obs, b.obs, b.next_obs, out_size=crop)
        return random_translate(*cropped, out_size=canvas, generator=gen)

    def act():  # the agent's act(obs, deterministic=True)
        pixels = torch.as_tensor(obs["pixels"]).unsqueeze(0)
        prev_pixels = torch.as_tensor(obs["prev_pixels"]).unsqueeze(0)
        prev_action = torch.as_tensor(obs["prev_action"]).unsqueeze(0)
        pixels, prev_pixels = center_crop(pixels, prev_pixels, out_size=crop)
        pixels, prev_pixels = center_translate(pixels, prev_pixels, out_size=canvas)
        with torch.no_grad():
            return torch.tanh(actor(pixels, prev_pixels, prev_action)[0])[0].numpy()

    ops = {
        "sample": lambda: buffer.sample(config["batch"]),
        "augment": lambda: random_translate(*frames, out_size=canvas, generator=gen),
        "sample+augment": sample_augment,
        "batch-1 forward": act,
    }
    if config.get("references"):
        ops["numpy translate loop (REFERENCE)"] = lambda: reference_translate_loop(arrays, canvas, rng)
        ops["previous augment"] = lambda: previous_translate(frames, canvas, gen)
    repeats, number = config["repeats"], config["number"]
    out = {"torch_threads": torch.get_num_threads(), "ops": {}}
    for name, fn in ops.items():  # previous augment: a few calls only, it can take seconds each under load
        out["ops"][name] = _timings(fn, repeats, max(1, number // 4) if name == "previous augment" else number)
    return out


WORKERS = {"lone": worker_lone, "loaded": worker_loaded}
