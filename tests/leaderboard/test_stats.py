"""The vectorised bootstrap statistics agree with rliable's estimators."""

from __future__ import annotations

import numpy as np
import pytest
from rliable import metrics as rly

from resact_bench.leaderboard import stats


@pytest.fixture
def scores():
    return np.random.default_rng(3).uniform(0, 1.2, size=(5, 4))


def test_vectorised_estimators_equal_rliable_on_every_bootstrap_sample(scores):
    rng = np.random.default_rng(0)
    samples = stats.stratified_resample(scores, 50, rng)
    assert samples.shape == (50, 5, 4)
    for column in range(4):  # stratified: a sample's column holds only that task's scores
        assert np.isin(samples[:, :, column], scores[:, column]).all()
    np.testing.assert_allclose(stats._iqm(samples), [rly.aggregate_iqm(s) for s in samples])
    np.testing.assert_allclose(stats._mean(samples), [rly.aggregate_mean(s) for s in samples])
    np.testing.assert_allclose(stats._optimality_gap(samples), [rly.aggregate_optimality_gap(s) for s in samples])
    other = stats.stratified_resample(np.round(scores[:3] * 2, 1) / 2, 50, rng)  # ties included
    np.testing.assert_allclose(stats._probability_of_improvement(samples, other),
                               [rly.probability_of_improvement(x, y) for x, y in zip(samples, other)])


def test_aggregate_points_cis_and_seeding(scores):
    est = stats.aggregate(scores, reps=2000, seed=1)
    assert est["IQM"].point == pytest.approx(rly.aggregate_iqm(scores))
    assert est["Mean"].point == pytest.approx(scores.mean())
    for e in est.values():
        assert e.low <= e.point <= e.high and e.low < e.high
    assert stats.aggregate(scores, reps=2000, seed=1) == est
    assert stats.aggregate(scores, reps=2000, seed=2) != est


def test_degenerate_inputs_do_not_crash():
    one = np.array([[0.4, 0.6]])  # one run per task
    est = stats.aggregate(one, reps=0)
    assert est["Mean"] == stats.Estimate(0.5, 0.5, 0.5)
    assert stats.aggregate(np.array([[0.3]]), reps=100)["IQM"].point == pytest.approx(0.3)
    poi = stats.probability_of_improvement(np.array([[0.5]]), np.array([[0.5]]), reps=0)
    assert poi.point == 0.5
    profile, low, high = stats.performance_profile(one, np.array([0.0, 0.5, 1.0]), reps=0)
    np.testing.assert_allclose(profile, [1.0, 0.5, 0.0])


def test_probability_of_improvement_by_hand():
    x, y = np.array([[0.1], [0.15]]), np.array([[0.1], [0.3]])
    # pairs: tie (1/2), 0.1 < 0.3 (0), 0.15 > 0.1 (1), 0.15 < 0.3 (0): 1.5 / 4
    assert stats.probability_of_improvement(x, y, reps=500).point == pytest.approx(0.375)


def test_score_matrix_truncates_to_a_rectangle():
    matrix, dropped = stats.score_matrix([[0.1, 0.2, 0.3], [0.4, 0.5]])
    assert matrix.shape == (2, 2) and dropped == 1
    np.testing.assert_allclose(matrix, [[0.1, 0.4], [0.2, 0.5]])


def test_intervals_agree_with_rliable_library_where_it_imports(scores):
    try:
        from rliable import library
    except (ImportError, TypeError) as err:  # arch 7.2 raises TypeError at import with pandas 3.1
        pytest.skip(f"rliable.library does not import here: {type(err).__name__}: {err}")
    np.random.seed(0)  # rliable.library draws from the global state
    _, ci = library.get_interval_estimates({"x": scores}, lambda s: np.array([rly.aggregate_mean(s)]), reps=4000)
    est = stats.aggregate(scores, reps=4000)["Mean"]
    assert est.low == pytest.approx(ci["x"][0, 0], abs=0.02) and est.high == pytest.approx(ci["x"][1, 0], abs=0.02)
