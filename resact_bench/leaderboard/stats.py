"""Aggregate statistics over tasks (Agarwal et al. 2021, rliable): IQM, mean, optimality gap, probability of
improvement, performance profiles, each with stratified-bootstrap 95% confidence intervals.

- ``score_matrix(runs_by_task, tasks, budget, max_scores)``: normalised scores as a (runs x tasks) matrix.
- ``aggregate(matrix, reps, seed)``: ``Estimate`` of IQM, mean and optimality gap.
- ``probability_of_improvement(x, y, reps, seed)``: ``Estimate`` of P(X > Y) averaged over tasks.
- ``performance_profile(matrix, taus, reps, seed)``: fraction of runs above each threshold, with CI bands.

Point estimates are rliable's own estimators (``rliable.metrics``). The confidence intervals use rliable's
stratified bootstrap scheme (``rliable.library.StratifiedBootstrap``: runs resampled with replacement within each
task; for probability of improvement each algorithm resampled independently; percentile intervals), written out
here in vectorised numpy with a seeded ``numpy.random.Generator``. Two reasons: ``rliable.library`` draws its
indices from numpy's *global* random state (its ``random_state`` argument does not reach them), so a leaderboard
regenerated from the same runs would change every time; and it imports ``arch``, and arch 7.2.0 does not import
with pandas 3.1 (``TypeError`` in ``deprecate_kwarg``). ``tests/leaderboard/test_stats.py`` checks the vectorised
estimators against ``rliable.metrics`` on bootstrap samples, and against ``rliable.library`` where it imports.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.stats
from rliable import metrics as rly

__all__ = [
    "Estimate",
    "METRICS",
    "score_matrix",
    "aggregate",
    "probability_of_improvement",
    "performance_profile",
    "stratified_resample",
]

METRICS = ("IQM", "Mean", "Optimality gap")
"""The aggregate metrics of ``aggregate``, in order (higher is better except optimality gap)."""


@dataclass(frozen=True)
class Estimate:
    point: float
    low: float
    high: float
    """95% CI bounds (equal to ``point`` when there is a single run per task: no spread to resample)."""


def stratified_resample(matrix: np.ndarray, reps: int, rng: np.random.Generator) -> np.ndarray:
    """(reps, runs, tasks): each task's column resampled with replacement over its runs (stratified bootstrap)."""
    n_runs, n_tasks = matrix.shape
    idx = rng.integers(0, n_runs, size=(reps, n_runs, n_tasks))
    return np.take_along_axis(matrix[None, :, :], idx, axis=1)


def _iqm(samples: np.ndarray) -> np.ndarray:
    return scipy.stats.trim_mean(samples.reshape(samples.shape[0], -1), proportiontocut=0.25, axis=1)


def _mean(samples: np.ndarray) -> np.ndarray:
    return samples.mean(axis=1).mean(axis=1)  # mean of per-task means, as rliable.metrics.aggregate_mean


def _optimality_gap(samples: np.ndarray, gamma: float = 1.0) -> np.ndarray:
    return gamma - np.minimum(samples, gamma).reshape(samples.shape[0], -1).mean(axis=1)


def _probability_of_improvement(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """x (reps, nx, tasks), y (reps, ny, tasks) -> (reps,): mean over tasks of P(x > y) + P(x == y) / 2.

    This is the Mann-Whitney U statistic over nx * ny that ``rliable.metrics.probability_of_improvement`` computes.
    """
    out = np.empty(x.shape[0])
    for start in range(0, x.shape[0], 2048):  # bounded memory: (chunk, nx, ny, tasks) comparisons at a time
        xc, yc = x[start:start + 2048, :, None, :], y[start:start + 2048, None, :, :]
        greater, ties = (xc > yc).mean(axis=(1, 2)), (xc == yc).mean(axis=(1, 2))
        out[start:start + 2048] = (greater + 0.5 * ties).mean(axis=1)
    return out


_AGGREGATES = (
    (rly.aggregate_iqm, _iqm),
    (rly.aggregate_mean, _mean),
    (rly.aggregate_optimality_gap, _optimality_gap),
)


def _interval(values: np.ndarray) -> tuple[float, float]:
    low, high = np.percentile(values, [2.5, 97.5])
    return float(low), float(high)


def score_matrix(scores_by_task: list[list[float]]) -> tuple[np.ndarray, int]:
    """A (runs x tasks) matrix from per-task score lists: tasks with more runs keep their first ``min`` runs.

    Returns the matrix and how many scores were dropped to make the columns equal (0 when all tasks have as many
    runs; rliable needs a rectangle).
    """
    n = min(len(s) for s in scores_by_task)
    dropped = sum(len(s) - n for s in scores_by_task)
    return np.array([s[:n] for s in scores_by_task], dtype=float).T, dropped


def aggregate(matrix: np.ndarray, reps: int, seed: int = 0) -> dict[str, Estimate]:
    """IQM, mean and optimality gap (normalised scores, gamma = 1) of a (runs x tasks) matrix, with 95% CIs."""
    rng = np.random.default_rng(seed)
    samples = stratified_resample(matrix, reps, rng) if reps > 0 else None
    out = {}
    for name, (point_fn, boot_fn) in zip(METRICS, _AGGREGATES):
        point = float(point_fn(matrix))
        low, high = _interval(boot_fn(samples)) if samples is not None else (point, point)
        out[name] = Estimate(point, low, high)
    return out


def probability_of_improvement(x: np.ndarray, y: np.ndarray, reps: int, seed: int = 0) -> Estimate:
    """P(X > Y) averaged over tasks, x (runs_x x tasks) and y (runs_y x tasks) on the same tasks, with a 95% CI."""
    point = float(rly.probability_of_improvement(x, y))
    if reps <= 0:
        return Estimate(point, point, point)
    rng = np.random.default_rng(seed)
    xs, ys = stratified_resample(x, reps, rng), stratified_resample(y, reps, rng)
    return Estimate(point, *_interval(_probability_of_improvement(xs, ys)))


def performance_profile(
    matrix: np.ndarray, taus: np.ndarray, reps: int, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Score distribution (fraction of all runs x tasks with normalised score > tau) and its 95% CI band."""
    profile = (matrix.reshape(-1)[None, :] > taus[:, None]).mean(axis=1)
    if reps <= 0:
        return profile, profile, profile
    rng = np.random.default_rng(seed)
    samples = stratified_resample(matrix, reps, rng).reshape(reps, -1)
    boot = (samples[:, None, :] > taus[None, :, None]).mean(axis=2)  # (reps, taus)
    low, high = np.percentile(boot, [2.5, 97.5], axis=0)
    return profile, low, high
