"""Drawing the guided primary samples for a wavefront: the tree mixed with uniform.

For each sample, with probability ``a`` (the guide probability) the D guided
numbers come from its region's tree, otherwise they stay uniform. The density of
the resulting vector is ``q(u) = (1 - a) + a * p_tree(u)``, evaluated for EVERY
sample at the vector it ended with (whichever way it was drawn); the integrator
weights the path by ``1 / q(u)``. See ``worker/engine/integrators/pss_guided.py``.

``guided_trees`` (adaptive guiding) switches trees off: the samples of a tree
marked False are drawn with guide probability 0, i.e. uniform with q = 1, and
skip the forest. The random numbers of a sample do not depend on that.

The random numbers come from SplitMix64 (Steele et al. 2014) at position
``i * (D + 1) + k`` of the stream of ``seed``: D uniform numbers and one coin per
sample, drawn in parallel numba loops (NumPy's generator and the mixture
arithmetic cost about 50 ns a sample, a tenth of a cheap scene's whole sample).
Each sample's numbers depend only on (seed, i), so the result is the same on any
number of threads.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from worker.engine.guiding.kdtree_kernels import PARALLEL_CHUNK as _CHUNK  # the tree kernels' task size

_GAMMA = np.uint64(0x9E3779B97F4A7C15)   # SplitMix64's increment (the golden ratio)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)


@njit(inline="always")
def _splitmix64(state):
    z = state
    z = (z ^ (z >> np.uint64(30))) * _MIX1
    z = (z ^ (z >> np.uint64(27))) * _MIX2
    return z ^ (z >> np.uint64(31))


@njit(parallel=True, cache=True)
def _uniform_numbers(seed, tree_ids, prob_per_tree, out_u, out_from_tree):
    """u[i, k] in [0, 1) on the float32 grid of 2^-24, and the coin ``from_tree[i]``."""
    n, dims = out_u.shape
    stride = np.uint64(dims + 1)
    base = np.uint64(seed)
    for c in prange((n + _CHUNK - 1) // _CHUNK):
        for i in range(c * _CHUNK, min(n, (c + 1) * _CHUNK)):
            position = np.uint64(i) * stride
            for k in range(dims):
                z = _splitmix64(base + (position + np.uint64(k + 1)) * _GAMMA)
                out_u[i, k] = np.float32(z >> np.uint64(40)) * np.float32(2.0 ** -24)
            z = _splitmix64(base + (position + np.uint64(dims + 1)) * _GAMMA)
            coin = np.float64(z >> np.uint64(11)) * (2.0 ** -53)
            out_from_tree[i] = coin < prob_per_tree[tree_ids[i]]


@njit(parallel=True, cache=True)
def _weights(tree_ids, prob_per_tree, p_tree, out_w):
    """w = 1 / q = 1 / ((1 - a) + a * p_tree), a the sample's guide probability."""
    n = p_tree.shape[0]
    for c in prange((n + _CHUNK - 1) // _CHUNK):
        for i in range(c * _CHUNK, min(n, (c + 1) * _CHUNK)):
            a = prob_per_tree[tree_ids[i]]
            out_w[i] = np.float32(1.0 / ((1.0 - a) + a * p_tree[i]))


def draw_guided(forest, tree_ids: np.ndarray, dims: int, guide_prob: float, seed: int,
                guided_trees: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(u, w)``: u (N, dims) float32 in [0, 1), w = 1/q(u) (N,) float32."""
    tree_ids = np.ascontiguousarray(tree_ids, dtype=np.int64)
    n = len(tree_ids)
    # The guide probability of each tree: a, or 0 where adaptive guiding switched it off.
    on_trees = np.ones(forest.num_trees, dtype=bool) if guided_trees is None else np.asarray(guided_trees, bool)
    prob_per_tree = np.where(on_trees, float(guide_prob), 0.0)
    u = np.empty((n, dims), dtype=np.float32)
    from_tree = np.empty(n, dtype=np.bool_)
    _uniform_numbers(np.uint64(seed & 0xFFFFFFFFFFFFFFFF), tree_ids, prob_per_tree, u, from_tree)
    if guided_trees is None:
        # One pass: tree samples are warped, the others keep u; both get p_tree at their final u.
        u, p_tree = forest.sample(tree_ids, u, from_tree)
    else:
        # Only the samples of switched-on trees go through the forest (the others keep u, q = 1).
        on = on_trees[tree_ids]
        p_tree = np.ones(n)
        if on.any():
            u[on], p_tree[on] = forest.sample(tree_ids[on], u[on], from_tree[on])
    w = np.empty(n, dtype=np.float32)
    _weights(tree_ids, prob_per_tree, p_tree, w)
    return u, w
