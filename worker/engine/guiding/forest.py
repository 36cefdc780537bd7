"""A forest of primary-sample-space k-d trees (Guo et al., EGSR 2018, 3.3-3.6).

:class:`KDForest` holds ``num_trees`` independent k-d trees over the unit
cube ``[0, 1)^D`` of primary samples (one tree per image tile, say).  Each
tree learns, from the estimator values of the paths rendered in one
iteration, where in primary sample space the contribution is, and in the
next iteration warps uniform random numbers towards it.  A renderer uses it
like this (Algorithm 1 of the paper)::

    forest = KDForest(num_trees=T, dims=D)
    for iteration in range(n):
        u2, pdf = forest.sample(tree_ids, u)   # u uniform in [0,1)^D
        values = f(u2) / pdf                   # the paths' estimator values
        forest.collect(tree_ids, u2, values)
        forest.update()

Every tree is a k-d tree that cycles the split axis round robin (depth ``d``
splits axis ``d % D``) and always splits a node at the centre of its range.
A point goes to the right child iff ``u[axis] >= mid``.

Design decisions
----------------
1. **Two trees per tree id** (paper 3.5): a *collection* tree, filled during
   the current iteration, and a *sampling* tree, the previous iteration's
   result.  ``update()`` turns the collection tree into the sampling tree.  A
   fresh forest's sampling tree is a single root without mass: it samples
   uniformly with density exactly 1.  A tree that received no records (or
   only zero values) in an iteration also becomes uniform (density 1).

2. **Collection tree storage**: flat numpy arrays in one pool shared by all
   trees.  Children are allocated as an adjacent pair appended at the end of
   the pool; an inner node stores the index of its left child (right =
   left + 1).  Per node: float64 value sum (so 10^7 records of 1e-3 stay
   exact to 1e-6 relative), int32 record count, int32 child index: 16 bytes
   per node.  ``collect`` adds each record's value to every node on its
   root-to-leaf path and increments the leaf's count.  When a leaf's count
   reaches ``split_threshold``, ``depth < max_depth`` and the tree has room
   for two more nodes (never more than ``max_nodes_per_tree``), the leaf
   splits; each child starts with HALF of the parent's value and half
   (rounded down) of its count -- the records are not stored, so they are
   assumed to be spread evenly.  This keeps ``parent == left + right``
   exactly, which is what keeps the density normalised.  Leaf counts
   saturate at the threshold (no overflow).  Splits refused because the node
   budget is spent are counted in ``stats()["splits_refused"]`` (once per
   leaf, when its count reaches the threshold).

3. **Refine rather than rebuild**: after ``update()`` the next collection
   tree keeps the structure of the tree just finished (same splits; values
   and counts reset to zero) and continues to split as records arrive.  Nodes
   are never merged, so a tree only grows, up to ``max_nodes_per_tree``.

4. **Sampling tree** (read-only, compact): built in ``update()`` in the
   paper's pointer-less pre-order layout (3.3.1): the left child immediately
   follows its parent, an inner node stores the index of its right child (in
   the pool of all sampling trees, where each tree is a contiguous block), a
   leaf stores -1.  8 bytes per node: int32 index + float32
   ``p_left = v_left / v_node``, the *conditional* probability of the left
   child (conditional probabilities cannot overflow float32 for values
   spanning 1e-30..1e30; raw float32 sums could).  ``p_left`` is computed in
   float64, clamped to ``[eps, 1 - eps]`` with ``eps = 1e-6``
   (:data:`~worker.engine.guiding.kdtree_kernels.P_EPS`) so that the density is > 0
   everywhere, and stored as float32; a node with zero or non-finite mass
   gets ``p_left = 0.5`` (uniform below it).  ``sample`` and ``pdf`` both use
   the same stored float32 value (cast to float64), so they agree exactly.

5. **Sampling = hierarchical sample warping** (keeps the stratification of
   the input samples): carry local coordinates ``t`` in the current node; at
   an inner node with split axis ``a`` and left probability ``p``: if
   ``t[a] < p`` then ``t[a] /= p`` and go left, else ``t[a] = (t[a] - p) /
   (1 - p)`` and go right (``t`` is clamped below 1 against rounding).  The
   density is ``prod(2 * p_choice)`` along the path, in float64 (=
   ``2^depth * v_leaf / v_root``, the paper's eq. 11, up to the clamp).  At
   the leaf ``u2 = lo + t * width`` is computed in float64 and rounded to
   float32; if that reaches the leaf's (dyadic, float32-exact) upper bound it
   is replaced by the float32 just below it.  So ``u2`` lies in the leaf's
   box, hence strictly inside ``[0, 1)``, and ``pdf(u2)`` finds the same leaf
   and returns a bit-identical density.

6. **pdf** descends the sampling tree by the point's coordinates (right iff
   ``u[a] >= mid``), multiplying the same ``2 * p_choice`` factors.  Points
   outside ``[0, 1)^D`` (or NaN) have density 0.

7. **Numerics**: NaN, +-Inf and negative values passed to ``collect`` are
   rejected and counted per tree (``stats()["rejected"]``), never stored;
   so are points outside ``[0, 1)^D``.  Zero values are valid records (they
   count towards splitting but add no mass).  ``sample`` raises ValueError
   for points outside ``[0, 1)^D``.

8. **Vectorised**: one call handles records for many trees, tree ids in any
   order.  The hot loops are numba kernels (:mod:`kdtree_kernels`,
   ``@njit(cache=True)``, single-threaded, branch-free descents; ``sample``
   and ``pdf`` walk 8 samples in lock step).  Records are processed in the
   order given, so a tree's result depends only on its own records and their
   order: one call with many trees gives exactly what one call per tree
   gives.  Inputs are validated here, at the Python boundary, with
   ValueError messages.  Points may be float32 or float64 (other dtypes are
   converted to float64); ``tree_ids`` may be one int for all points.

9. **Memory**: the collection pool starts small and doubles when a
   ``collect`` needs room (the kernel stops at the record that might not fit,
   Python grows the arrays and resumes).  It is bounded by
   ``num_trees * max_nodes_per_tree`` nodes of 16 bytes (64 trees of 2^16
   nodes: 64 MiB); the pool is indexed by int32, so that product must stay
   below 2^31.  The sampling trees take 8 bytes per node, exactly as many
   nodes as the collection trees had at ``update()``.

Caveat (a consequence of decisions 3 and 4): a leaf kept from an earlier
iteration that receives no record in this iteration gets zero mass, hence
only the ``eps`` share of its parent's probability.  On strongly peaked
targets, after a few guided iterations some low-value leaves are therefore
sampled very rarely; the estimator ``f(u2) / pdf`` stays unbiased (the
density is > 0 everywhere) but becomes heavy-tailed.  Renderers should mix
the tree with uniform sampling, as the paper does (MIS with guide
probability 0.5): ``pdf_mix = g * pdf + (1 - g)``.

Limits: ``max_depth`` is at most ``min(53, 24 * dims)``.  With at most 24
splits per axis every box bound and the float32 just below it are distinct
float32 values (needed by decision 5); with at most 53 levels the smallest
possible density, ``(2 * eps)^depth``, is still a normal float64 > 0.
"""

from __future__ import annotations

import numpy as np

from . import kdtree_kernels as kern

#: Upper limit on ``max_depth`` independent of ``dims`` (see module docstring).
MAX_DEPTH_LIMIT = 53
#: Most splits along one axis so that leaf boxes stay resolvable in float32.
MAX_SPLITS_PER_AXIS = 24
#: Bytes per node: sampling tree (int32 + float32) and collection tree
#: (float64 value + int32 count + int32 child).
SAMPLING_NODE_BYTES = 8
COLLECTION_NODE_BYTES = 16
_INT32_MAX = 2**31 - 1


class KDForest:
    """``num_trees`` primary-sample-space k-d trees over ``[0, 1)^dims``.

    Parameters
    ----------
    num_trees:
        Number of independent trees (tree ids ``0 .. num_trees - 1``).
    dims:
        Dimension ``D`` of the primary sample space covered by each tree.
    max_depth:
        Maximum depth of a leaf (the root has depth 0).
    split_threshold:
        A leaf splits once this many records have reached it.
    count_zero_records:
        True (the paper): every record counts toward a split. False: only
        records with a positive value count, so leaves split where light was
        found (records of value 0 add no mass either way).
    max_nodes_per_tree:
        Node budget of one tree (collection and sampling tree alike).
    """

    def __init__(self, num_trees: int, dims: int, max_depth: int = 20,
                 split_threshold: int = 64, max_nodes_per_tree: int = 2**16,
                 count_zero_records: bool = True):
        num_trees = _positive_int("num_trees", num_trees)
        dims = _positive_int("dims", dims)
        split_threshold = _positive_int("split_threshold", split_threshold)
        max_nodes_per_tree = _positive_int("max_nodes_per_tree", max_nodes_per_tree)
        max_depth = _int("max_depth", max_depth)
        depth_limit = min(MAX_DEPTH_LIMIT, MAX_SPLITS_PER_AXIS * dims)
        if not 0 <= max_depth <= depth_limit:
            raise ValueError(
                f"max_depth must be in [0, {depth_limit}] for dims={dims} "
                f"(at most {MAX_SPLITS_PER_AXIS} splits per axis and "
                f"{MAX_DEPTH_LIMIT} levels), got {max_depth}")
        if split_threshold > _INT32_MAX:
            raise ValueError(f"split_threshold must be < 2**31, got {split_threshold}")
        if num_trees * max_nodes_per_tree + 2 > _INT32_MAX:
            raise ValueError(
                f"num_trees * max_nodes_per_tree = {num_trees * max_nodes_per_tree} "
                "must stay below 2**31 (int32 node indices); use several forests "
                "or a smaller node budget")

        self.num_trees = num_trees
        self.dims = dims
        self.max_depth = max_depth
        self.split_threshold = split_threshold
        self.max_nodes_per_tree = max_nodes_per_tree
        self.count_zero_records = bool(count_zero_records)
        #: Number of completed iterations (calls to :meth:`update`).
        self.iteration = 0

        # --- collection trees: one pool, tree t's root is node t ---------
        self._max_capacity = num_trees * max_nodes_per_tree + 2
        capacity = min(self._max_capacity, max(4 * num_trees, 1024))
        self._child = np.full(capacity, kern.LEAF, dtype=np.int32)
        self._value = np.zeros(capacity, dtype=np.float64)
        self._count = np.zeros(capacity, dtype=np.int32)
        self._used = np.array([num_trees], dtype=np.int64)  # pool nodes in use
        self._roots = np.arange(num_trees, dtype=np.int64)
        self._nodes = np.ones(num_trees, dtype=np.int64)     # nodes per tree
        self._depth = np.zeros(num_trees, dtype=np.int64)    # deepest leaf
        # Per-iteration counters (reset by update) and running totals.
        self._records = np.zeros(num_trees, dtype=np.int64)
        self._rejected = np.zeros(num_trees, dtype=np.int64)
        self._refused = np.zeros(num_trees, dtype=np.int64)
        self._records_total = np.zeros(num_trees, dtype=np.int64)
        self._rejected_total = np.zeros(num_trees, dtype=np.int64)

        # --- sampling trees: single massless root each -> uniform ---------
        # Tree t occupies pool nodes [_s_offsets[t], _s_offsets[t + 1]).
        self._s_offsets = np.arange(num_trees + 1, dtype=np.int64)
        self._s_roots = self._s_offsets[:-1]
        self._s_right = np.full(num_trees, kern.LEAF, dtype=np.int32)
        self._s_pleft = np.zeros(num_trees, dtype=np.float32)
        self._s_depth = np.zeros(num_trees, dtype=np.int64)
        self._s_mass = np.zeros(num_trees, dtype=np.float64)
        self._s_records = np.zeros(num_trees, dtype=np.int64)

    # ------------------------------------------------------------------
    # Sampling tree queries
    # ------------------------------------------------------------------
    def sample(self, tree_ids, u, from_tree=None):
        """Warp uniform samples ``u`` through the sampling trees.

        ``u``: (N, D) floats in ``[0, 1)``; ``tree_ids``: (N,) ints (or one
        int for all samples).  Returns ``(u2, pdf)``: (N, D) float32 points
        in ``[0, 1)`` and their (N,) float64 density, equal to
        ``pdf(tree_ids, u2)`` bit for bit.

        ``from_tree`` ((N,) bools, default all True) picks the samples to
        warp; the others come back as ``float32(u)`` with their tree density:
        one call draws a one-sample mixture of tree and uniform.
        """
        u = self._points(u, "u")
        ids = self._tree_ids(tree_ids, u.shape[0])
        if from_tree is None:
            from_tree = np.ones(u.shape[0], dtype=np.bool_)
        else:
            from_tree = np.ascontiguousarray(from_tree, dtype=np.bool_)
            if from_tree.shape != (u.shape[0],):
                raise ValueError(f"from_tree must have shape ({u.shape[0]},), got {from_tree.shape}")
        out_u = np.empty(u.shape, dtype=np.float32)
        out_pdf = np.empty(u.shape[0], dtype=np.float64)
        if u.shape[0]:
            # Above one chunk, the multi-threaded driver (same bits, see kdtree_kernels).
            sample = kern.sample_trees_parallel if u.shape[0] > kern.PARALLEL_CHUNK else kern.sample_trees
            bad = sample(ids, u, from_tree, self._s_roots, self._s_right, self._s_pleft, out_u, out_pdf)
            if bad:
                raise ValueError(
                    f"u must lie in [0, 1): {bad} coordinates are outside "
                    "(or NaN)")
        return out_u, out_pdf

    def pdf(self, tree_ids, u):
        """Density of the sampling trees at ``u`` ((N, D) points); (N,) float64.

        Points outside ``[0, 1)^D`` (or with NaN coordinates) have density 0.
        """
        u = self._points(u, "u")
        ids = self._tree_ids(tree_ids, u.shape[0])
        out = np.empty(u.shape[0], dtype=np.float64)
        if u.shape[0]:
            pdf = kern.pdf_trees_parallel if u.shape[0] > kern.PARALLEL_CHUNK else kern.pdf_trees
            pdf(ids, u, self._s_roots, self._s_right, self._s_pleft, out)
        return out

    # ------------------------------------------------------------------
    # Collection and iteration
    # ------------------------------------------------------------------
    def collect(self, tree_ids, u, values) -> None:
        """Record paths drawn at points ``u`` ((N, D)) with estimator
        ``values`` ((N,)) into the collection trees ``tree_ids`` ((N,) or one
        int).  Invalid records (value NaN/Inf/negative, point outside
        ``[0, 1)^D``) are counted in ``stats()["rejected"]`` and dropped."""
        u = self._points(u, "u")
        n = u.shape[0]
        ids = self._tree_ids(tree_ids, n)
        values = np.ascontiguousarray(values, dtype=np.float64)
        if values.shape != (n,):
            raise ValueError(
                f"values must have shape ({n},) to match u, got {values.shape}")
        start = 0
        while start < n:
            start = kern.collect_records(
                ids, u, values, start, self._roots, self._child, self._value,
                self._count, self._nodes, self._depth, self._records,
                self._rejected, self._refused, self._used, self.max_depth,
                self.split_threshold, self.max_nodes_per_tree, self.count_zero_records)
            if start < n:
                self._grow_pool()

    def update(self) -> None:
        """End an iteration: the collection trees become the sampling trees;
        the new collection trees keep their structure with zero values."""
        offsets = np.zeros(self.num_trees + 1, dtype=np.int64)
        np.cumsum(self._nodes, out=offsets[1:])
        total = int(offsets[-1])
        right = np.empty(total, dtype=np.int32)
        pleft = np.empty(total, dtype=np.float32)
        depth = np.empty(self.num_trees, dtype=np.int64)
        kern.build_sampling_trees(self._roots, self._child, self._value,
                                  offsets[:-1], right, pleft, depth,
                                  self.max_depth, kern.P_EPS)
        self._s_offsets, self._s_right, self._s_pleft = offsets, right, pleft
        self._s_roots = offsets[:-1]
        self._s_depth = depth
        self._s_mass = self._value[self._roots].copy()
        self._s_records = self._records.copy()

        # Refine rather than rebuild: keep the structure, zero the statistics.
        used = int(self._used[0])
        self._value[:used] = 0.0
        self._count[:used] = 0
        self._records_total += self._records
        self._rejected_total += self._rejected
        self._records[:] = 0
        self._rejected[:] = 0
        self._refused[:] = 0
        self.iteration += 1

    # ------------------------------------------------------------------
    # Diagnostics
    # ------------------------------------------------------------------
    def stats(self, tree_id: int) -> dict:
        """Statistics of one tree id.

        Sampling tree (used by ``sample``/``pdf``): ``nodes``, ``leaves``,
        ``max_depth``, ``bytes`` (8 per node), ``mass`` (root value it was
        built from), ``sampling_records`` (records it was built from).

        Collection tree (this iteration): ``collection_nodes``,
        ``collection_leaves``, ``collection_max_depth``, ``collection_bytes``
        (16 per node), ``collection_mass``, ``records`` (accepted),
        ``rejected``, ``splits_refused``; ``records_total`` and
        ``rejected_total`` include all iterations.  Plus ``iteration``.
        """
        t = self._tree_id(tree_id)
        s_nodes = int(self._s_offsets[t + 1] - self._s_offsets[t])
        c_nodes = int(self._nodes[t])
        return {
            "nodes": s_nodes,
            "leaves": (s_nodes + 1) // 2,
            "max_depth": int(self._s_depth[t]),
            "bytes": SAMPLING_NODE_BYTES * s_nodes,
            "mass": float(self._s_mass[t]),
            "sampling_records": int(self._s_records[t]),
            "collection_nodes": c_nodes,
            "collection_leaves": (c_nodes + 1) // 2,
            "collection_max_depth": int(self._depth[t]),
            "collection_bytes": COLLECTION_NODE_BYTES * c_nodes,
            "collection_mass": float(self._value[self._roots[t]]),
            "records": int(self._records[t]),
            "rejected": int(self._rejected[t]),
            "splits_refused": int(self._refused[t]),
            "records_total": int(self._records_total[t] + self._records[t]),
            "rejected_total": int(self._rejected_total[t] + self._rejected[t]),
            "iteration": self.iteration,
        }

    def leaf_boxes(self, tree_id: int):
        """Leaves of one sampling tree: ``(lo, hi, pdf)``, arrays of shape
        (L, D), (L, D), (L,) float64; ``pdf`` is the constant density on
        ``[lo, hi)`` (identical to what :meth:`pdf` returns there)."""
        t = self._tree_id(tree_id)
        root = int(self._s_offsets[t])
        leaves = (int(self._s_offsets[t + 1]) - root + 1) // 2
        lo = np.empty((leaves, self.dims))
        width = np.empty((leaves, self.dims))
        dens = np.empty(leaves)
        found = kern.sampling_leaf_boxes(root, self.dims, self._s_right,
                                         self._s_pleft, lo, width, dens,
                                         self.max_depth)
        assert found == leaves
        return lo, lo + width, dens

    @property
    def nbytes(self) -> int:
        """Bytes held by the node arrays (collection pool capacity + sampling
        trees), i.e. the forest's memory footprint apart from small per-tree
        counters."""
        return int(self._child.nbytes + self._value.nbytes + self._count.nbytes
                   + self._s_right.nbytes + self._s_pleft.nbytes)

    # ------------------------------------------------------------------
    # Helpers
    # ------------------------------------------------------------------
    def _grow_pool(self) -> None:
        """Double the collection pool (bounded by the total node budget)."""
        old = self._child.shape[0]
        new = min(2 * old, self._max_capacity)
        assert new > old, "pool cannot grow past the node budget"
        used = int(self._used[0])
        for name, fill in (("_child", kern.LEAF), ("_value", 0), ("_count", 0)):
            arr = getattr(self, name)
            grown = np.full(new, fill, dtype=arr.dtype)
            grown[:used] = arr[:used]
            setattr(self, name, grown)

    def _points(self, u, name: str) -> np.ndarray:
        u = np.asarray(u)
        if u.dtype != np.float32:
            u = u.astype(np.float64, copy=False)
        u = np.ascontiguousarray(u)
        if u.ndim != 2 or u.shape[1] != self.dims:
            raise ValueError(
                f"{name} must have shape (N, {self.dims}) (dims={self.dims}), "
                f"got {u.shape}")
        return u

    def _tree_ids(self, tree_ids, n: int) -> np.ndarray:
        ids = np.asarray(tree_ids)
        if ids.dtype.kind not in "iu":
            raise ValueError(f"tree_ids must be integers, got dtype {ids.dtype}")
        if ids.ndim == 0:
            ids = np.full(n, int(ids), dtype=np.int64)
        else:
            ids = np.ascontiguousarray(ids, dtype=np.int64)
        if ids.shape != (n,):
            raise ValueError(
                f"tree_ids must have shape ({n},) to match u, got {ids.shape}")
        if n and (ids.min() < 0 or ids.max() >= self.num_trees):
            raise ValueError(
                f"tree ids must be in [0, {self.num_trees}), got values in "
                f"[{ids.min()}, {ids.max()}]")
        return ids

    def _tree_id(self, tree_id) -> int:
        t = _int("tree_id", tree_id)
        if not 0 <= t < self.num_trees:
            raise ValueError(f"tree_id must be in [0, {self.num_trees}), got {t}")
        return t

    def __repr__(self) -> str:
        return (f"KDForest(num_trees={self.num_trees}, dims={self.dims}, "
                f"max_depth={self.max_depth}, split_threshold="
                f"{self.split_threshold}, max_nodes_per_tree="
                f"{self.max_nodes_per_tree}, iteration={self.iteration})")


def _int(name: str, x) -> int:
    if isinstance(x, bool) or not isinstance(x, (int, np.integer)):
        raise ValueError(f"{name} must be an integer, got {x!r}")
    return int(x)


def _positive_int(name: str, x) -> int:
    x = _int(name, x)
    if x < 1:
        raise ValueError(f"{name} must be >= 1, got {x}")
    return x
