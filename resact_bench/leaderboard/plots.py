"""PNG figures of the leaderboard (matplotlib with the non-interactive Agg backend, selected on import).

- ``agent_colors(agents)``: one fixed colour per agent, shared by every figure.
- ``learning_curves(path, task, curves, paper_points)``: return vs environment steps per agent, mean over seeds with
  a 95% bootstrap CI band, and the paper's mean ± std at its budgets as error bars.
- ``interval_estimates(path, estimates)``: rliable's interval-estimate plot (IQM, mean, optimality gap).
- ``performance_profiles(path, taus, profiles)``: rliable's performance-profile plot with CI bands.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display needed, none opened

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from rliable import plot_utils  # noqa: E402

from resact_bench.leaderboard.stats import METRICS, Estimate  # noqa: E402

__all__ = ["Curve", "PaperPoint", "agent_colors", "learning_curves", "interval_estimates", "performance_profiles"]


@dataclass(frozen=True)
class Curve:
    label: str
    steps: np.ndarray
    """Environment steps of each point."""
    mean: np.ndarray
    low: np.ndarray
    high: np.ndarray
    n: np.ndarray
    """Seeds behind each point."""
    color: object


@dataclass(frozen=True)
class PaperPoint:
    label: str
    env_steps: int
    mean: float
    std: float
    color: object


def agent_colors(agents: list[str]) -> dict[str, object]:
    palette = plt.get_cmap("tab10").colors
    return {agent: palette[i % len(palette)] for i, agent in enumerate(agents)}


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight", metadata={"Software": None})
    plt.close(fig)
    return path


def learning_curves(path: Path, task: str, curves: list[Curve], paper_points: list[PaperPoint]) -> Path:
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for curve in curves:
        ax.plot(
            curve.steps,
            curve.mean,
            color=curve.color,
            lw=2,
            label=f"{curve.label} (ours, n={int(curve.n.max())})",
            marker="o" if len(curve.steps) < 3 else None,
            ms=4,
        )
        ax.fill_between(curve.steps, curve.low, curve.high, color=curve.color, alpha=0.2, lw=0)
    labelled = set()
    for point in paper_points:
        ax.errorbar(
            [point.env_steps],
            [point.mean],
            yerr=[point.std],
            color=point.color,
            marker="D",
            mfc="white",
            ms=6,
            capsize=3,
            ls="none",
            label=None if point.label in labelled else f"{point.label} (paper)",
        )
        labelled.add(point.label)
    ax.set_title(task)
    ax.set_xlabel("environment steps (simulator steps, action repeat included)")
    ax.set_ylabel("evaluation return")
    ax.ticklabel_format(axis="x", style="sci", scilimits=(3, 3))
    ax.grid(alpha=0.25)
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(fontsize="small", loc="best")
    return _save(fig, path)


def interval_estimates(
    path: Path, estimates: dict[str, dict[str, Estimate]], colors: dict[str, object], title: str
) -> Path:
    algorithms = list(estimates)
    points = {a: np.array([estimates[a][m].point for m in METRICS]) for a in algorithms}
    intervals = {
        a: np.array([[estimates[a][m].low for m in METRICS], [estimates[a][m].high for m in METRICS]])
        for a in algorithms
    }
    fig, _ = plot_utils.plot_interval_estimates(
        points,
        intervals,
        metric_names=list(METRICS),
        algorithms=algorithms,
        colors=colors,
        row_height=max(0.45, 1.6 / len(algorithms)),
        xlabel="Normalised score",
        xlabel_y_coordinate=-0.25,
        # rliable's 4 ticks and 0.11 gap let one panel's last label run into the next one's first
        max_ticks=3,
        wspace=0.3,
    )
    fig.suptitle(title, y=1.0 + 0.5 / fig.get_figheight())
    return _save(fig, path)


def performance_profiles(
    path: Path,
    taus: np.ndarray,
    profiles: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
    colors: dict[str, object],
    title: str,
) -> Path:
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    plot_utils.plot_performance_profiles(
        {k: v[0] for k, v in profiles.items()},
        taus,
        performance_profile_cis={k: (v[1], v[2]) for k, v in profiles.items()},
        colors=colors,
        ax=ax,
        xlabel=r"normalised score ($\tau$)",
        ylabel=r"fraction of runs with score $> \tau$",
        labelsize="medium",
        ticklabelsize="medium",
    )
    ax.legend(fontsize="small", loc="lower left")
    ax.set_title(title)
    return _save(fig, path)
