"""Drawing the guided primary samples for a wavefront: the tree mixed with uniform.

For each sample, with probability ``a`` (the guide probability) the D guided
numbers come from its region's tree, otherwise they stay uniform. The density of
the resulting vector is ``q(u) = (1 - a) + a * p_tree(u)``, evaluated for EVERY
sample at the vector it ended with (whichever way it was drawn); the integrator
weights the path by ``1 / q(u)``. See ``worker/integrators/pss_guided.py``.

``guided_trees`` (adaptive guiding) switches trees off: the samples of a tree
marked False are drawn with guide probability 0, i.e. uniform with q = 1. The
random streams are consumed the same way either way.
"""

from __future__ import annotations

import numpy as np


def draw_guided(forest, tree_ids: np.ndarray, dims: int, guide_prob: float,
                rng: np.random.Generator, guided_trees: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(u, w)``: u (N, dims) float32 in [0, 1), w = 1/q(u) (N,) float32."""
    n = len(tree_ids)
    u = rng.random((n, dims), dtype=np.float32)   # float32 draws lie in [0, 1) strictly
    if guided_trees is None:
        from_tree = rng.random(n) < guide_prob
        # One pass: tree samples are warped, the others keep u; both get p_tree at their final u.
        u, p_tree = forest.sample(tree_ids, u, from_tree)
        q = (1.0 - guide_prob) + guide_prob * p_tree
        return u, (1.0 / q).astype(np.float32)
    # The guide probability of each sample: a, or 0 where its tree is switched off. Only the
    # samples of switched-on trees go through the forest (the others keep u and q = 1).
    on = guided_trees[tree_ids]
    a = np.where(on, guide_prob, 0.0)
    from_tree = rng.random(n) < a
    p_tree = np.ones(n)
    if on.any():
        u[on], p_tree[on] = forest.sample(tree_ids[on], u[on], from_tree[on])
    q = (1.0 - a) + a * p_tree
    return u, (1.0 / q).astype(np.float32)
