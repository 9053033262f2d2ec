"""``resact-bench analyze tsne``: t-SNE of the latents z_t of a rollout, coloured by action and residual (Fig. 2).

The paper shows that its latents, the ODL representation of the observation difference, line up with the residual
action more simply than a baseline's latents line up with the action. Here the actor's latents z_t over some episodes
of each run's policy mean are embedded in 2-D by scikit-learn's ``TSNE`` (PCA initialisation, ``random_state`` the
seed, so the same seed gives the same picture), one row per run, coloured by the action a_t and, for RAL agents, by
the residual a_t - a_{t-1}: by their Euclidean norm, or by one action dimension (``dim``).

- ``embed(latents, seed, perplexity)``: the 2-D embedding, and the perplexity used.
- ``tsne(run_dirs, out, episodes=3, seed=0, perplexity=30, dim=None)``: writes ``tsne.png``, ``tsne.csv`` (one row per
  agent step: episode, step, the embedding, the colours) and ``tsne.json`` (per run: points, perplexity, the final KL
  divergence); returns what the JSON holds.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from resact_bench.analyze.output import labels, plt, save_figure, write_csv, write_json
from resact_bench.analyze.rollout import load_policies, rollout
from resact_bench.errors import AnalysisError

__all__ = ["embed", "tsne"]

MIN_POINTS = 5


def embed(latents: np.ndarray, seed: int, perplexity: float = 30.0) -> tuple[np.ndarray, float, float]:
    """t-SNE of (N, F) ``latents`` to (N, 2); the perplexity used (at most (N - 1) / 3) and the final KL divergence."""
    try:
        from sklearn.manifold import TSNE
    except ImportError as err:
        raise AnalysisError('tsne needs scikit-learn: pip install "resact-bench[analyze]"') from err
    if len(latents) < MIN_POINTS:
        raise AnalysisError(
            f"t-SNE needs at least {MIN_POINTS} agent steps, the rollout has {len(latents)}: roll out more --episodes"
        )
    used = min(float(perplexity), (len(latents) - 1) / 3)  # scikit-learn needs perplexity < N; a few neighbours each
    model = TSNE(n_components=2, perplexity=used, init="pca", learning_rate="auto", random_state=seed)
    return model.fit_transform(np.asarray(latents, dtype=np.float64)), used, float(model.kl_divergence_)


def _colour(values: np.ndarray, dim: int | None) -> np.ndarray:
    return np.linalg.norm(values, axis=1) if dim is None else values[:, dim]


def tsne(
    run_dirs: Sequence[str | Path],
    out: str | Path,
    *,
    episodes: int = 3,
    seed: int = 0,
    perplexity: float = 30.0,
    dim: int | None = None,
    agent_file: str | Path | None = None,
    env: str | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Embed each run's latents over ``episodes`` episodes (reset seeds ``seed + i``) and colour them."""
    if perplexity <= 0:
        raise AnalysisError(f"--perplexity must be > 0, got {perplexity}")
    out = Path(out)
    policies = load_policies(run_dirs, agent_file, env)
    for policy in policies:
        if dim is not None and not 0 <= dim < policy.action_dim:
            raise AnalysisError(
                f"--dim {dim}: agent {policy.agent!r} on {policy.task} has action dimensions 0..{policy.action_dim - 1}"
            )
    names = labels(policies)
    what = "norm" if dim is None else f"dim {dim}"
    fig, axes = plt.subplots(len(policies), 2, figsize=(8.4, 3.6 * len(policies)), squeeze=False)
    rows, report = [], {"episodes": episodes, "seed": seed, "colour": what, "runs": []}
    for r, (name, policy) in enumerate(zip(names, policies)):
        run = rollout(policy, episodes, seed, progress=progress)
        xy, used, kl = embed(run.latents, seed, perplexity)
        action = _colour(run.actions, dim)
        residual = _colour(run.residuals, dim) if policy.ral else np.full(len(xy), np.nan)
        panels = [(axes[r, 0], action, "a_t")] + ([(axes[r, 1], residual, "a_t - a_{t-1}")] if policy.ral else [])
        for ax, colour, title in panels:
            # the colour scale spans the 1st to 99th percentile, so that a few steps (an episode's first residual,
            # a_0 - 0) do not wash out the rest; one signed dimension gets a diverging map centred at 0
            low, high = np.percentile(colour, [1, 99])
            if dim is not None:
                high = max(abs(low), abs(high)) or 1.0
                low = -high
            points = ax.scatter(
                xy[:, 0],
                xy[:, 1],
                c=colour,
                s=7,
                cmap="coolwarm" if dim is not None else "viridis",
                vmin=low,
                vmax=high if high > low else None,
            )
            fig.colorbar(points, ax=ax, fraction=0.046, pad=0.02, extend="both").ax.tick_params(labelsize=7)
            ax.set_title(f"{name}: coloured by ${title}$ ({what})", fontsize=9)
            ax.set_xticks([]), ax.set_yticks([])
        if not policy.ral:
            axes[r, 1].axis("off")
            axes[r, 1].text(
                0.5,
                0.5,
                f"{policy.agent} has no RAL:\nits actor outputs a_t, not a residual",
                ha="center",
                va="center",
                fontsize=9,
                transform=axes[r, 1].transAxes,
            )
        rows.extend(
            (name, policy.agent, e, t, x, y, a, res)
            for e, t, (x, y), a, res in zip(run.episode, run.step, xy, action, residual)
        )
        report["runs"].append(
            {
                **policy.describe(),
                "label": name,
                "points": len(xy),
                "perplexity": used,
                "kl_divergence": kl,
                "returns": run.returns,
            }
        )
    fig.suptitle(
        f"t-SNE of the actor's latents $z_t$, {episodes} episodes (reset seeds {seed}+i), random_state {seed}",
        fontsize=10,
    )
    fig.tight_layout()
    save_figure(fig, out / "tsne.png")
    write_csv(
        out / "tsne.csv",
        (
            "run",
            "agent",
            "episode",
            "step",
            "x",
            "y",
            f"action_{what.replace(' ', '')}",
            f"residual_{what.replace(' ', '')}",
        ),
        rows,
    )
    write_json(out / "tsne.json", report)
    return report
