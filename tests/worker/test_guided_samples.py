"""The guided numbers: uniform where they should be, the mixture's density exact, reproducible."""

import numpy as np
from scipy import stats

from worker.engine.guided_samples import draw_guided
from worker.engine.guiding import KDForest


def _trained_forest(num_trees=4, dims=2):
    forest = KDForest(num_trees=num_trees, dims=dims, split_threshold=8)
    rng = np.random.default_rng(3)
    ids = rng.integers(0, num_trees, 40000)
    u = rng.random((40000, dims))
    forest.collect(ids, u, np.where(u[:, 0] < 0.2, 10.0, 0.1))  # a peak every tree learns
    forest.update()
    return forest


def test_untrained_trees_give_uniform_numbers_and_weight_one():
    # An empty forest has density 1: u is the raw stream, which must be uniform in [0, 1).
    forest = KDForest(num_trees=3, dims=3)
    ids = np.repeat(np.arange(3), 100_000)
    u, w = draw_guided(forest, ids, 3, 0.5, seed=12345)
    assert u.dtype == np.float32 and (u >= 0).all() and (u < 1).all()
    assert (w == 1.0).all()
    for k in range(3):
        # Kolmogorov-Smirnov against U(0, 1): with 3e5 samples a p-value below 1e-4 means a
        # broken generator (a fixed seed makes the outcome deterministic).
        assert stats.kstest(u[:, k], "uniform").pvalue > 1e-4
    # Dimensions and neighbouring samples are uncorrelated (|r| ~ 1/sqrt(n) = 0.002).
    assert abs(np.corrcoef(u[:, 0], u[:, 1])[0, 1]) < 0.01
    assert abs(np.corrcoef(u[:-1, 0], u[1:, 0])[0, 1]) < 0.01


def test_weights_are_the_mixture_density_at_the_drawn_point():
    forest = _trained_forest()
    ids = np.random.default_rng(1).integers(0, 4, 200_000)
    u, w = draw_guided(forest, ids, 2, 0.5, seed=99)
    q = 0.5 + 0.5 * forest.pdf(ids, u)
    assert np.array_equal(w, (1.0 / q).astype(np.float32))
    # Half the samples come from the trees: the share of u0 < 0.2 is 0.5 * 0.2 + 0.5 * P_tree,
    # P_tree the trees' own mass there (a Monte Carlo integral of their density; ~0.9 here).
    v = np.random.default_rng(2).random((200_000, 2))
    p_tree_below = np.mean(forest.pdf(ids, v) * (v[:, 0] < 0.2))
    assert p_tree_below > 0.8
    assert abs((u[:, 0] < 0.2).mean() - (0.1 + 0.5 * p_tree_below)) < 0.01
    # E[1/q] over the mixture is 1 (the weights of an unbiased estimator of a constant).
    assert abs(w.astype(np.float64).mean() - 1.0) < 0.01


def test_same_seed_same_numbers_other_seed_other_numbers():
    forest = _trained_forest()
    ids = np.arange(50_000) % 4
    a = draw_guided(forest, ids, 2, 0.5, seed=5)
    b = draw_guided(forest, ids, 2, 0.5, seed=5)
    c = draw_guided(forest, ids, 2, 0.5, seed=6)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert not np.array_equal(a[0], c[0])
    # A sample's numbers depend on its index, not on the wavefront around it.
    head = draw_guided(forest, ids[:1000], 2, 0.5, seed=5)
    assert np.array_equal(head[0], a[0][:1000])
