"""``resact-bench analyze residuals``: the distribution of a trained policy's actions and of its residuals (Fig. 1b).

The paper motivates RAL with it: actions a_t spread over the whole range, while the residuals a_t - a_{t-1} of a good
policy gather around zero, an easier target to learn. Here each run's policy mean is rolled out on its own task and
both distributions are drawn per action dimension and pooled over them, one row per run, so that a ResAct agent and
its baseline can be set side by side (for a baseline the residuals are simply its action differences).

- ``residuals(run_dirs, out, episodes=5, seed=0)``: writes ``residuals.png``, ``residuals.csv`` (one row per agent
  step and action dimension: a_t, a_{t-1}, the residual) and ``residuals.json`` (per run: returns, MAD, mean and
  std of both per dimension); returns what the JSON holds.

At an episode start a_{t-1} is zeros (as in training and evaluation), so the first residual of an episode is a_0.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from resact_bench.analyze.output import labels, plt, save_figure, write_csv, write_json
from resact_bench.analyze.rollout import load_policies, rollout

__all__ = ["residuals"]

BINS = np.linspace(-2.0, 2.0, 81)
"""Histogram bins: a_t lies in [-1, 1], a_t - a_{t-1} in [-2, 2]."""


def _stats(values: np.ndarray) -> dict[str, list[float]]:
    return {"mean": values.mean(axis=0).tolist(), "std": values.std(axis=0).tolist()}


def residuals(
    run_dirs: Sequence[str | Path],
    out: str | Path,
    *,
    episodes: int = 5,
    seed: int = 0,
    agent_file: str | Path | None = None,
    env: str | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Roll out each run's policy ``episodes`` episodes (reset seeds ``seed + i``) and plot a_t and a_t - a_{t-1}."""
    out = Path(out)
    policies = load_policies(run_dirs, agent_file, env)
    names = labels(policies)
    rollouts = [rollout(policy, episodes, seed, progress=progress) for policy in policies]
    dims = max(r.actions.shape[1] for r in rollouts)
    n_cols = dims + 1 if dims > 1 else 1  # the last column pools the dimensions; one dimension needs none

    fig, axes = plt.subplots(
        len(policies), n_cols, figsize=(max(6.0, 2.4 * n_cols + 0.6), 2.1 * len(policies)), squeeze=False, sharex=True
    )
    rows, report = [], {"episodes": episodes, "seed": seed, "runs": []}
    for r, (name, policy, run) in enumerate(zip(names, policies, rollouts)):
        actions, residual = run.actions, run.residuals
        a_dims = actions.shape[1]
        columns = [(f"dim {d}", actions[:, d], residual[:, d], d) for d in range(a_dims)]
        if n_cols > dims:
            columns.append(("pooled", actions.ravel(), residual.ravel(), dims))
        for title, a, res, col in columns:
            ax = axes[r, col]
            ax.hist(a, bins=BINS, density=True, alpha=0.55, color="tab:blue", label=r"$a_t$")
            ax.hist(res, bins=BINS, density=True, alpha=0.55, color="tab:orange", label=r"$a_t - a_{t-1}$")
            ax.set_title(title if r == 0 else "", fontsize=9)
            ax.tick_params(labelsize=7)
        for col in range(a_dims, dims):
            axes[r, col].set_visible(False)  # a run with fewer action dimensions than another
        axes[r, 0].set_ylabel(f"{name}\n(ckpt {policy.env_steps:,} env steps)\ndensity", fontsize=8)
        for e, t, action, prev, res in zip(run.episode, run.step, actions, run.prev_actions, residual):
            rows.extend((name, policy.agent, e, t, d, action[d], prev[d], res[d]) for d in range(a_dims))
        report["runs"].append(
            {
                **policy.describe(),
                "label": name,
                "agent_steps": len(actions),
                "returns": run.returns,
                "mad": run.mads,
                "mad_mean": float(np.mean(run.mads)),
                "action": _stats(actions),
                "residual": _stats(residual),
                "residual_abs_below_0.1": float(np.mean(np.abs(residual) < 0.1)),
            }
        )
    for ax in axes[-1]:
        ax.set_xlabel("value", fontsize=8)
    axes[0, 0].legend(fontsize=7, loc="upper left")
    tasks = ", ".join(sorted({p.task for p in policies}))
    fig.suptitle(
        f"Actions and residuals of the policy mean, {tasks}: {episodes} episodes (reset seeds {seed}+i)", fontsize=10
    )
    fig.tight_layout()
    save_figure(fig, out / "residuals.png")
    write_csv(
        out / "residuals.csv", ("run", "agent", "episode", "step", "dim", "action", "prev_action", "residual"), rows
    )
    write_json(out / "residuals.json", report)
    return report
