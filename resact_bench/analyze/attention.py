"""``resact-bench analyze attention``: spatial attention maps of the encoder's last conv layer over frames (Fig. 5).

The paper computes them after Zagoruyko and Komodakis ("Paying More Attention to Attention", 2017): the mean of the
absolute activations over the channels, then a softmax over the spatial positions, so that each map sums to 1. It
finds that ODL narrows the attention to the parts of the frame that move. Here, over a strip of frames of one
episode of each run's policy mean, the map of the ReLU'd output of the last conv layer is drawn upsampled over the
frame the networks see (the newest frame of the stack; RAD's canvas for RAD agents):

- ``current``: of the o_t stack (every agent);
- ``previous``: of the o_{t-1} stack, over o_{t-1}'s newest frame (ODL agents);
- ``difference``: of the difference of the two stacks' feature maps, the ODL latent's input (ODL agents).

- ``attention_map(features)``: the map of one (C, H, W) feature tensor.
- ``attention(run_dirs, out, seed=0, frames=6, panels="auto")``: writes ``attention.png``,
  ``attention.npz`` (the maps, ``run<i>_<panel>``: frames x H x W at the layer's resolution, before upsampling) and
  ``attention.json`` (per run and panel: each map's sum, entropy and peak); returns what the JSON holds.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from resact_bench.analyze.output import labels, plt, save_figure, write_json
from resact_bench.analyze.rollout import Policy, load_policies, rollout
from resact_bench.errors import AnalysisError

__all__ = ["PANELS", "attention", "attention_map"]

PANELS = {"current": "o_t stack", "previous": "o_{t-1} stack", "difference": "difference (ODL)"}
CHOICES = ("auto", "current", "odl")
"""``--panels``: ``odl`` the three ODL panels (an error for an agent without ODL), ``current`` the o_t map alone (to
compare with a baseline), ``auto`` the ODL panels where the agent has ODL, else ``current``."""


def attention_map(features: torch.Tensor) -> torch.Tensor:
    """Mean of ``|features|`` over the channels of a (C, H, W) tensor, softmax over the H x W positions."""
    energy = features.abs().mean(dim=0)
    return torch.softmax(energy.flatten(), dim=0).reshape(energy.shape)


def _panels(policy: Policy, choice: str) -> list[str]:
    if choice not in CHOICES:
        raise AnalysisError(f"--panels must be one of {', '.join(CHOICES)}, got {choice!r}")
    if not hasattr(policy.actor.encoder, "convs"):
        raise AnalysisError(
            f"{policy.run_dir}: agent {policy.agent!r} keeps no conv layers in actor.encoder.convs, "
            "whose last layer's maps attention draws"
        )
    if choice == "odl" and not policy.odl:
        raise AnalysisError(
            f"{policy.run_dir}: agent {policy.agent!r} has no ODL encoder (no o_{{t-1}} conv stack, "
            "actor.encoder.prev_convs), so no o_{t-1} or difference panels; use --panels current"
        )
    return list(PANELS) if policy.odl and choice != "current" else ["current"]


def _maps(policy: Policy, obs: dict[str, np.ndarray], panels: list[str]) -> dict[str, np.ndarray]:
    """Each panel's attention map for one observation."""
    encoder = policy.actor.encoder
    watch = [encoder.convs[-1]] + ([encoder.prev_convs[-1]] if policy.odl else [])
    _, _, outputs = policy.forward(obs, *watch)
    features = [torch.relu(output[0]) for output in outputs]  # the encoders apply a ReLU after every conv
    sources = {"current": features[0]}
    if policy.odl:  # F(o_t) - F'(o_{t-1}): what ODL's linear layer reads
        sources.update(previous=features[1], difference=features[0] - features[1])
    return {panel: attention_map(sources[panel]).numpy() for panel in panels}


def _newest_frame(stack: torch.Tensor) -> np.ndarray:
    """The newest RGB frame of a (1, 3k, H, W) stack, as (H, W, 3) uint8 for ``imshow``."""
    return stack[0, -3:].permute(1, 2, 0).to(torch.uint8).numpy()


def attention(
    run_dirs: Sequence[str | Path],
    out: str | Path,
    *,
    seed: int = 0,
    frames: int = 6,
    panels: str = "auto",
    agent_file: str | Path | None = None,
    env: str | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Attention maps over ``frames`` frames evenly spaced over one episode of each policy (reset seed ``seed``)."""
    if isinstance(frames, bool) or not isinstance(frames, int) or frames < 1:
        raise AnalysisError(f"--frames must be an int >= 1, got {frames!r}")
    out = Path(out)
    policies = load_policies(run_dirs, agent_file, env)
    run_panels = [_panels(policy, panels) for policy in policies]  # refuse before any rollout
    names = labels(policies)
    n_rows = sum(1 + len(p) for p in run_panels)
    fig, axes = plt.subplots(n_rows, frames, figsize=(1.5 * frames + 0.8, 1.5 * n_rows), squeeze=False)
    arrays, report = {}, {"seed": seed, "runs": []}
    row = 0
    for i, (name, policy, shown) in enumerate(zip(names, policies, run_panels)):
        observations = rollout(policy, 1, seed, keep_observations=True, progress=progress).observations
        # o_{t-1} is zeros at the episode start: the strip starts at step 1 where the episode has one
        steps = np.unique(np.linspace(min(1, len(observations) - 1), len(observations) - 1, frames).round().astype(int))
        maps = {panel: [] for panel in shown}
        for col in range(frames):
            for r in range(1 + len(shown)):
                axes[row + r, col].axis("off")
        for col, t in enumerate(steps):
            obs = observations[t]
            pixels, prev_pixels, _ = policy.inputs(obs)
            frame, prev_frame = _newest_frame(pixels), _newest_frame(prev_pixels)
            axes[row, col].imshow(frame)
            axes[row, col].set_title(f"t = {t}", fontsize=8)
            for r, (panel, value) in enumerate(_maps(policy, obs, shown).items(), start=1):
                maps[panel].append(value)
                up = F.interpolate(
                    torch.as_tensor(value)[None, None], size=frame.shape[:2], mode="bilinear", align_corners=False
                )[0, 0].numpy()
                ax = axes[row + r, col]
                ax.imshow(prev_frame if panel == "previous" else frame)
                ax.imshow(up, cmap="jet", alpha=0.5)
        axes[row, 0].text(
            -0.08,
            0.5,
            f"{name}\nckpt {policy.env_steps:,}",
            transform=axes[row, 0].transAxes,
            ha="right",
            va="center",
            fontsize=7,
        )
        for r, panel in enumerate(shown, start=1):
            axes[row + r, 0].text(
                -0.08, 0.5, PANELS[panel], transform=axes[row + r, 0].transAxes, ha="right", va="center", fontsize=7
            )
        row += 1 + len(shown)

        entry = {**policy.describe(), "label": name, "steps": steps.tolist(), "panels": {}}
        for panel, values in maps.items():
            stack = np.stack(values).astype(np.float32)
            arrays[f"run{i}_{panel}"] = stack
            flat = stack.reshape(len(stack), -1).astype(np.float64)
            entry["panels"][panel] = {
                "key": f"run{i}_{panel}",
                "map_shape": list(stack.shape[1:]),
                "sum": flat.sum(axis=1).tolist(),
                # entropy in nats; log(H * W) is the uniform map's, lower is more focused
                "entropy": (-(flat * np.log(flat)).sum(axis=1)).tolist(),
                "uniform_entropy": math.log(flat.shape[1]),
                "peak": [list(np.unravel_index(int(m.argmax()), stack.shape[1:])) for m in stack],
            }
        report["runs"].append(entry)
    fig.suptitle(
        f"Spatial attention of the last conv layer (softmax over positions), one episode, reset seed {seed}", fontsize=9
    )
    fig.tight_layout()
    save_figure(fig, out / "attention.png")
    np.savez_compressed(out / "attention.npz", **arrays)
    write_json(out / "attention.json", report)
    return report
