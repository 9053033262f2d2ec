"""Aggregate statistics over tasks (Agarwal et al. 2021), computed by rliable: IQM, mean, optimality gap,
probability of improvement, performance profiles and learning-curve bands, each with a stratified-bootstrap 95% CI.

- ``Estimate``: a point estimate and its 95% CI.
- ``score_matrix(scores_by_task)``: per-task score lists as the (runs x tasks) matrix rliable takes.
- ``aggregate(matrix, reps, seed)``: ``Estimate`` of IQM, mean and optimality gap.
- ``probability_of_improvement(x, y, reps, seed)``: ``Estimate`` of P(X > Y) averaged over tasks.
- ``performance_profile(matrix, taus, reps, seed)``: score distribution and its CI band.
- ``step_means(matrix, reps, seed)``: mean over runs at each evaluation step of a (runs x steps) matrix, with its CI
  band (each step a stratum, as rliable's sample-efficiency curves).

Point estimates are ``rliable.metrics``; intervals are ``rliable.library``'s (``get_interval_estimates``,
``create_performance_profile``): runs resampled with replacement within each task, percentile intervals; for
probability of improvement each algorithm resampled independently (``StratifiedIndependentBootstrap``).
rliable draws its indices from numpy's *global* random state (``np.random.choice``; its ``random_state`` argument
does not reach them), so each function seeds that state with ``seed`` and restores it afterwards: the same runs and
seed give the same document, and the caller's random stream is left as it was. ``reps=0`` gives point estimates
only (interval = point), as does rliable's own bootstrap on one run per task.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
from rliable import library as rly
from rliable import metrics

__all__ = [
    "Estimate",
    "METRICS",
    "score_matrix",
    "aggregate",
    "probability_of_improvement",
    "performance_profile",
    "step_means",
]

METRICS = ("IQM", "Mean", "Optimality gap")
"""The aggregate metrics of ``aggregate``, in order (higher is better except optimality gap)."""


@dataclass(frozen=True)
class Estimate:
    point: float
    low: float
    high: float
    """95% CI bounds (equal to ``point`` when there is a single run per task: no spread to resample)."""


@contextmanager
def _seeded(seed: int) -> Iterator[None]:
    """numpy's global random state (the one rliable draws from) seeded with ``seed`` inside the block, then restored."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def _interval_estimates(
    func: Callable[..., np.ndarray], scores: np.ndarray | tuple[np.ndarray, ...], reps: int, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Point, lower and upper 95% bound of ``func`` on ``scores`` (a matrix, or a tuple resampled independently)."""
    if reps <= 0:
        point = np.atleast_1d(func(*scores) if isinstance(scores, tuple) else func(scores))
        return point, point, point
    with _seeded(seed):
        points, intervals = rly.get_interval_estimates({"x": scores}, func, reps=reps)
    return np.atleast_1d(points["x"]), intervals["x"][0], intervals["x"][1]


def _aggregates(matrix: np.ndarray) -> np.ndarray:
    """IQM, mean and optimality gap (gamma = 1) of normalised scores, in the order of ``METRICS``."""
    return np.array(
        [metrics.aggregate_iqm(matrix), metrics.aggregate_mean(matrix), metrics.aggregate_optimality_gap(matrix)]
    )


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
    points, lows, highs = _interval_estimates(_aggregates, matrix, reps, seed)
    return {name: Estimate(float(p), float(lo), float(hi)) for name, p, lo, hi in zip(METRICS, points, lows, highs)}


def probability_of_improvement(x: np.ndarray, y: np.ndarray, reps: int, seed: int = 0) -> Estimate:
    """P(X > Y) averaged over tasks, x (runs_x x tasks) and y (runs_y x tasks) on the same tasks, with a 95% CI."""
    point, low, high = _interval_estimates(metrics.probability_of_improvement, (x, y), reps, seed)
    return Estimate(float(point[0]), float(low[0]), float(high[0]))


def performance_profile(
    matrix: np.ndarray, taus: np.ndarray, reps: int, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Score distribution (fraction of all runs x tasks with normalised score > tau) and its 95% CI band."""
    if reps <= 0:
        profile = rly.score_distributions(matrix, taus)
        return profile, profile, profile
    with _seeded(seed):
        profiles, intervals = rly.create_performance_profile({"x": matrix}, taus, reps=reps)
    return profiles["x"], intervals["x"][0], intervals["x"][1]


def step_means(matrix: np.ndarray, reps: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over runs at each step of a (runs x steps) matrix, and its 95% CI band (runs resampled at each step)."""
    return _interval_estimates(lambda scores: scores.mean(axis=0), matrix, reps, seed)
