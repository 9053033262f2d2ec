"""The rliable statistics: point estimates equal hand computations, CIs hold them, the seeded bootstrap repeats."""

from __future__ import annotations

import numpy as np
import pytest
from rliable import library as rly
from rliable import metrics

from resact_bench.leaderboard import stats

# 2 runs x 4 tasks of normalised scores; flattened and sorted: 0.1 0.2 0.3 0.4 0.5 0.6 0.9 1.4
SCORES = np.array([[0.1, 0.5, 0.3, 1.4], [0.2, 0.6, 0.4, 0.9]])


@pytest.fixture
def scores():
    return np.random.default_rng(3).uniform(0, 1.2, size=(5, 4))


def test_point_estimates_by_hand():
    est = stats.aggregate(SCORES, reps=0)
    assert est["IQM"].point == pytest.approx((0.3 + 0.4 + 0.5 + 0.6) / 4)  # middle half of the 8 scores
    assert est["Mean"].point == pytest.approx(4.4 / 8)
    assert est["Optimality gap"].point == pytest.approx(1 - (4.4 - 0.4) / 8)  # 1.4 counts as 1 (gamma = 1)
    profile, low, high = stats.performance_profile(SCORES, np.array([0.0, 0.35, 1.0]), reps=0)
    np.testing.assert_allclose(profile, [1.0, 5 / 8, 1 / 8])
    mean, low, high = stats.step_means(SCORES, reps=0)
    np.testing.assert_allclose(mean, [0.15, 0.55, 0.35, 1.15])


def test_cis_contain_the_point_estimate(scores):
    est = stats.aggregate(scores, reps=200, seed=1)
    for e in est.values():
        assert e.low <= e.point <= e.high and e.low < e.high
    taus = np.linspace(0, 1.2, 7)
    profile, low, high = stats.performance_profile(scores, taus, reps=100, seed=1)
    assert (low <= profile).all() and (profile <= high).all()
    mean, low, high = stats.step_means(scores, reps=100, seed=1)
    np.testing.assert_allclose(mean, scores.mean(axis=0))
    assert (low <= mean).all() and (mean <= high).all() and (low < high).all()


def test_bootstrap_is_seeded_and_leaves_the_global_random_state_alone(scores):
    np.random.seed(123)
    before = np.random.get_state()
    est = stats.aggregate(scores, reps=200, seed=1)
    after = np.random.get_state()
    assert all(np.array_equal(a, b) for a, b in zip(before, after))
    np.random.seed(7)  # whatever the caller's state, the same seed gives the same intervals
    assert stats.aggregate(scores, reps=200, seed=1) == est
    assert stats.aggregate(scores, reps=200, seed=2) != est
    # and they are rliable's own, drawn from numpy's global state seeded with ``seed``
    np.random.seed(1)
    _, ci = rly.get_interval_estimates({"x": scores}, lambda s: np.array([metrics.aggregate_iqm(s)]), reps=200)
    assert (est["IQM"].low, est["IQM"].high) == (ci["x"][0, 0], ci["x"][1, 0])


def test_probability_of_improvement_by_hand():
    x, y = np.array([[0.1], [0.15]]), np.array([[0.1], [0.3]])
    # pairs: tie (1/2), 0.1 < 0.3 (0), 0.15 > 0.1 (1), 0.15 < 0.3 (0): 1.5 / 4
    poi = stats.probability_of_improvement(x, y, reps=100)
    assert poi.point == pytest.approx(0.375)
    assert 0.0 <= poi.low <= poi.point <= poi.high <= 1.0
    assert stats.probability_of_improvement(x, y, reps=100) == poi


def test_degenerate_inputs_do_not_crash():
    one = np.array([[0.4, 0.6]])  # one run per task
    assert stats.aggregate(one, reps=0)["Mean"] == stats.Estimate(0.5, 0.5, 0.5)
    assert stats.aggregate(one, reps=20)["Mean"] == stats.Estimate(0.5, 0.5, 0.5)  # nothing to resample
    assert stats.aggregate(np.array([[0.3]]), reps=20)["IQM"] == stats.Estimate(0.3, 0.3, 0.3)  # 1 task, 1 run
    assert stats.probability_of_improvement(np.array([[0.5]]), np.array([[0.5]]), reps=0).point == 0.5
    assert stats.probability_of_improvement(np.array([[0.5]]), np.array([[0.2], [0.7]]), reps=20).point == 0.5
    profile, low, high = stats.performance_profile(one, np.array([0.0, 0.5, 1.0]), reps=0)
    np.testing.assert_allclose(profile, [1.0, 0.5, 0.0])
    mean, low, high = stats.step_means(np.array([[3.0, 4.0]]), reps=20)
    np.testing.assert_allclose([mean, low, high], [[3.0, 4.0]] * 3)


def test_score_matrix_truncates_to_a_rectangle():
    matrix, dropped = stats.score_matrix([[0.1, 0.2, 0.3], [0.4, 0.5]])
    assert matrix.shape == (2, 2) and dropped == 1
    np.testing.assert_allclose(matrix, [[0.1, 0.4], [0.2, 0.5]])
