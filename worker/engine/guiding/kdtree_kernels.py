"""Numba kernels behind :class:`worker.engine.guiding.KDForest`.

This module holds only the hot loops; validation, memory management and
bookkeeping live in :mod:`worker.engine.guiding.forest`.  Every kernel works on the
flat arrays of *all* trees at once, so one call handles records of many trees
in any order.  Kernels are compiled lazily on first use and cached on disk
(``cache=True``), so only the first run in a checkout pays the compile time
(a few seconds).

Geometry shared by every kernel
-------------------------------
Each tree is a k-d tree over the unit cube ``[0, 1)^D``.  A node at depth
``d`` splits axis ``d % D`` at the centre of its range; the left child covers
``[lo, mid)`` and the right child ``[mid, hi)`` along that axis, so a point
goes right iff ``u[axis] >= mid``.  Box bounds are dyadic rationals, exact in
float64 and (for the at most 24 splits per axis the forest allows) in float32.

Because splits are at centres, "``u[a] >= mid`` at the ``j``-th split of
axis ``a``" is simply bit ``j`` (from the top) of the binary fraction of
``u[a]``.  The kernels that descend by a point (``collect_records``,
``pdf_trees``) therefore convert each coordinate once to the 24-bit integer
``floor(u * 2**24)`` (exact for float32 and float64 input) and read one bit
per level; that is exactly the comparison above, only cheaper.

Two tree layouts
----------------
*Collection tree* (growing; one pool shared by all trees; tree ``t``'s root is
node ``roots[t]``; children are appended to the pool as an adjacent pair):

    ``child[n]``  int32   pool index of the left child (right = left + 1),
                          ``LEAF`` (-1) for a leaf
    ``value[n]``  float64 sum of the record values that passed the node
    ``count[n]``  int32   records that reached the leaf (saturates at the
                          split threshold; only meaningful for leaves)

*Sampling tree* (read-only, the paper's pointer-less pre-order layout,
section 3.3.1; tree ``t`` is the contiguous block starting at ``roots[t]``):

    ``right[n]``  int32   pool index of the right child (the left child is
                          ``n + 1``), or ``LEAF`` (-1) for a leaf
    ``pleft[n]``  float32 conditional probability v_left / v_node of the left
                          child, clamped to ``[P_EPS, 1 - P_EPS]``

That is 8 bytes per sampling node.

Performance notes
-----------------
A descent is a chain of dependent loads with a data-dependent, unpredictable
direction at every level.  The kernels avoid branches on that direction
(arithmetic selects instead), and ``sample_trees``/``pdf_trees`` walk
``LANES`` samples in lock step, so the CPU overlaps their independent chains.
``collect_records`` must see the records in order (a split changes where the
next record goes), so it walks one record at a time.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

#: Marker stored in ``right`` (sampling tree) and ``child`` (collection tree)
#: for a leaf.
LEAF = -1

#: Clamp for the stored left-child probability: every node keeps at least this
#: much probability on each child, so the density is > 0 everywhere (at least
#: ``(2 * P_EPS) ** depth``).
P_EPS = 1e-6

#: Largest float64 strictly below 1; local sample coordinates are clamped to it
#: so that rounding never pushes them onto the upper bound of a node.
ONE_MINUS = float(np.nextafter(1.0, 0.0))

#: Fixed-point scale for the per-level direction bits (see module docstring);
#: the forest allows at most this many splits per axis.
FIXED_BITS = 24
_FIXED_SCALE = float(2**FIXED_BITS)

#: Samples walked in lock step by ``sample_trees`` and ``pdf_trees``.
LANES = 8


# --------------------------------------------------------------------------
# Collection tree: record insertion with splitting
# --------------------------------------------------------------------------
@njit(cache=True)
def collect_records(tree_ids, u, values, start, roots, child, value, count,
                    tree_nodes, tree_depth, records, rejected, refused,
                    used_box, max_depth, split_threshold, max_nodes, count_zero):
    """Insert records ``start, start + 1, ...`` into the collection trees.

    With ``count_zero`` False, records of value 0 are accepted and counted in
    ``records`` but touch no node: they add no mass, and a leaf then splits
    after ``split_threshold`` records that found light, so the structure
    refines where the energy is rather than where the samples fell.

    For every accepted record the value is added to every node on its
    root-to-leaf path and the leaf's count is incremented.  A leaf whose count
    reaches ``split_threshold`` is split if ``depth < max_depth`` and the
    tree has room for two more nodes (else, if only the node budget stops it,
    ``refused[tree]`` is incremented once, when the threshold is reached).
    Each child inherits half of the leaf's value and half (rounded down) of
    its count, so ``parent == left + right`` holds exactly.  The children are
    appended to the pool at ``used_box[0]``.

    Rejected records (value NaN, +-Inf or negative, or a point outside
    ``[0, 1)^D``) only increment ``rejected[tree]``.  Per-tree counters:
    ``records`` (accepted), ``tree_nodes``, ``tree_depth`` (deepest leaf).

    Returns the index of the first record NOT processed: ``len(values)`` when
    done, smaller when the pool might not have room for a split (the caller
    grows the arrays and calls again from that index).
    """
    n, dims = u.shape
    capacity = child.shape[0]
    used = used_box[0]
    bits = np.empty(dims, np.int64)
    for i in range(start, n):
        # Each record causes at most one split (two new nodes).
        if used + 2 > capacity:
            used_box[0] = used
            return i
        tree = tree_ids[i]
        v = values[i]
        ok = v >= 0.0 and v < np.inf  # false for NaN, -Inf, +Inf, negatives
        for a in range(dims):
            x = u[i, a]
            if not (x >= 0.0 and x < 1.0):  # also false for NaN
                ok = False
                x = 0.0
            bits[a] = np.int64(x * _FIXED_SCALE)
        if not ok:
            rejected[tree] += 1
            continue
        records[tree] += 1
        if v == 0.0 and not count_zero:
            continue

        # Descend, adding the value to every node on the path.
        node = roots[tree]
        depth = 0
        a = 0
        shift = FIXED_BITS - 1
        while True:
            value[node] += v
            left = child[node]
            if left < 0:
                break
            node = left + ((bits[a] >> shift) & 1)  # right iff u[a] >= mid
            depth += 1
            a += 1
            if a == dims:
                a = 0
                shift -= 1

        # Leaf: count the record (saturating at the threshold), maybe split.
        k = count[node]
        just_reached = False
        if k < split_threshold:
            k += 1
            count[node] = k
            if k < split_threshold:
                continue
            just_reached = True
        if depth >= max_depth:
            continue
        if tree_nodes[tree] + 2 > max_nodes:
            if just_reached:
                refused[tree] += 1
            continue
        left = used
        used += 2
        child[node] = left
        half_value = 0.5 * value[node]
        half_count = k // 2
        for c in range(left, left + 2):
            child[c] = LEAF
            value[c] = half_value
            count[c] = half_count
        tree_nodes[tree] += 2
        if depth + 1 > tree_depth[tree]:
            tree_depth[tree] = depth + 1
    used_box[0] = used
    return n


# --------------------------------------------------------------------------
# Sampling tree: construction from a collection tree
# --------------------------------------------------------------------------
@njit(cache=True)
def build_sampling_trees(c_roots, child, value, s_roots, right, pleft,
                         s_depth, max_depth, eps):
    """Write every collection tree ``t`` in pre-order into ``right`` and
    ``pleft``, starting at pool index ``s_roots[t]``.

    ``pleft`` is ``v_left / v_node`` computed in float64, clamped to
    ``[eps, 1 - eps]`` and stored as float32; a node with zero or non-finite
    mass gets 0.5 (sampled uniformly).  ``s_depth[t]`` receives the depth of
    the deepest leaf.
    """
    # Pending right children: collection node, output index of the parent
    # whose ``right`` must be patched, depth.  At most one per level.
    stack_node = np.empty(max_depth + 2, np.int64)
    stack_parent = np.empty(max_depth + 2, np.int64)
    stack_depth = np.empty(max_depth + 2, np.int64)
    for t in range(c_roots.shape[0]):
        out = s_roots[t]
        deepest = 0
        stack_node[0] = c_roots[t]
        stack_parent[0] = -1
        stack_depth[0] = 0
        sp = 1
        while sp > 0:
            sp -= 1
            node = stack_node[sp]
            parent = stack_parent[sp]
            depth = stack_depth[sp]
            # Walk down the left spine, emitting nodes in pre-order.
            while True:
                if parent >= 0:
                    right[parent] = out
                    parent = -1
                left = child[node]
                if left < 0:
                    right[out] = LEAF
                    pleft[out] = 0.0
                    out += 1
                    if depth > deepest:
                        deepest = depth
                    break
                vn = value[node]
                if vn > 0.0 and vn < np.inf:
                    p = value[left] / vn
                    if p < eps:
                        p = eps
                    elif p > 1.0 - eps:
                        p = 1.0 - eps
                else:
                    p = 0.5
                pleft[out] = np.float32(p)
                right[out] = 0  # patched when the right child is emitted
                stack_node[sp] = left + 1
                stack_parent[sp] = out
                stack_depth[sp] = depth + 1
                sp += 1
                out += 1
                node = left
                depth += 1
        s_depth[t] = deepest


# --------------------------------------------------------------------------
# Sampling tree: sampling and density evaluation
# --------------------------------------------------------------------------
@njit(cache=True)
def sample_trees(tree_ids, u, from_tree, roots, right, pleft, out_u, out_pdf):
    """Hierarchical sample warping of ``u`` through the sampling trees.

    Samples with ``from_tree[i]`` False are not warped: they descend as if
    every split had p = 1/2 (an exact binary descent by their coordinates, so
    ``out_u`` = ``u``), while their density still multiplies the tree's real
    ``2 * p_choice`` factors, in the same order as ``pdf_trees``. One pass thus
    serves a one-sample mixture of tree and uniform without gathering the two
    groups apart.

    Each sample carries its local coordinates ``t`` in the current node.  At
    an inner node with split axis ``a`` and left probability ``p``: if
    ``t[a] < p`` it goes left with ``t[a] /= p``, else right with ``t[a] =
    (t[a] - p) / (1 - p)``; ``t`` is clamped below 1.  This keeps the
    stratification of the input.  The density is the product of ``2 *
    p_choice`` along the path (float64).  At the leaf, ``lo + t * width`` is
    rounded to float32 and, if that reaches the leaf's upper bound, replaced
    by the float32 just below it, so ``pdf_trees`` finds the same leaf.

    Returns the number of coordinates outside ``[0, 1)`` (their outputs are
    meaningless; the caller raises).
    """
    n, dims = u.shape
    t = np.empty((LANES, dims))
    lo = np.empty((LANES, dims))
    node = np.empty(LANES, np.int64)     # current node, -1 once emitted
    density = np.empty(LANES)
    bad = 0
    for first in range(0, n, LANES):
        lanes = min(LANES, n - first)
        for k in range(lanes):
            i = first + k
            node[k] = roots[tree_ids[i]]
            density[k] = 1.0
            for a in range(dims):
                x = u[i, a]
                if not (x >= 0.0 and x < 1.0):
                    bad += 1
                    x = 0.0
                t[k, a] = x
                lo[k, a] = 0.0
        # Lock step: all lanes are at the same depth, hence share the split
        # axis ``a`` and the child width ``half`` along it.
        a = 0
        half = 0.5
        active = lanes
        while active > 0:
            active = 0
            for k in range(lanes):
                nd = node[k]
                if nd < 0:
                    continue
                r = right[nd]
                if r < 0:
                    # Leaf: emit.  Axes < a were split once more than the
                    # others at this depth, so their width is ``half``.
                    i = first + k
                    for b in range(dims):
                        width = half if b < a else 2.0 * half
                        hi = lo[k, b] + width
                        y = np.float32(lo[k, b] + t[k, b] * width)
                        if y >= hi:
                            y = np.nextafter(np.float32(hi), np.float32(0.0))
                        out_u[i, b] = y
                    out_pdf[i] = density[k]
                    node[k] = -1
                    continue
                active += 1
                p = np.float64(pleft[nd])
                # The probability that steers this sample: the tree's, or 1/2 (not warped).
                p_steer = p if from_tree[first + k] else 0.5
                x = t[k, a]
                go_right = np.int64(x >= p_steer)
                g = np.float64(go_right)
                # p or 1 - p; exact, because p is a float32 in (0, 1).
                p_choice = p + g * (1.0 - 2.0 * p)
                steer_choice = p_steer + g * (1.0 - 2.0 * p_steer)
                x = (x - g * p_steer) / steer_choice
                t[k, a] = min(x, ONE_MINUS)
                density[k] *= 2.0 * p_choice
                lo[k, a] += g * half
                node[k] = nd + 1 + go_right * (r - nd - 1)  # left = nd + 1
            a += 1
            if a == dims:
                a = 0
                half *= 0.5
    return bad


@njit(cache=True)
def pdf_trees(tree_ids, u, roots, right, pleft, out_pdf):
    """Density of the sampling trees at points ``u`` (0 outside [0,1)^D).

    Descends by coordinates (right iff ``u[axis] >= mid``) and multiplies the
    same ``2 * p_choice`` factors, in the same order, as ``sample_trees``, so
    a sampled point gets a bit-identical density.
    """
    n, dims = u.shape
    bits = np.empty((LANES, dims), np.int64)
    node = np.empty(LANES, np.int64)     # current node, -1 once at a leaf
    density = np.empty(LANES)
    for first in range(0, n, LANES):
        lanes = min(LANES, n - first)
        for k in range(lanes):
            i = first + k
            node[k] = roots[tree_ids[i]]
            density[k] = 1.0
            for a in range(dims):
                x = u[i, a]
                if not (x >= 0.0 and x < 1.0):
                    node[k] = -1
                    density[k] = 0.0
                    x = 0.0
                bits[k, a] = np.int64(x * _FIXED_SCALE)
        a = 0
        shift = FIXED_BITS - 1
        active = lanes
        while active > 0:
            active = 0
            for k in range(lanes):
                nd = node[k]
                if nd < 0:
                    continue
                r = right[nd]
                if r < 0:
                    node[k] = -1
                    continue
                active += 1
                p = np.float64(pleft[nd])
                go_right = (bits[k, a] >> shift) & 1
                g = np.float64(go_right)
                density[k] *= 2.0 * (p + g * (1.0 - 2.0 * p))
                node[k] = nd + 1 + go_right * (r - nd - 1)
            a += 1
            if a == dims:
                a = 0
                shift -= 1
        for k in range(lanes):
            out_pdf[first + k] = density[k]


# --------------------------------------------------------------------------
# Multi-threaded drivers: samples are independent, so chunks of them run on
# numba's thread pool with bit-identical results (the tree arrays are only read).
# --------------------------------------------------------------------------
PARALLEL_CHUNK = 1 << 15   # samples per task: large enough to amortise the scheduling


@njit(parallel=True, cache=True)
def sample_trees_parallel(tree_ids, u, from_tree, roots, right, pleft, out_u, out_pdf):
    """``sample_trees`` over chunks of the samples on all of numba's threads."""
    n = u.shape[0]
    chunks = (n + PARALLEL_CHUNK - 1) // PARALLEL_CHUNK
    bad = 0
    for c in prange(chunks):
        s = c * PARALLEL_CHUNK
        e = min(n, s + PARALLEL_CHUNK)
        bad += sample_trees(tree_ids[s:e], u[s:e], from_tree[s:e], roots, right, pleft,
                            out_u[s:e], out_pdf[s:e])
    return bad


@njit(parallel=True, cache=True)
def pdf_trees_parallel(tree_ids, u, roots, right, pleft, out_pdf):
    """``pdf_trees`` over chunks of the points on all of numba's threads."""
    n = u.shape[0]
    chunks = (n + PARALLEL_CHUNK - 1) // PARALLEL_CHUNK
    for c in prange(chunks):
        s = c * PARALLEL_CHUNK
        e = min(n, s + PARALLEL_CHUNK)
        pdf_trees(tree_ids[s:e], u[s:e], roots, right, pleft, out_pdf[s:e])


@njit(cache=True)
def sampling_leaf_boxes(root, dims, right, pleft, out_lo, out_width, out_pdf,
                        max_depth):
    """Enumerate the leaves of the sampling tree at ``root`` (diagnostics and
    tests): each leaf's box ``[lo, lo + width)`` and its density, computed
    with the same multiplications as ``pdf_trees``.  Returns the number of
    leaves."""
    stack_node = np.empty(max_depth + 2, np.int64)
    stack_depth = np.empty(max_depth + 2, np.int64)
    stack_pdf = np.empty(max_depth + 2)
    stack_lo = np.empty((max_depth + 2, dims))
    stack_width = np.empty((max_depth + 2, dims))
    lo = np.zeros(dims)
    width = np.ones(dims)
    node = root
    depth = 0
    density = 1.0
    sp = 0
    leaves = 0
    while True:
        r = right[node]
        if r < 0:
            for a in range(dims):
                out_lo[leaves, a] = lo[a]
                out_width[leaves, a] = width[a]
            out_pdf[leaves] = density
            leaves += 1
            if sp == 0:
                break
            sp -= 1
            node = stack_node[sp]
            depth = stack_depth[sp]
            density = stack_pdf[sp]
            for a in range(dims):
                lo[a] = stack_lo[sp, a]
                width[a] = stack_width[sp, a]
            continue
        a = depth % dims
        p = np.float64(pleft[node])
        half = 0.5 * width[a]
        width[a] = half
        # Remember the right child, then continue with the left one.
        stack_node[sp] = r
        stack_depth[sp] = depth + 1
        # 2 * (1 - p) and 2 * p: exactly the factors of pdf_trees, whose
        # ``p + g * (1 - 2p)`` is exact for float32 p.
        stack_pdf[sp] = density * (2.0 * (1.0 - p))
        for b in range(dims):
            stack_lo[sp, b] = lo[b]
            stack_width[sp, b] = width[b]
        stack_lo[sp, a] = lo[a] + half
        sp += 1
        density = density * (2.0 * p)
        node += 1
        depth += 1
    return leaves
