"""``bench.py``'s data sections: what a transition costs in memory (``replay``) and how fast a batch is augmented
(``augment``), each beside the official code's or RAD's way (``benchmarks/README.md``, "The sections").

- ``bench_replay(args)``: bytes per transition of ``ReplayBuffer`` against the official ResAct layout.
- ``bench_augment(args)``: images/s of ``random_crop`` / ``random_translate`` against RAD's per-sample loop
  (``reference_rad_crop``, ``reference_rad_translate``, marked REFERENCE).
"""

from __future__ import annotations

import argparse
import math
from typing import Any

import numpy as np
import torch

# beside this file (a script's folder is first on sys.path)
from timing import measure_interleaved, thread_counts, torch_threads

__all__ = ["REPLAY_TASK", "bench_augment", "bench_replay", "reference_rad_crop", "reference_rad_translate"]

REPLAY_TASK = "dmc/cheetah_run"
"""The task of the official settings: its frame stack and episode length size the replay figures."""


def official_bytes_per_transition(image_size: int, frame_stack: int, action_dim: int) -> tuple[int, dict[str, int]]:
    """Bytes per transition of the official ResAct buffer (github.com/LiuZhenxian123/ResAct, utils.ReplayBuffer), from
    its layout: four uint8 frame stacks (obses, prev_obses, next_obses and the never-sampled k_obses) of
    ``3k x H x W`` at the rendered size (108 px in its cheetah run), float32 actions and previous actions, and float32
    rewards, curr_rewards and not_dones. (The scalars are our reading of its fields; they are < 0.02% of the total.)"""
    stack = 3 * frame_stack * image_size * image_size
    fields = {
        "obses": stack,
        "prev_obses": stack,
        "next_obses": stack,
        "k_obses": stack,
        "actions": 4 * action_dim,
        "prev_actions": 4 * action_dim,
        "rewards": 4,
        "curr_rewards": 4,
        "not_dones": 4,
    }
    return sum(fields.values()), fields


def bench_replay(args: argparse.Namespace) -> dict[str, Any]:
    import resact_bench as rb
    from resact_bench.replay.buffer import ReplayBuffer

    task = rb.spec(REPLAY_TASK)
    action_dim = 6  # cheetah
    agent_steps_per_episode = task.episode_env_steps // task.action_repeat  # 250: one reset slot each
    rows = []
    for size in (84, 108):
        buf = ReplayBuffer(task.frame_stack + 2, (3, size, size), task.frame_stack, action_dim)
        ours = buf.bytes_per_transition
        assert buf.nbytes == ours * buf.capacity  # the ring is exactly slots x bytes per slot
        official, fields = official_bytes_per_transition(size, task.frame_stack, action_dim)
        frame = 3 * size * size
        row = {
            "image_size": size,
            "frame_stack": task.frame_stack,
            "action_dim": action_dim,
            "ours_bytes_per_transition": ours,
            "official_bytes_per_transition": official,
            "ratio": official / ours,
            "frame_bytes": frame,
            "ours_over_one_frame_bytes": ours - frame,
            "frame_only_ratio": (official - sum(v for k, v in fields.items() if not k.endswith("obses"))) / frame,
            "official_fields": fields,
        }
        for n, label in ((100_000, "100k"), (1_000_000, "1M")):
            slots = n + math.ceil(n / agent_steps_per_episode)  # + one reset frame per episode
            row[f"ours_bytes_{label}"] = slots * ours
            row[f"official_bytes_{label}"] = n * official
        rows.append(row)
    return {
        "reference": "official ResAct replay layout, computed from its fields (4 full frame stacks per transition)",
        "notes": "ours: one uint8 frame + action, reward, terminated, step per slot "
        f"(ReplayBuffer.bytes_per_transition); "
        f"the N-transition figures add one reset slot per episode ({agent_steps_per_episode} agent steps "
        f"for {REPLAY_TASK})",
        "rows": rows,
    }


# ---------------------------------------------------------------------------------------------------------------------
# augment

# REFERENCE: RAD's augmentations as RAD runs them (github.com/MishaLaskin/rad, data_augs.py `random_crop` and
# `random_translate`): numpy, one Python iteration per sample, offsets drawn with numpy. Written here in our words,
# same algorithm; it is the baseline, not ours.


def reference_rad_crop(imgs: np.ndarray, out: int, rng: np.random.Generator) -> np.ndarray:
    """REFERENCE: a random ``out x out`` window per sample, copied in a per-sample loop (RAD's crop)."""
    n, c, h, w = imgs.shape
    tops, lefts = rng.integers(0, h - out + 1, n), rng.integers(0, w - out + 1, n)
    result = np.empty((n, c, out, out), dtype=imgs.dtype)
    for i in range(n):
        result[i] = imgs[i, :, tops[i] : tops[i] + out, lefts[i] : lefts[i] + out]
    return result


def reference_rad_translate(imgs: np.ndarray, size: int, rng: np.random.Generator) -> np.ndarray:
    """REFERENCE: each sample pasted at a random offset of a zero ``size x size`` canvas, per-sample loop (RAD's
    translate)."""
    n, c, h, w = imgs.shape
    tops, lefts = rng.integers(0, size - h + 1, n), rng.integers(0, size - w + 1, n)
    result = np.zeros((n, c, size, size), dtype=imgs.dtype)
    for i in range(n):
        result[i, :, tops[i] : tops[i] + h, lefts[i] : lefts[i] + w] = imgs[i]
    return result


def bench_augment(args: argparse.Namespace) -> dict[str, Any]:
    from resact_bench.augment import random_crop, random_translate

    rng = np.random.default_rng(0)
    gen = torch.Generator().manual_seed(0)
    source = 100  # RAD renders 100 px: crop to 84 (RAD "crop"), translate into 108 (ResAct's cheetah setting)
    ops = {
        "crop 100->84": (
            lambda x: random_crop(x, out_size=84, generator=gen),
            lambda x: reference_rad_crop(x, 84, rng),
        ),
        "translate 100->108": (
            lambda x: random_translate(x, out_size=108, generator=gen),
            lambda x: reference_rad_translate(x, 108, rng),
        ),
    }
    images = {batch: rng.integers(0, 256, (batch, 9, source, source), dtype=np.uint8) for batch in (128, 512)}
    rows = []
    for threads in thread_counts(args.quick):
        with torch_threads(threads):
            for op, (ours, reference) in ops.items():
                for batch, array in images.items():
                    tensor = torch.from_numpy(array)
                    timings = measure_interleaved(
                        {"ours": lambda: ours(tensor), "reference": lambda: reference(array), "memcpy": array.copy},
                        args.repeats,
                        target_s=args.target_s,
                    )
                    t_ours, t_ref, t_copy = timings["ours"], timings["reference"], timings["memcpy"]
                    rows.append(
                        {
                            "op": op,
                            "batch": batch,
                            "channels": 9,
                            "torch_threads": threads,
                            "ours_images_per_s": batch / t_ours["best_s"],
                            "reference_images_per_s": batch / t_ref["best_s"],
                            "ratio": t_ref["best_s"] / t_ours["best_s"],
                            "memcpy_images_per_s": batch / t_copy["best_s"],
                            "ours_ms_per_batch": 1e3 * t_ours["best_s"],
                            "reference_ms_per_batch": 1e3 * t_ref["best_s"],
                            "ours_timing": t_ours,
                            "reference_timing": t_ref,
                            "memcpy_timing": t_copy,
                        }
                    )
    return {
        "reference": "RAD's per-sample numpy loop (data_augs.random_crop / random_translate), uint8 (B, 9, 100, 100)",
        "notes": "ours: resact_bench.augment on a uint8 CPU tensor, one offset per sample, one numpy gather (crop) "
        "or scatter into the canvas (translate) for the batch, in one thread; the reference is "
        "single-threaded numpy whatever the torch threads; memcpy = numpy copy of the input batch (a "
        "bandwidth bound for both)",
        "rows": rows,
    }
