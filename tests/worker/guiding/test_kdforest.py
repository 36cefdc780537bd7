"""Functional tests of worker.engine.guiding.KDForest: API, validation, numerics,
memory bounds, bit-exact sample/pdf agreement, batching.

Statistical tests (chi-square, normalisation, unbiasedness) are in
test_kdforest_statistics.py.  All tests use fixed seeds.
"""

import numpy as np
import pytest

from worker.engine.guiding import KDForest
from worker.engine.guiding import kdtree_kernels as kern

F32_BELOW_ONE = np.nextafter(np.float32(1.0), np.float32(0.0))
F64_BELOW_ONE = np.nextafter(1.0, 0.0)


def peak(u, centre=0.3, width=0.05, floor=1e-3):
    """A peaked positive target over [0,1)^D."""
    d2 = ((np.asarray(u, np.float64) - centre) ** 2).sum(axis=1)
    return floor + np.exp(-d2 / (2 * width**2))


def train(forest, f, n, iterations, rng, tree_ids=0, guided=True):
    """Run ``iterations`` of collect/update with ``n`` records each.  Guided:
    draw the points from the current sampling tree and record f / pdf (the
    estimator); otherwise draw them uniformly and record f."""
    for _ in range(iterations):
        u = rng.random((n, forest.dims))
        if guided:
            u2, pdf = forest.sample(tree_ids, u)
            values = f(u2) / pdf
        else:
            u2, values = u, f(u)
        forest.collect(tree_ids, u2, values)
        forest.update()


def leaf_of(lo, hi, points):
    """Index of the leaf box containing each point (brute force)."""
    p = np.asarray(points, np.float64)[:, None, :]
    inside = np.all((p >= lo[None]) & (p < hi[None]), axis=2)
    assert np.all(inside.sum(axis=1) == 1), "leaf boxes must partition [0,1)^D"
    return inside.argmax(axis=1)


# --------------------------------------------------------------------------
# Empty and zero-mass trees
# --------------------------------------------------------------------------
def test_fresh_forest_samples_uniformly_with_density_one():
    rng = np.random.default_rng(1)
    forest = KDForest(num_trees=3, dims=4)
    u = rng.random((1000, 4)).astype(np.float32).astype(np.float64)
    ids = rng.integers(0, 3, 1000)
    u2, pdf = forest.sample(ids, u)
    assert u2.dtype == np.float32 and pdf.dtype == np.float64
    assert np.array_equal(u2, u.astype(np.float32))
    assert np.all(pdf == 1.0)
    assert np.all(forest.pdf(ids, u2) == 1.0)
    s = forest.stats(0)
    assert (s["nodes"], s["leaves"], s["max_depth"], s["bytes"]) == (1, 1, 0, 8)


def test_fresh_forest_rounds_to_float32_but_never_reaches_one():
    forest = KDForest(num_trees=1, dims=2)
    u = np.array([[F64_BELOW_ONE, 0.25], [1 - 1e-12, 1e-300], [0.1, 0.0]])
    u2, pdf = forest.sample(0, u)
    expected = np.minimum(u.astype(np.float32), F32_BELOW_ONE)
    assert np.array_equal(u2, expected)
    assert np.all(u2 < 1.0) and np.all(pdf == 1.0)


def test_all_zero_records_give_a_uniform_tree():
    rng = np.random.default_rng(2)
    forest = KDForest(num_trees=1, dims=3, split_threshold=8)
    forest.collect(0, rng.random((5000, 3)), np.zeros(5000))
    s = forest.stats(0)
    assert s["records"] == 5000 and s["collection_mass"] == 0.0
    assert s["collection_nodes"] > 1  # zero values count towards splitting
    forest.update()
    assert forest.stats(0)["nodes"] > 1
    u = rng.random((2000, 3)).astype(np.float32).astype(np.float64)
    u2, pdf = forest.sample(0, u)
    assert np.array_equal(u2, u.astype(np.float32))  # identity warp
    assert np.all(pdf == 1.0) and np.all(forest.pdf(0, u2) == 1.0)
    lo, hi, dens = forest.leaf_boxes(0)
    assert np.all(dens == 1.0)


def test_tree_without_records_in_an_iteration_becomes_uniform():
    rng = np.random.default_rng(3)
    forest = KDForest(num_trees=2, dims=2, split_threshold=8)
    train(forest, peak, 20000, 1, rng, tree_ids=0, guided=False)
    nodes = forest.stats(0)["nodes"]
    assert nodes > 1
    forest.update()  # no records this iteration
    assert forest.stats(0)["nodes"] == nodes  # structure kept (refinement)
    assert np.all(forest.pdf(0, rng.random((500, 2))) == 1.0)


# --------------------------------------------------------------------------
# Rejection of invalid records
# --------------------------------------------------------------------------
def test_invalid_values_and_points_are_rejected_and_counted():
    rng = np.random.default_rng(4)
    forest = KDForest(num_trees=2, dims=2, split_threshold=4)
    good_u = rng.random((100, 2))
    forest.collect(1, good_u, np.full(100, 2.0))
    before = forest.stats(1)

    bad_values = np.array([np.nan, np.inf, -np.inf, -1.0, -1e-300])
    forest.collect(1, rng.random((5, 2)), bad_values)
    bad_points = np.array([[1.0, 0.5], [0.5, -1e-12], [np.nan, 0.5],
                           [0.2, np.inf], [2.0, 0.1]])
    forest.collect(np.array([1, 1, 1, 1, 1]), bad_points, np.ones(5))

    after = forest.stats(1)
    assert after["rejected"] == 10
    assert after["records"] == before["records"] == 100
    assert after["collection_mass"] == before["collection_mass"] == 200.0
    assert after["collection_nodes"] == before["collection_nodes"]
    assert forest.stats(0)["rejected"] == 0

    # Zero (and negative zero) values are valid records with no mass.
    forest.collect(1, rng.random((2, 2)), np.array([0.0, -0.0]))
    assert forest.stats(1)["records"] == 102
    assert forest.stats(1)["collection_mass"] == 200.0

    forest.update()
    s = forest.stats(1)
    assert s["mass"] == 200.0 and s["rejected"] == 0 and s["rejected_total"] == 10
    assert np.all(np.isfinite(forest.pdf(1, rng.random((100, 2)))))


def test_only_invalid_records_leave_the_tree_uniform():
    forest = KDForest(num_trees=1, dims=2)
    forest.collect(0, np.full((3, 2), 0.5), np.array([np.nan, -2.0, np.inf]))
    assert forest.stats(0)["rejected"] == 3
    forest.update()
    assert forest.stats(0)["nodes"] == 1
    assert forest.pdf(0, np.array([[0.1, 0.9]]))[0] == 1.0


# --------------------------------------------------------------------------
# Input validation
# --------------------------------------------------------------------------
def test_input_validation_raises_value_error():
    forest = KDForest(num_trees=4, dims=3)
    u = np.full((5, 3), 0.5)
    with pytest.raises(ValueError, match="shape"):
        forest.sample(np.zeros(5, int), np.full((5, 2), 0.5))   # wrong dims
    with pytest.raises(ValueError, match="shape"):
        forest.pdf(0, np.full(3, 0.5))                           # 1-D points
    with pytest.raises(ValueError, match="tree_ids must have shape"):
        forest.sample(np.zeros(4, int), u)                       # length mismatch
    with pytest.raises(ValueError, match="tree ids must be in"):
        forest.sample(np.array([0, 1, 2, 3, 4]), u)              # out of range
    with pytest.raises(ValueError, match="tree ids must be in"):
        forest.collect(np.array([0, -1, 0, 0, 0]), u, np.ones(5))
    with pytest.raises(ValueError, match="integers"):
        forest.pdf(np.zeros(5), u)                               # float ids
    with pytest.raises(ValueError, match="values must have shape"):
        forest.collect(0, u, np.ones(4))
    with pytest.raises(ValueError, match=r"\[0, 1\)"):
        forest.sample(0, np.array([[0.5, 1.0, 0.5]]))
    with pytest.raises(ValueError, match=r"\[0, 1\)"):
        forest.sample(0, np.array([[0.5, np.nan, 0.5]]))
    with pytest.raises(ValueError, match="tree_id"):
        forest.stats(4)
    # nothing was recorded by the failed calls
    assert all(forest.stats(t)["records"] == 0 for t in range(4))
    assert all(forest.stats(t)["rejected"] == 0 for t in range(4))


@pytest.mark.parametrize("kwargs", [
    dict(num_trees=0, dims=2),
    dict(num_trees=1, dims=0),
    dict(num_trees=1, dims=2, max_depth=-1),
    dict(num_trees=1, dims=1, max_depth=25),      # > 24 splits on one axis
    dict(num_trees=1, dims=4, max_depth=54),      # > 53 levels
    dict(num_trees=1, dims=2, split_threshold=0),
    dict(num_trees=1, dims=2, max_nodes_per_tree=0),
    dict(num_trees=2**16, dims=2, max_nodes_per_tree=2**16),  # int32 pool
    dict(num_trees=2.0, dims=2),
])
def test_constructor_validation(kwargs):
    with pytest.raises(ValueError):
        KDForest(**kwargs)


def test_pdf_outside_domain_is_zero_and_empty_inputs_work():
    forest = KDForest(num_trees=1, dims=2)
    pts = np.array([[1.0, 0.5], [-0.1, 0.5], [np.nan, 0.2], [0.5, 0.5]])
    assert np.array_equal(forest.pdf(0, pts), [0.0, 0.0, 0.0, 1.0])
    u2, pdf = forest.sample(np.zeros(0, int), np.zeros((0, 2)))
    assert u2.shape == (0, 2) and pdf.shape == (0,)
    forest.collect(np.zeros(0, int), np.zeros((0, 2)), np.zeros(0))
    assert forest.pdf(np.zeros(0, int), np.zeros((0, 2))).shape == (0,)


# --------------------------------------------------------------------------
# Bit-exact agreement of sample and pdf
# --------------------------------------------------------------------------
def test_pdf_of_sample_is_bit_exact_including_boundaries():
    rng = np.random.default_rng(5)
    forest = KDForest(num_trees=3, dims=3, split_threshold=16)
    for t, c in enumerate([0.2, 0.5, 0.8]):
        train(forest, lambda u, c=c: peak(u, centre=c, width=0.04), 30000, 2,
              rng, tree_ids=t)
    n = 200_000
    u = rng.random((n, 3))
    special = np.array([0.0, F64_BELOW_ONE, 0.5, np.nextafter(0.5, 0.0),
                        1 - 1e-9, 1e-300, 0.25, np.nextafter(0.75, 0.0)])
    u[: n // 4] = rng.choice(special, size=(n // 4, 3))   # boundary inputs
    u[n // 4: n // 2] = 1.0 - rng.random((n // 4, 3)) * 1e-7  # near 1
    u[n // 4: n // 2] = np.minimum(u[n // 4: n // 2], F64_BELOW_ONE)
    ids = rng.integers(0, 3, n)
    u2, pdf = forest.sample(ids, u)
    assert np.all(u2 >= 0.0) and np.all(u2 < 1.0)
    assert np.array_equal(forest.pdf(ids, u2), pdf)
    # the float64 path as well (pdf converts nothing, result must match)
    assert np.array_equal(forest.pdf(ids, u2.astype(np.float64)), pdf)
    assert np.all(np.isfinite(pdf)) and np.all(pdf > 0)


def test_sample_is_kept_strictly_inside_the_leaf_box():
    # A tree with structure but no mass warps by the identity, so an input
    # just below a dyadic leaf boundary rounds (in float32) onto the leaf's
    # upper bound and must be pulled back to the float32 just below it.
    forest = KDForest(num_trees=1, dims=2, split_threshold=1, max_depth=12)
    grid = (np.stack(np.meshgrid(np.arange(64), np.arange(64)), -1)
            .reshape(-1, 2) + 0.5) / 64
    forest.collect(0, np.repeat(grid, 4, axis=0), np.zeros(4 * len(grid)))
    forest.update()
    assert forest.stats(0)["max_depth"] == 12          # 64 x 64 leaves
    bounds = np.arange(1, 65) / 64.0                    # leaf upper bounds
    u = np.stack([np.nextafter(bounds, 0.0), np.full(64, 0.3)], axis=1)
    u2, pdf = forest.sample(0, u)
    expect = np.nextafter(bounds.astype(np.float32), np.float32(0.0))
    assert np.array_equal(u2[:, 0], expect)
    assert np.array_equal(forest.pdf(0, u2), pdf) and np.all(pdf == 1.0)
    lo, hi, _ = forest.leaf_boxes(0)
    leaf = leaf_of(lo, hi, u2)
    assert np.all(hi[leaf, 0] == bounds)   # the leaf the input was in


def test_float32_and_float64_inputs_agree():
    rng = np.random.default_rng(15)
    forest = KDForest(num_trees=2, dims=2, split_threshold=16)
    train(forest, peak, 20000, 2, rng, tree_ids=rng.integers(0, 2, 20000))
    u32 = rng.random((5000, 2), dtype=np.float32)
    ids = rng.integers(0, 2, 5000)
    a = forest.sample(ids, u32)
    b = forest.sample(ids, u32.astype(np.float64))
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert np.array_equal(forest.pdf(ids, u32), forest.pdf(ids, u32.tolist()))


def test_pdf_matches_the_leaf_box_densities():
    rng = np.random.default_rng(6)
    forest = KDForest(num_trees=1, dims=2, split_threshold=32)
    train(forest, peak, 50000, 2, rng)
    lo, hi, dens = forest.leaf_boxes(0)
    pts = rng.random((3000, 2))
    assert np.array_equal(forest.pdf(0, pts), dens[leaf_of(lo, hi, pts)])


# --------------------------------------------------------------------------
# Structure: split rule, refinement, bounds, memory
# --------------------------------------------------------------------------
def test_collection_tree_keeps_parent_equal_left_plus_right():
    # White-box check of the split rule on the pool arrays.
    rng = np.random.default_rng(7)
    forest = KDForest(num_trees=2, dims=2, split_threshold=8)
    ids = rng.integers(0, 2, 40000)
    forest.collect(ids, rng.random((40000, 2)), rng.random(40000) * 3)
    used = int(forest._used[0])
    child, value = forest._child[:used], forest._value[:used]
    inner = np.nonzero(child >= 0)[0]
    assert len(inner) > 100
    sums = value[child[inner]] + value[child[inner] + 1]
    # equal up to float64 rounding of the accumulated sums
    np.testing.assert_allclose(value[inner], sums, rtol=1e-12)


def test_refinement_keeps_structure_and_keeps_splitting():
    rng = np.random.default_rng(8)
    forest = KDForest(num_trees=1, dims=2, split_threshold=16)
    train(forest, peak, 20000, 1, rng, guided=False)
    s = forest.stats(0)
    assert s["collection_nodes"] == s["nodes"] > 1
    assert s["collection_mass"] == 0.0 and s["records"] == 0
    assert s["collection_max_depth"] == s["max_depth"]
    nodes = [s["nodes"]]
    for _ in range(3):
        train(forest, peak, 20000, 1, rng)
        nodes.append(forest.stats(0)["nodes"])
    assert nodes == sorted(nodes) and nodes[-1] > nodes[0]  # only grows


def test_max_depth_and_node_budget_are_respected():
    rng = np.random.default_rng(9)
    forest = KDForest(num_trees=2, dims=3, max_depth=7, split_threshold=4,
                      max_nodes_per_tree=2**16)
    forest.collect(0, rng.random((50000, 3)), np.ones(50000))
    budget = KDForest(num_trees=1, dims=3, split_threshold=4,
                      max_nodes_per_tree=100)
    budget.collect(0, rng.random((50000, 3)), np.ones(50000))
    for f in (forest, budget):
        f.update()
    s = forest.stats(0)
    assert s["max_depth"] == s["collection_max_depth"] == 7
    assert s["nodes"] == 2**8 - 1          # complete tree of depth 7
    lo, hi, _ = forest.leaf_boxes(0)
    assert np.all(np.prod(hi - lo, axis=1) == 2.0**-7)

    b = budget.stats(0)
    assert b["nodes"] <= 100 and b["nodes"] == 99  # full binary: odd count
    assert budget.stats(0)["collection_nodes"] <= 100
    # splits_refused is per iteration: check it on a fresh iteration
    budget.collect(0, rng.random((50000, 3)), np.ones(50000))
    assert budget.stats(0)["splits_refused"] > 0
    assert b["bytes"] == 8 * b["nodes"]
    assert b["collection_bytes"] == 16 * b["collection_nodes"]
    assert budget.nbytes > 0


def test_pool_grows_by_doubling():
    rng = np.random.default_rng(10)
    forest = KDForest(num_trees=40, dims=2, split_threshold=4)
    start = forest._child.shape[0]
    forest.collect(rng.integers(0, 40, 200000), rng.random((200000, 2)),
                   np.ones(200000))
    assert forest._child.shape[0] >= 8 * start
    total = sum(forest.stats(t)["collection_nodes"] for t in range(40))
    assert total == int(forest._used[0]) <= forest._child.shape[0]


# --------------------------------------------------------------------------
# Extreme values and precision
# --------------------------------------------------------------------------
def test_extreme_peaks_keep_the_density_finite_and_positive():
    rng = np.random.default_rng(11)
    forest = KDForest(num_trees=1, dims=2, max_depth=20, split_threshold=8,
                      max_nodes_per_tree=2**20)

    def f(u):
        u = np.asarray(u, np.float64)
        out = 10.0 ** (60.0 * u[:, 0] - 30.0)          # 1e-30 .. 1e30
        out[np.hypot(u[:, 0] - 0.2, u[:, 1] - 0.6) < 1e-3] = 1e30
        return out

    train(forest, f, 100_000, 1, rng, guided=False)
    train(forest, f, 100_000, 2, rng)
    s = forest.stats(0)
    assert s["max_depth"] == 20
    assert np.isfinite(s["mass"]) and s["mass"] > 1e30
    lo, hi, dens = forest.leaf_boxes(0)
    assert np.all(np.isfinite(dens)) and np.all(dens > 0)
    assert abs((dens * np.prod(hi - lo, axis=1)).sum() - 1.0) < 1e-9
    u2, pdf = forest.sample(0, rng.random((100_000, 2)))
    assert np.all(u2 >= 0) and np.all(u2 < 1)
    assert np.all(np.isfinite(pdf)) and np.all(pdf > 0)
    assert np.array_equal(forest.pdf(0, u2), pdf)
    p = forest.pdf(0, rng.random((100_000, 2)))
    assert np.all(np.isfinite(p)) and np.all(p > 0)


def test_accumulation_of_ten_million_records_is_exact():
    rng = np.random.default_rng(12)
    forest = KDForest(num_trees=1, dims=2)
    chunk = 1_000_000
    for _ in range(10):
        forest.collect(0, rng.random((chunk, 2), dtype=np.float32),
                       np.full(chunk, 1e-3))
    s = forest.stats(0)
    assert s["records"] == 10**7
    # 1e-6 relative tolerance, as required (a float32 sum would stall long
    # before 1e4: its spacing there is about the size of one record)
    assert abs(s["collection_mass"] - 1e4) <= 1e-6 * 1e4
    forest.update()
    assert abs(forest.stats(0)["mass"] - 1e4) <= 1e-6 * 1e4


# --------------------------------------------------------------------------
# Batching and stratification
# --------------------------------------------------------------------------
def test_many_trees_in_one_call_equal_one_tree_at_a_time():
    rng = np.random.default_rng(13)
    T, D, n = 5, 3, 30000
    batch = KDForest(num_trees=T, dims=D, split_threshold=8)
    single = [KDForest(num_trees=1, dims=D, split_threshold=8) for _ in range(T)]
    centres = np.linspace(0.15, 0.85, T)
    for _ in range(3):
        ids = rng.integers(0, T, n)
        u = rng.random((n, D))
        u2, pdf = batch.sample(ids, u)
        vals = peak(u2, centre=centres[ids][:, None], width=0.05) / pdf
        batch.collect(ids, u2, vals)
        for t in range(T):
            sel = ids == t
            u2_t, pdf_t = single[t].sample(0, u[sel])
            assert np.array_equal(u2_t, u2[sel])
            assert np.array_equal(pdf_t, pdf[sel])
            single[t].collect(0, u2_t, vals[sel])
        batch.update()
        for f in single:
            f.update()
    for t in range(T):
        a, b = batch.stats(t), single[t].stats(0)
        for key in ("nodes", "max_depth", "mass", "sampling_records"):
            assert a[key] == b[key], key
        for x, y in zip(batch.leaf_boxes(t), single[t].leaf_boxes(0)):
            assert np.array_equal(x, y)


def test_warping_is_monotone_per_axis():
    # Hierarchical warping preserves order along each axis (so it keeps the
    # stratification of the input samples).
    rng = np.random.default_rng(14)
    forest = KDForest(num_trees=1, dims=2, split_threshold=16)
    train(forest, lambda u: peak(u, width=0.03), 40000, 2, rng)
    for axis in (0, 1):
        u = np.empty((5000, 2))
        u[:, axis] = np.sort(rng.random(5000))
        u[:, 1 - axis] = 0.3
        u2, _ = forest.sample(0, u)
        assert np.all(np.diff(u2[:, axis]) >= 0)


def test_kernel_constants():
    assert kern.ONE_MINUS < 1.0 and np.nextafter(kern.ONE_MINUS, 2.0) == 1.0
    assert kern.P_EPS == 1e-6


def test_sample_with_mask_keeps_unselected_points_and_their_density():
    # A one-sample mixture in one call: unselected samples must come back as float32(u)
    # with exactly pdf(u), selected ones exactly as a plain sample() warps them.
    rng = np.random.default_rng(11)
    forest = KDForest(num_trees=3, dims=4, split_threshold=16)
    for _ in range(2):
        u = rng.random((30000, 4))
        ids = rng.integers(0, 3, len(u))
        forest.collect(ids, u, np.exp(-20 * ((u[:, 0] - 0.3) ** 2 + (u[:, 2] - 0.7) ** 2)))
        forest.update()
    u = rng.random((5000, 4)).astype(np.float32)
    ids = rng.integers(0, 3, len(u))
    mask = rng.random(len(u)) < 0.5
    u2, pdf = forest.sample(ids, u, mask)
    np.testing.assert_array_equal(u2[~mask], u[~mask])
    np.testing.assert_array_equal(pdf[~mask], forest.pdf(ids[~mask], u[~mask]))
    warped, warped_pdf = forest.sample(ids, u)
    np.testing.assert_array_equal(u2[mask], warped[mask])
    np.testing.assert_array_equal(pdf[mask], warped_pdf[mask])
    np.testing.assert_array_equal(pdf, forest.pdf(ids, u2))
    assert not np.array_equal(u2[mask], u[mask])  # the trees are not uniform
    with pytest.raises(ValueError, match="from_tree"):
        forest.sample(ids, u, mask[:10])


def test_zero_records_can_be_kept_out_of_the_split_counts():
    # Records of value 0 never split a leaf when count_zero_records is False; records with light do.
    rng = np.random.default_rng(5)
    u = rng.random((4000, 2))
    values = np.where(u[:, 0] < 0.25, 1.0, 0.0)  # light only in the first quarter along axis 0
    paper = KDForest(num_trees=1, dims=2, split_threshold=16)
    light = KDForest(num_trees=1, dims=2, split_threshold=16, count_zero_records=False)
    for forest in (paper, light):
        forest.collect(0, u, values)
        forest.update()
    assert paper.stats(0)["records_total"] == light.stats(0)["records_total"] == len(u)
    assert paper.stats(0)["mass"] == pytest.approx(light.stats(0)["mass"])
    # The dark half (u0 >= 0.5) never splits when only light counts; the paper's rule splits it.
    for forest, dark_leaves in ((light, 1), (paper, None)):
        lo, hi, pdf = forest.leaf_boxes(0)
        in_dark_half = lo[:, 0] >= 0.5
        if dark_leaves is None:
            assert in_dark_half.sum() > 1
        else:
            assert in_dark_half.sum() == dark_leaves
    assert light.stats(0)["leaves"] < paper.stats(0)["leaves"]
    # Only zero records: no split at all.
    dark = KDForest(num_trees=1, dims=2, split_threshold=4, count_zero_records=False)
    dark.collect(0, u, np.zeros(len(u)))
    dark.update()
    assert dark.stats(0)["leaves"] == 1


def test_multithreaded_sampling_gives_the_same_bits_as_one_thread():
    # Above PARALLEL_CHUNK samples the forest uses the prange drivers; chunks of independent
    # samples must come back exactly as the single-threaded kernels give them.
    from worker.engine.guiding import kdtree_kernels as kern

    rng = np.random.default_rng(11)
    n = 3 * kern.PARALLEL_CHUNK + 17
    forest = KDForest(num_trees=8, dims=4, split_threshold=16)
    ids = rng.integers(0, 8, n)
    u = rng.random((n, 4))
    forest.collect(ids, u, np.exp(-30 * ((u - 0.3) ** 2).sum(axis=1)))
    forest.update()
    from_tree = rng.random(n) < 0.5
    u2, pdf = forest.sample(ids, u, from_tree)
    pdf2 = forest.pdf(ids, u2)

    s = forest._s_roots, forest._s_right, forest._s_pleft
    ids64 = ids.astype(np.int64)
    ref_u, ref_pdf = np.empty_like(u2), np.empty(n)
    assert kern.sample_trees(ids64, np.ascontiguousarray(u), from_tree, *s, ref_u, ref_pdf) == 0
    ref_pdf2 = np.empty(n)
    kern.pdf_trees(ids64, u2, *s, ref_pdf2)
    assert np.array_equal(u2, ref_u) and np.array_equal(pdf, ref_pdf)
    assert np.array_equal(pdf2, ref_pdf2) and np.array_equal(pdf, pdf2)
