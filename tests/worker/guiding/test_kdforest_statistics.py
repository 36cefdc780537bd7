"""Statistical tests of worker.engine.guiding.KDForest: the samples follow the
density that pdf reports (chi-square), the density is normalised, and the
guided estimator is unbiased.

Every test uses a fixed seed, so it is deterministic; the tolerances stated
in the comments are what a correct implementation passes with high
probability for any seed.
"""

import numpy as np
import pytest
from scipy.special import erf
from scipy.stats import chi2

from worker.engine.guiding import KDForest

P_VALUE_MIN = 0.01   # chi-square goodness of fit threshold
MIN_EXPECTED = 5.0   # cells expecting fewer samples are merged into one bin


# --------------------------------------------------------------------------
# Targets with known integrals over [0, 1)^D
# --------------------------------------------------------------------------
class Gaussians:
    """``floor + sum_k w_k * exp(-|u - c_k|^2 / (2 s_k^2))``."""

    def __init__(self, floor, bumps):
        self.floor = floor
        self.bumps = [(w, np.asarray(c, np.float64), s) for w, c, s in bumps]

    def __call__(self, u):
        u = np.asarray(u, np.float64)
        out = np.full(u.shape[0], self.floor)
        for w, c, s in self.bumps:
            out += w * np.exp(-((u - c) ** 2).sum(axis=1) / (2 * s * s))
        return out

    def integral(self):
        total = self.floor
        for w, c, s in self.bumps:
            # separable: prod over axes of int_0^1 exp(-(x-c)^2 / 2s^2) dx
            axis = s * np.sqrt(np.pi / 2) * (erf((1 - c) / (s * np.sqrt(2)))
                                            + erf(c / (s * np.sqrt(2))))
            total += w * np.prod(axis)
        return total


def disk(u):
    """Discontinuous target: 1 on a disk, 0.02 elsewhere (axes 0, 1)."""
    u = np.asarray(u, np.float64)
    inside = (u[:, 0] - 0.6) ** 2 + (u[:, 1] - 0.35) ** 2 < 0.15**2
    return np.where(inside, 1.0, 0.02)


TARGETS_2D = [
    Gaussians(1e-3, [(1.0, [0.3, 0.7], 0.05)]),
    Gaussians(0.01, [(1.0, [0.2, 0.2], 0.04), (0.5, [0.75, 0.6], 0.08)]),
    disk,
]
TARGETS_4D = [
    Gaussians(0.01, [(1.0, [0.3, 0.7, 0.5, 0.2], 0.1)]),
    Gaussians(0.02, [(1.0, [0.8, 0.2, 0.6, 0.9], 0.07),
                     (0.5, [0.2, 0.5, 0.3, 0.4], 0.12)]),
]


def train_forest(targets, dims, sizes, seed, **kwargs):
    """One tree per target, all in one forest, trained together for
    ``len(sizes)`` iterations of ``sizes[i]`` records: the first iteration
    draws uniformly and records f, later ones draw from the tree and record
    the estimator f / pdf (as the renderer does)."""
    rng = np.random.default_rng(seed)
    forest = KDForest(num_trees=len(targets), dims=dims, **kwargs)
    for n in sizes:
        ids = rng.integers(0, len(targets), n)
        u2, pdf = forest.sample(ids, rng.random((n, dims)))
        values = np.empty(n)
        for t, f in enumerate(targets):
            sel = ids == t
            values[sel] = f(u2[sel]) / pdf[sel]
        forest.collect(ids, u2, values)
        forest.update()
    return forest, rng


def cell_probabilities(forest, tree_id, cells):
    """Exact probability of each cell of a regular ``cells^D`` grid under the
    sampling tree, by intersecting the grid with the leaf boxes."""
    lo, hi, dens = forest.leaf_boxes(tree_id)
    edges = np.arange(cells + 1) / cells
    overlaps = [np.clip(np.minimum(hi[:, a, None], edges[None, 1:])
                        - np.maximum(lo[:, a, None], edges[None, :-1]), 0, None)
                for a in range(forest.dims)]
    letters = "abcdefgh"[: forest.dims]
    spec = "l," + ",".join("l" + x for x in letters) + "->" + letters
    return np.einsum(spec, dens, *overlaps).ravel()


def chi_square_p_value(forest, tree_id, cells, n, rng):
    """Chi-square goodness of fit of ``n`` samples against the pdf."""
    prob = cell_probabilities(forest, tree_id, cells)
    assert abs(prob.sum() - 1) < 1e-9
    u2, _ = forest.sample(tree_id, rng.random((n, forest.dims)))
    idx = np.floor(u2.astype(np.float64) * cells).astype(np.int64)
    flat = np.ravel_multi_index(idx.T, (cells,) * forest.dims)
    observed = np.bincount(flat, minlength=prob.size).astype(np.float64)
    expected = n * prob
    low = expected < MIN_EXPECTED
    obs = np.append(observed[~low], observed[low].sum())
    exp = np.append(expected[~low], expected[low].sum())
    if exp[-1] == 0:  # nothing merged
        obs, exp = obs[:-1], exp[:-1]
    stat = ((obs - exp) ** 2 / exp).sum()
    return chi2.sf(stat, len(exp) - 1)


# --------------------------------------------------------------------------
# Tests
# --------------------------------------------------------------------------
@pytest.mark.parametrize("iterations", [1, 3])
def test_chi_square_2d(iterations):
    forest, rng = train_forest(TARGETS_2D, 2, [150_000] * iterations, seed=21,
                               split_threshold=32)
    for t in range(len(TARGETS_2D)):
        assert forest.stats(t)["nodes"] > 100
        # goodness of fit on a 32x32 grid, 200k samples: p-value > 0.01
        assert chi_square_p_value(forest, t, 32, 200_000, rng) > P_VALUE_MIN


def test_chi_square_4d():
    forest, rng = train_forest(TARGETS_4D, 4, [200_000] * 2, seed=22,
                               split_threshold=32)
    for t in range(len(TARGETS_4D)):
        assert forest.stats(t)["max_depth"] >= 8
        # goodness of fit on an 8^4 grid, 300k samples: p-value > 0.01
        assert chi_square_p_value(forest, t, 8, 300_000, rng) > P_VALUE_MIN


def test_chi_square_detects_a_wrong_density():
    # Sanity check of the test itself: samples from a tree trained on a
    # different target must fail the goodness of fit against this tree.
    forest, rng = train_forest(TARGETS_2D[:2], 2, [150_000] * 2, seed=23,
                               split_threshold=32)
    prob = cell_probabilities(forest, 0, 32)
    u2, _ = forest.sample(1, rng.random((200_000, 2)))
    idx = np.floor(u2.astype(np.float64) * 32).astype(np.int64)
    observed = np.bincount(idx[:, 0] * 32 + idx[:, 1], minlength=1024)
    expected = 200_000 * prob
    keep = expected >= MIN_EXPECTED
    stat = ((observed[keep] - expected[keep]) ** 2 / expected[keep]).sum()
    assert chi2.sf(stat, keep.sum() - 1) < 1e-6


def test_density_integrates_to_one_over_refinement_iterations():
    forest, rng = train_forest(TARGETS_4D, 4, [100_000], seed=24,
                               split_threshold=16)
    for it in range(4):
        for t in range(len(TARGETS_4D)):
            lo, hi, dens = forest.leaf_boxes(t)
            # exact (leaf boxes): 1 up to float64 rounding
            assert abs((dens * np.prod(hi - lo, axis=1)).sum() - 1) < 1e-12
            # Monte Carlo: mean of pdf at uniform points, within 4 std errors
            p = forest.pdf(t, rng.random((200_000, 4)))
            assert abs(p.mean() - 1) < 4 * p.std() / np.sqrt(p.size)
        # next iteration: refine the same trees with guided records
        ids = rng.integers(0, 2, 100_000)
        u2, pdf = forest.sample(ids, rng.random((100_000, 4)))
        vals = np.where(ids == 0, TARGETS_4D[0](u2), TARGETS_4D[1](u2)) / pdf
        forest.collect(ids, u2, vals)
        forest.update()


DISK_INTEGRAL = 0.02 + (1 - 0.02) * np.pi * 0.15**2  # disk inside [0,1)^2


@pytest.mark.parametrize("dims,targets,integrals", [
    # (the 1000:1 peak TARGETS_2D[0] is covered by the mixture test below)
    (2, TARGETS_2D[1:], [TARGETS_2D[1].integral(), DISK_INTEGRAL]),
    (4, TARGETS_4D, [f.integral() for f in TARGETS_4D]),
])
@pytest.mark.parametrize("sizes", [[150_000], [100_000, 200_000]])
def test_guided_estimator_is_unbiased(dims, targets, integrals, sizes):
    # Record counts double per iteration, as in a progressive renderer.
    forest, rng = train_forest(targets, dims, sizes, seed=25,
                               split_threshold=32)
    n = 400_000
    for t, (f, exact) in enumerate(zip(targets, integrals)):
        u = rng.random((n, dims))
        u2, pdf = forest.sample(t, u)
        est = f(u2) / pdf
        # E[f(u2) / pdf] equals the integral of f within 4 standard errors
        assert abs(est.mean() - exact) < 4 * est.std() / np.sqrt(n)
        # guiding must help on these peaked targets: variance at least 2x
        # smaller than uniform sampling of the same f
        assert est.var() * 2 < f(u).var()


def test_defensive_mixture_is_unbiased_after_many_iterations():
    # With "refine rather than rebuild", a leaf that gets no record in an
    # iteration keeps only the P_EPS clamp's share of probability, so after
    # several guided iterations on a 1000:1 peak a few floor leaves are
    # sampled far too rarely: the pure tree estimator is still unbiased but
    # heavy-tailed.  A renderer therefore mixes the tree with uniform
    # sampling (the paper's MIS with guide probability 0.5); that mixture's
    # estimator must match the integral within 4 standard errors.
    f = TARGETS_2D[0]
    forest, rng = train_forest([f], 2, [150_000] * 3, seed=27,
                               split_threshold=32)
    n = 400_000
    u2, _ = forest.sample(0, rng.random((n, 2)))
    pick = rng.random(n) < 0.5   # tree with probability 0.5, else uniform
    x = np.where(pick[:, None], u2, rng.random((n, 2)).astype(np.float32))
    p_mix = 0.5 * forest.pdf(0, x) + 0.5
    est = f(x) / p_mix
    assert abs(est.mean() - f.integral()) < 4 * est.std() / np.sqrt(n)
    # the starved leaves exist, and their density is still > 0
    lo, hi, dens = forest.leaf_boxes(0)
    assert dens.min() > 0 and dens.min() < 1e-6
