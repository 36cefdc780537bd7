"""The world-space guide (worker/engine/guiding/world_guide.py and its kernel twin): layout, equal-area
bins, alias sampling against its pdf (chi-square), normalisation, and what it learns.

Tolerances: chi-square tests at significance 1e-4 (fixed seeds, so deterministic); Monte Carlo
integrals within 5 standard errors.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from worker.engine.guiding.world_guide import (ORIENTATIONS, GridLayout, WorldGuide, direction_to_bin,
                                        square_to_direction)


def random_guide(seed=0, resolution=8, records=4000, cells=8, min_records=1):
    rng = np.random.default_rng(seed)
    layout = GridLayout.for_box([0, 0, 0], [2, 1, 1], cells)
    guide = WorldGuide(layout, capacity=layout.num_cells, resolution=resolution, min_records=min_records)
    index = rng.integers(0, layout.num_cells * guide.bins, records)
    guide.add(index, rng.exponential(size=records) ** 3)
    guide.build()
    return guide, rng


def test_layout_never_exceeds_the_cell_budget_and_follows_the_box():
    for box, cells in [([[0, 0, 0], [1, 1, 1]], 512), ([[-9.6, 0, -7.6], [7.4, 3.8, 0.6]], 512),
                       ([[0, 0, 0], [100, 1, 0.01]], 64), ([[0, 0, 0], [1, 1, 1]], 1)]:
        layout = GridLayout.for_box(*box, cells)
        assert 1 <= np.prod(layout.dims) <= cells
        assert layout.num_cells == np.prod(layout.dims) * ORIENTATIONS
    long = GridLayout.for_box([0, 0, 0], [8, 1, 1], 64)
    assert long.dims[0] > long.dims[1] == long.dims[2]


def test_cells_of_points_and_normals():
    layout = GridLayout.for_box([0, 0, 0], [1, 1, 1], 8)   # 2 x 2 x 2
    points = np.array([[0.1, 0.1, 0.1], [0.9, 0.1, 0.1], [0.1, 0.9, 0.9], [5, -5, 0.5]])
    up = np.tile([0.0, 1.0, 0.0], (4, 1))
    grid = layout.cell_of(points, up) // ORIENTATIONS
    assert grid.tolist() == [0, 1, 6, 5]   # outside points clamp to the nearest cell
    normals = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1.0]])
    orient = layout.cell_of(np.tile([0.1, 0.1, 0.1], (6, 1)), normals) % ORIENTATIONS
    assert orient.tolist() == [0, 1, 2, 3, 4, 5]


def test_bins_are_equal_area_and_invert_the_map():
    resolution = 8
    rows, cols = np.divmod(np.arange(resolution ** 2), resolution)
    centres = square_to_direction((rows + 0.5) / resolution, (cols + 0.5) / resolution)
    assert np.allclose(np.linalg.norm(centres, axis=1), 1)
    assert (direction_to_bin(centres, resolution) == np.arange(resolution ** 2)).all()
    # Uniform directions on the sphere fill every bin equally (a chi-square test).
    rng = np.random.default_rng(3)
    d = rng.normal(size=(200_000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    counts = np.bincount(direction_to_bin(d, resolution), minlength=resolution ** 2)
    assert stats.chisquare(counts).pvalue > 1e-4


def test_alias_tables_reproduce_the_probabilities_exactly():
    guide, _ = random_guide()
    a, bins = guide.arrays, guide.bins
    for cell in range(guide.layout.num_cells):
        t = a.threshold[cell * bins:(cell + 1) * bins].astype(np.float64)
        alias = a.alias[cell * bins:(cell + 1) * bins]
        implied = t / bins
        np.add.at(implied, alias, (1 - t) / bins)
        assert implied == pytest.approx(a.prob[cell * bins:(cell + 1) * bins], abs=2e-6)


@pytest.mark.parametrize("resolution", [4, 8, 16])
def test_samples_follow_the_pdf_chi_square(resolution):
    guide, rng = random_guide(seed=resolution, resolution=resolution)
    n = 400_000
    for cell in (0, 3, guide.layout.num_cells - 1):
        d = guide.sample(np.full(n, cell), rng.random(n), rng.random(n))
        assert np.allclose(np.linalg.norm(d, axis=1), 1)
        observed = np.bincount(direction_to_bin(d, resolution), minlength=guide.bins)
        expected = guide.arrays.prob[cell * guide.bins:(cell + 1) * guide.bins].astype(np.float64) * n
        keep = expected > 5  # pool the tiny bins, as chi-square tests must
        obs, exp = observed[keep], expected[keep]
        if (~keep).any() and expected[~keep].sum() > 0:
            obs, exp = np.append(obs, observed[~keep].sum()), np.append(exp, expected[~keep].sum())
        exp *= obs.sum() / exp.sum()
        assert stats.chisquare(obs, exp).pvalue > 1e-4, cell
        # Within a bin the samples are uniform in (z, phi): the pdf is constant there.
        z_in = (d[:, 2] + 1) / 2 * resolution % 1
        assert stats.kstest(z_in, "uniform").pvalue > 1e-4


def test_pdf_integrates_to_one():
    guide, rng = random_guide(seed=7)
    n = 400_000
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    for cell in (0, 5):
        values = guide.pdf(np.full(n, cell), d) * 4 * math.pi   # E over uniform directions = integral
        assert abs(values.mean() - 1) < 5 * values.std() / math.sqrt(n)
        assert guide.arrays.prob[cell * guide.bins:(cell + 1) * guide.bins].sum() == pytest.approx(1, abs=1e-5)


def test_it_learns_where_the_light_comes_from_and_shrinks_thin_cells():
    layout = GridLayout.for_box([0, 0, 0], [1, 1, 1], 64)   # 4 x 4 x 4: grid cells 0 and 1 share a block
    guide = WorldGuide(layout, capacity=layout.num_cells, resolution=8, min_records=50, shrinkage=16)
    bright_bin, busy, thin, empty = 10, 0 * 6 + 2, 1 * 6 + 2, 63 * 6 + 2
    rng = np.random.default_rng(0)
    # A busy cell: 2000 records, light mostly from one bin; its neighbour in the same 2x2x2 block
    # (same orientation) has 5 records, all lit from elsewhere; one far cell has nothing.
    busy_bins = np.where(rng.random(2000) < 0.8, bright_bin, rng.integers(0, 64, 2000))
    guide.add(busy * 64 + busy_bins, np.ones(2000))
    guide.add(np.full(5, thin * 64 + 40), np.ones(5))
    arrays = guide.build()
    prob = arrays.prob.reshape(-1, 64)
    assert np.argmax(prob[busy]) == bright_bin and prob[busy, bright_bin] > 0.5
    # The thin cell follows its block (shrinkage), not its 5 records alone.
    assert prob[thin, bright_bin] > prob[thin, 40] > 1 / 64
    assert arrays.cell_alpha[busy] == arrays.cell_alpha[thin] == guide.alpha
    # Nothing learnt: uniform, alpha 0, no radiance estimate.
    assert prob[empty] == pytest.approx(np.full(64, 1 / 64))
    assert arrays.cell_alpha[empty] == 0 and arrays.cell_radiance[empty] == 0
    # Irradiance per vertex / pi: 2000 records of value 1 in the busy cell.
    assert arrays.cell_radiance[busy] == pytest.approx(1 / math.pi, rel=1e-6)


def test_bad_records_are_dropped():
    layout = GridLayout.for_box([0, 0, 0], [1, 1, 1], 1)
    guide = WorldGuide(layout, capacity=layout.num_cells, resolution=4)
    guide.add(np.array([0, 1, 2, 10 ** 9, -1]), np.array([np.nan, np.inf, -1.0, 1.0, 1.0]))
    assert guide.records == 0 and guide.energy.sum() == 0


def test_kernel_matches_the_reference_implementation():
    from worker.engine.mitsuba_env import init_mitsuba

    mi = init_mitsuba("llvm_ad_rgb", 0)
    from worker.engine.integrators import world_guide_kernel as wg
    from worker.engine.wavefront import _jit_float, _jit_uint

    guide, rng = random_guide(seed=11, resolution=16, records=20_000, cells=27)
    n = 50_000
    keep: list = []
    world = wg.kernel_inputs(guide.arrays, np.ones(n, np.float32), np.zeros(n, np.float32), keep,
                             _jit_float, _jit_uint)
    cell = rng.integers(0, guide.layout.num_cells, n).astype(np.uint32)
    u1, u2 = rng.random(n).astype(np.float32), rng.random(n).astype(np.float32)
    d = wg.sample(world, mi.UInt32(cell), mi.Point2f(mi.Float(u1), mi.Float(u2)), 16, True)
    d_kernel = np.stack([np.array(d.x), np.array(d.y), np.array(d.z)], axis=1)
    assert np.abs(d_kernel - guide.sample(cell, u1, u2)).max() < 1e-4
    vec = mi.Vector3f(*(mi.Float(d_kernel[:, k].astype(np.float32)) for k in range(3)))
    pdf_kernel = np.array(wg.pdf(world, mi.UInt32(cell), vec, 16, True))
    pdf_ref = guide.pdf(cell, d_kernel)
    # Equal but for directions within float rounding of a bin edge.
    assert np.mean(np.abs(pdf_kernel / pdf_ref - 1) < 1e-5) > 0.999
    # Cells: grid position and facing-normal orientation, as the host computes them.
    points = rng.random((n, 3)) * [2, 1, 1]
    normals = rng.normal(size=(n, 3))
    p = mi.Point3f(*(mi.Float(points[:, k].astype(np.float32)) for k in range(3)))
    nv = mi.Vector3f(*(mi.Float(normals[:, k].astype(np.float32)) for k in range(3)))
    cells_kernel = np.array(wg.cell_index(world, p, nv))
    assert np.mean(cells_kernel == guide.layout.cell_of(points, normals)) > 0.999


def test_a_guide_is_rebuilt_from_its_state():
    # (The state travels inside a frame's blob: worker/engine/learnt_frame.py, tested there.)
    guide, _ = random_guide(seed=3)
    clone = WorldGuide(guide.layout, capacity=guide.capacity, resolution=guide.resolution,
                       min_records=guide.min_records).load_state(guide.state_arrays())
    for name in ("prob", "threshold", "alias", "cell_alpha", "cell_radiance"):
        np.testing.assert_array_equal(getattr(clone.arrays, name), getattr(guide.arrays, name))
    assert clone.records == guide.records
    # The state of another grid is refused, not silently reshaped.
    other = WorldGuide(GridLayout.for_box([0, 0, 0], [1, 1, 1], 27), capacity=27 * ORIENTATIONS, resolution=8)
    with pytest.raises(ValueError, match="another scene or spec"):
        other.load_state(guide.state_arrays())


@pytest.mark.parametrize("records", [50, 400_000])  # few against the bins (sparse sums), and many (dense)
def test_records_add_the_bits_a_dense_bincount_adds(records):
    """WorldGuide.add sums a wavefront's records per bin over the bins they touch where they are
    few: the same bits as np.bincount over every bin (what a farm's learning parts rely on)."""
    from worker.engine.guiding.world_guide import _add_per_bin

    rng = np.random.default_rng(7)
    size = 786_432
    index = rng.integers(0, size, records) if records > 100 else rng.integers(1000, 1100, records)
    value = rng.exponential(size=records) * rng.integers(0, 2, records)
    start = rng.exponential(size=(size // 256, 256))  # (cells, bins), as the guide holds them
    sparse, counts = start.copy(), np.zeros((size // 256, 256), dtype=np.int64)
    _add_per_bin(sparse, index, value)
    _add_per_bin(counts, index)
    dense = start + np.bincount(index, weights=value, minlength=size).reshape(start.shape)
    np.testing.assert_array_equal(sparse, dense)  # bit for bit
    np.testing.assert_array_equal(counts, np.bincount(index, minlength=size).reshape(start.shape))
