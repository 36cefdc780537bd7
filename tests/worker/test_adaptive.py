"""Adaptive guiding: the decision rule on known answers, and what the tile runner does with it."""

import numpy as np
import pytest
from pydantic import ValidationError

from services.render_spec import GuidingSpec, RenderSpec, Tile
from tests.worker.render_helpers import SCENES
from worker.engine.accumulate import PixelSums
from worker.engine.adaptive import RELMSE_EPSILON, decide
from worker.engine.guided_samples import draw_guided
from worker.engine.guiding import KDForest
from worker.engine.schedule import plan_iterations
from worker.engine.tile_runner import FrameRenderer

DOOR = SCENES / "door-gap" / "scene.xml"
DIRECT = SCENES / "direct" / "scene.xml"


def _sums(per_pixel_samples: np.ndarray) -> PixelSums:
    """PixelSums of grey samples: (pixels, spp) luminances become RGB (v, v, v)."""
    pixels, spp = per_pixel_samples.shape
    sums = PixelSums(pixels)
    sums.add(np.repeat(per_pixel_samples.reshape(-1, 1), 3, axis=1), spp)
    return sums


def test_decision_known_answer():
    # Three regions of two pixels each, 4 samples per pixel, pixel mean 1 in both iterations:
    # region 0: uniform spread, guided exact (guide); region 1: the reverse (do not);
    # region 2: black (nothing to gain).
    uniform = np.array([[0, 2, 0, 2], [0, 2, 0, 2], [1, 1, 1, 1], [1, 1, 1, 1], [0, 0, 0, 0], [0, 0, 0, 0]], float)
    guided = np.array([[1, 1, 1, 1], [1, 1, 1, 1], [0, 2, 0, 2], [0, 2, 0, 2], [0, 0, 0, 0], [0, 0, 0, 0]], float)
    pixel_region = np.array([0, 0, 1, 1, 2, 2])
    d = decide(_sums(uniform), _sums(guided), pixel_region, 3, guided_cost=1.25)
    assert d.guide.tolist() == [True, False, False]
    # Per-sample variance of (0, 2, 0, 2) is 4/3; two pixels of mean 1 each.
    expected = 2 * (4 / 3) / (1 + RELMSE_EPSILON)
    assert d.error_uniform == pytest.approx([expected, 0.0, 0.0])
    assert d.error_guided == pytest.approx([0.0, expected, 0.0])


def test_decision_weighs_the_cost_of_a_guided_sample():
    # Guided variance 0.8x uniform: worth it at cost 1.2, not at cost 1.3.
    rng = np.random.default_rng(5)
    base = rng.normal(size=(64, 32))
    base = (base - base.mean(axis=1, keepdims=True)) / base.std(axis=1, ddof=1, keepdims=True)
    uniform, guided = 1.0 + base, 1.0 + np.sqrt(0.8) * base  # same means, variance ratio exactly 0.8
    region = np.zeros(64, dtype=int)
    assert decide(_sums(uniform), _sums(guided), region, 1, guided_cost=1.2).guide.tolist() == [True]
    assert decide(_sums(uniform), _sums(guided), region, 1, guided_cost=1.3).guide.tolist() == [False]


def test_switched_off_trees_draw_uniform_numbers_with_weight_one():
    forest = KDForest(num_trees=2, dims=2, split_threshold=4)
    rng = np.random.default_rng(1)
    ids = np.repeat([0, 1], 2000)
    u = rng.random((4000, 2))
    forest.collect(ids, u, np.where(u[:, 0] < 0.1, 50.0, 0.0))  # a peak both trees learn
    forest.update()
    u_g, w_g = draw_guided(forest, ids, 2, 0.5, 7, np.array([True, False]))
    u_a, w_a = draw_guided(forest, ids, 2, 0.5, 7)
    off, on = ids == 1, ids == 0
    assert (w_g[off] == 1.0).all()
    # The same random streams: the switched-on tree draws exactly what it draws without the mask,
    # and the switched-off one keeps the uniform numbers (about 10% of them in the peak, not ~50%).
    assert np.array_equal(u_g[on], u_a[on]) and np.array_equal(w_g[on], w_a[on])
    assert abs((u_g[off, 0] < 0.1).mean() - 0.1) < 0.03
    assert (u_a[off, 0] < 0.1).mean() > 0.3


def test_adaptive_needs_two_collection_iterations():
    assert [it.collect for it in plan_iterations(256, GuidingSpec(adaptive=True))] == [True, True, False]
    with pytest.raises(ValidationError, match="collect_iterations >= 2"):
        GuidingSpec(adaptive=True, collect_iterations=1)


def test_tile_without_gain_renders_with_native_path():
    # A guided sample that must be 10x better to pay: nothing in the direct-light scene is,
    # so the render iteration of every region is Mitsuba's path (no path statistics).
    spec = RenderSpec(spp=64, resolution=(32, 32), tile_size=32,
                      guiding=GuidingSpec.paper(combine="all", adaptive=True, adaptive_cost=10.0))
    renderer = FrameRenderer(DIRECT, spec)
    result = renderer.render_tile(Tile(0, 0, 0, 32, 32), ("adaptive", 0))
    for region in result.regions:
        assert [it["sampler"] for it in region["iterations"]] == ["uniform", "guided", "path"]
        assert region["iterations"][-1]["zero_radiance_ratio"] is None
        assert region["adaptive"]["guided"] is False
        assert region["adaptive"]["error_uniform"] > 0
    assert (result.spp == 64).all()  # combine all: every sample is in the image
    # Deterministic: a second renderer gives the same bytes.
    again = FrameRenderer(DIRECT, spec).render_tile(Tile(0, 0, 0, 32, 32), ("adaptive", 0))
    assert again.rgb.tobytes() == result.rgb.tobytes()


def test_regions_where_guiding_pays_keep_their_trees():
    # door-gap, light through a narrow gap: with no cost penalty some region's guided
    # iteration measures less error than its uniform one, keeps its tree, and the others go
    # uniform in the same guided kernel.
    spec = RenderSpec(spp=256, resolution=(64, 36), tile_size=64,
                      guiding=GuidingSpec.paper(combine="all", adaptive=True, adaptive_cost=1.0))
    result = FrameRenderer(DOOR, spec, {"frame": "5"}).render_tile(Tile(0, 0, 0, 64, 36), ("adaptive", 1))
    kept = [r["adaptive"]["guided"] for r in result.regions]
    assert any(kept)
    for region, keep in zip(result.regions, kept):
        final = region["iterations"][-1]
        assert final["sampler"] == ("guided" if keep else "uniform")
        assert keep == (region["adaptive"]["error_guided"] < region["adaptive"]["error_uniform"])
        assert 0.0 <= final["zero_radiance_ratio"] <= 1.0


def test_a_tile_keeps_guiding_only_where_its_regions_gains_pay_for_the_whole_tile():
    # Region 0's guided samples have half its uniform variance (it keeps its tree at cost 1.25);
    # region 1 gains nothing. With region 1 as noisy as region 0, the tile pays: 1.25 x (0.5 + 1)
    # < 2. With region 1 ten times noisier, the guided kernel's cost there outweighs region 0's
    # gain, 1.25 x (0.5 + 10) > 11, and the whole tile goes to Mitsuba's path.
    rng = np.random.default_rng(3)
    base = rng.normal(size=(128, 32))
    base = (base - base.mean(axis=1, keepdims=True)) / base.std(axis=1, ddof=1, keepdims=True)
    region = np.repeat([0, 1], 64)
    for noise_1, tile_guided in ((1.0, True), (10.0, False)):
        scale_u = np.where(region == 0, 1.0, np.sqrt(noise_1))[:, None]
        scale_g = np.where(region == 0, np.sqrt(0.5), np.sqrt(noise_1))[:, None]
        d = decide(_sums(10.0 + scale_u * base), _sums(10.0 + scale_g * base), region, 2, guided_cost=1.25)
        assert d.error_guided[0] == pytest.approx(0.5 * d.error_uniform[0])
        assert d.guide.tolist() == ([True, False] if tile_guided else [False, False])
