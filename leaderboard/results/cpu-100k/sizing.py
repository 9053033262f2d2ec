"""Size the cpu-100k campaign: each agent's update at the candidate frame sizes and batches, timed interleaved.

The pilot (``../cpu-100k-pilot``) measured a whole ``rad`` run at 64 px and batch 64; this prints what one update costs
in every other candidate protocol relative to that one, for each agent of the campaign, so the pilot's wall time can
be scaled to a campaign estimate. The candidates are timed in turn, round after round (64 px, 108 px, ..., 64 px, ...)
in one process with one torch thread, so a change of load on a shared machine hits all of them alike: the ratios are
the figure, the seconds are this machine's at this moment.

    python leaderboard/results/cpu-100k/sizing.py [--rounds 5] [--agents rad,deeprad_resact]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

import torch

from resact_bench.agent_files import load_agent, prepared_learner, synthetic_replay
from resact_bench.training.presets import preset_args

# (label, rendered side, RAD's translated window, RAD's canvas, batch); pixel SAC and DeepMDP see the rendered frames.
CANDIDATES = (
    ("64 px, batch 64 (the pilot's)", 64, 59, 64, 64),
    ("108 px (RAD 100 into 108; 84 for SAC), batch 64", 108, 100, 108, 64),
    ("108 px (RAD 100 into 108; 84 for SAC), batch 128", 108, 100, 108, 128),
)


def _args(module, size: int, crop: int, canvas: int, batch: int):
    args = preset_args(module.Args, "sources", "dmc/cartpole_swingup")
    if hasattr(args, "translate_size"):
        return dataclasses.replace(args, image_size=size, crop_size=crop, translate_size=canvas, batch_size=batch)
    return dataclasses.replace(args, image_size=84 if size > 64 else size, batch_size=batch)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--agents", default="rad,rad_resact,deeprad,deeprad_resact,sac_pixel,sac_pixel_resact")
    p.add_argument("--rounds", type=int, default=5)
    opts = p.parse_args(argv)
    torch.set_num_threads(1)
    print("| agent | " + " | ".join(c[0] for c in CANDIDATES) + " |")
    print("|---|" + "---|" * len(CANDIDATES))
    for name in opts.agents.split(","):
        module = load_agent(name)
        setups = []
        for _, size, crop, canvas, batch in CANDIDATES:
            args = _args(module, size, crop, canvas, batch)
            learner, fast = prepared_learner(module, args)
            buffer = synthetic_replay(args.image_size or 84, steps=max(60, 2 * batch // 3))
            setups.append((args, learner, fast, buffer))
        times: list[list[float]] = [[] for _ in CANDIDATES]
        for step in range(1, 2 + 2 * opts.rounds):  # step 1 warms up; pairs of steps so the delayed actor counts half
            for i, (args, learner, fast, buffer) in enumerate(setups):
                batch = buffer.sample(args.batch_size, "cpu")
                start = time.perf_counter()
                with fast.autocast():
                    module.update(batch, step, args, **learner)
                if step > 1:
                    times[i].append(time.perf_counter() - start)
        pairs = [[a + b for a, b in zip(t[::2], t[1::2])] for t in times]  # an actor step and a critic-only step
        medians = [statistics.median(t) / 2 for t in pairs]
        cells = [f"{m:.3f} s ({m / medians[0]:.2f}x)" for m in medians]
        print(f"| `{name}` | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
