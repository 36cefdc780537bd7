"""Frames rendered with the light guide: unbiased against Mitsuba's path, less noisy per sample
where several lights share a scene, and the same bits from a guide read back from bytes.

Tolerances as in test_unbiased.py: block-mean z-scores under Z_MAX = 4.5 (fixed seeds, so
deterministic); the variance ratio is measured (many-lights 64x36 at 256 spp: 2.45x) and
asserted with a wide margin (1.5x).
"""

from __future__ import annotations

import numpy as np
import pytest

from services.render_spec import GuidingSpec, RenderSpec, split_tiles
from tests.worker.render_helpers import SCENES, SHARED_SCENES, block_z_scores, render_frame
from worker.engine.accumulate import LUMINANCE
from worker.engine.tile_runner import FrameRenderer

Z_MAX = 4.5
MANY_LIGHTS = SCENES / "many-lights" / "scene.xml"
RES, SPP = (64, 36), 256


def _skip_if_absent(scene):
    if not scene.exists():
        pytest.skip(f"{scene} is absent (../shared/scenes is not beside the repository)")


def _relative_variance(rgb, var):
    """Mean over pixels of the variance of the pixel mean over its value squared."""
    return float(np.mean(var / np.maximum(rgb @ LUMINANCE, 1e-3) ** 2))


@pytest.mark.parametrize("scene, guiding, renders_as", [
    # The default preset: many-lights' samples mostly find light, so the frame keeps the light
    # guide only; staircase2 (13 lights) does the same.
    pytest.param(MANY_LIGHTS, GuidingSpec(world_cells=64), "lights", id="many-lights-default"),
    pytest.param(SHARED_SCENES / "staircase2" / "scene.xml", GuidingSpec(world_cells=64), "lights",
                 id="staircase2-default"),
    # The relay with both guides sampled (world_auto off): directions and lights.
    pytest.param(MANY_LIGHTS, GuidingSpec(world_cells=8, world_min_records=4, world_auto=False), None,
                 id="many-lights-relay"),
    # A guide per tile, learnt from the tile's own collection paths (world_scope tile).
    pytest.param(MANY_LIGHTS, GuidingSpec(world_cells=8, world_min_records=4, world_scope="tile",
                                          collect_fraction=0.25), None, id="many-lights-tile-guide"),
])
def test_agrees_with_native_path(scene, guiding, renders_as):
    _skip_if_absent(scene)
    native_rgb, native_var, _ = render_frame(scene, RenderSpec(spp=SPP, resolution=RES, integrator="path",
                                                               tile_size=32), seed_key=("native", 1))
    rgb, var, results = render_frame(scene, RenderSpec(spp=SPP, resolution=RES, tile_size=32, guiding=guiding),
                                     seed_key=("ours", 2))
    assert np.isfinite(rgb).all()
    z = block_z_scores(rgb, var, native_rgb, native_var, block=16)
    assert np.abs(z).max() < Z_MAX, f"block z-scores {np.round(z, 2)}"
    if renders_as is not None:
        assert {res.timings["renders_as"] for res in results} == {renders_as}


def test_the_light_guide_cuts_the_variance_on_many_lights():
    _skip_if_absent(MANY_LIGHTS)
    variance = {}
    for light_guide in (False, True):
        guiding = GuidingSpec(world_cells=64, world_auto=False, world_alpha=0.0, light_guide=light_guide)
        rgb, var, _ = render_frame(MANY_LIGHTS, RenderSpec(spp=SPP, resolution=RES, tile_size=32, guiding=guiding),
                                   seed_key=("ours", 3))
        variance[light_guide] = _relative_variance(rgb, var)
    assert variance[False] / variance[True] > 1.5, variance


def test_a_light_guide_from_bytes_renders_the_same_bits():
    """What a farm worker does with the frame guide another worker learnt (shared_frame_guide)."""
    _skip_if_absent(MANY_LIGHTS)
    spec = RenderSpec(spp=64, resolution=RES, tile_size=32, guiding=GuidingSpec(world_cells=64))
    first = FrameRenderer(MANY_LIGHTS, spec)
    guide = first.frame_guide(("bytes", 0))
    assert guide.world.lights is not None and not guide.directions
    second = FrameRenderer(MANY_LIGHTS, spec)
    copy = second.load_frame_guide(guide.to_bytes())
    tile = split_tiles(*RES, 32)[0]
    a = first.render_tile(tile, ("bytes", 0))
    b = second.render_tile(tile, ("bytes", 0), frame_guide=copy)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    assert a.timings["renders_as"] == b.timings["renders_as"] == "lights"


# ------------------------------------------- does the light guide pay for the frame? ---
def _learnt(scene, res, spp, **guiding):
    from worker.engine.frame_guide import learn_frame_guide

    renderer = FrameRenderer(scene, RenderSpec(spp=spp, resolution=res, tile_size=32,
                                               guiding=GuidingSpec(**guiding)))
    return renderer, learn_frame_guide(renderer, ("gain", 0), spp)


def test_the_learning_pass_measures_the_light_guide_against_the_scenes_own_selection():
    """The last learning iteration selects as the scene does on every other lane: on many-lights
    the learnt selection reads 2.3-2.8x less relative variance per sample (four seeds); with
    light_mix 1 both halves select alike and it reads 0.89-1.15. A pass whose halves did not
    differ would read about 1 in both."""
    _skip_if_absent(MANY_LIGHTS)
    _, guide = _learnt(MANY_LIGHTS, RES, SPP, world_cells=64)
    assert guide.light_gain > 1.8 and guide.pays and not guide.directions
    assert not guide.world.arrays.compare_lights  # the tiles' guide selects with the cells on every lane
    _, alike = _learnt(MANY_LIGHTS, RES, SPP, world_cells=64, light_mix=1.0, light_min_gain=0.0)
    assert 0.75 < alike.light_gain < 1.3


def test_a_frame_where_the_light_guide_does_not_pay_renders_without_it():
    """veach-mis: the light guide cuts NEE's variance 3.5x at diffuse vertices, but the pixels'
    noise is the glossy plates' and the learning pass reads under light_min_gain (1.4; 1.26-1.31
    at 160x90 and 1024 spp, BENCHMARKS.md): the frame renders as the farm preset would. The
    decision and the gain travel in the guide's bytes and into the tiles' statistics."""
    scene = SHARED_SCENES / "veach-mis" / "scene.xml"
    _skip_if_absent(scene)
    renderer, guide = _learnt(scene, (80, 45), 256)
    assert guide.light_gain < renderer.spec.guiding.light_min_gain and not guide.pays
    shipped = renderer.load_frame_guide(guide.to_bytes())
    assert not shipped.pays and shipped.light_gain == guide.light_gain
    result = renderer.render_tile(split_tiles(80, 45, 32)[0], ("gain", 0), frame_guide=shipped)
    assert result.timings["renders_as"] == "farm" and result.timings["light_gain"] == guide.light_gain
    # The same frame with the bar at 0 keeps the light guide.
    _, kept = _learnt(scene, (80, 45), 256, light_min_gain=0.0)
    assert kept.pays and kept.light_gain == guide.light_gain


def test_a_lights_only_learning_pass_is_capped_in_samples_per_pixel():
    """light_learn_max_spp (16): at 1024 spp the pass learns from 16 spp, not 1024/16 = 64."""
    _skip_if_absent(MANY_LIGHTS)
    counts = {}
    for cap in (16, 64):
        _, guide = _learnt(MANY_LIGHTS, (32, 18), 1024, world_cells=64, light_learn_max_spp=cap)
        assert not guide.directions
        counts[cap] = int(guide.world.lights.light_samples.sum())
    # 15 spp of records after the 1-spp measurement, against 63 (emitter samples per vertex: same).
    assert 0.15 < counts[16] / counts[64] < 0.35, counts


def test_a_small_budget_still_learns_and_measures_the_light_guide():
    """light_learn_min_spp (4): a 16-spp frame learns from 4 spp (16/16 would be 1, too few for
    any iteration to measure the guide, and the frame then rendered without it; BENCHMARKS.md:
    staircase2 at 16-32 spp 0.86-0.89x path instead of 1.41-1.61x)."""
    _skip_if_absent(MANY_LIGHTS)
    _, guide = _learnt(MANY_LIGHTS, RES, 16, world_cells=64)
    assert not guide.directions and guide.light_gain is not None and guide.pays
    _, unmeasured = _learnt(MANY_LIGHTS, RES, 16, world_cells=64, light_learn_min_spp=1)
    assert unmeasured.light_gain is None and not unmeasured.pays


def test_a_light_guide_frame_adds_its_guided_learning_samples_to_the_image():
    """frame_guide.image_share: a frame that keeps the light guide alone adds the learning's
    guided samples to every pixel with count weights (not the unguided first iteration, nor the
    measuring iteration's lanes that selected as the scene does); the tiles' own samples do not
    change. The mean stays path's (test_agrees_with_native_path renders these frames)."""
    from worker.engine.frame_guide import learn_schedule

    _skip_if_absent(MANY_LIGHTS)
    renderer, guide = _learnt(MANY_LIGHTS, RES, SPP, world_cells=64)
    assert guide.pays and not guide.directions
    learnt_spp = max(4, round(SPP * renderer.spec.guiding.light_learn_fraction))  # 16
    schedule = [1] + learn_schedule(learnt_spp - 1)  # [1, 2, 4, 9]: 9 measures
    assert guide.learning_image.count == sum(schedule[1:-1]) + schedule[-1] // 2 == 10
    without = renderer.load_frame_guide(guide.to_bytes())
    without.learning_image = None
    tile = split_tiles(*RES, 32)[1]
    ours = renderer.render_tile(tile, ("image", 0), frame_guide=guide)
    tiles_own = renderer.render_tile(tile, ("image", 0), frame_guide=without)
    n = guide.learning_image.count
    learnt = guide.learning_image.mean.reshape(RES[1], RES[0], 3)[tile.y0:tile.y0 + tile.height,
                                                                  tile.x0:tile.x0 + tile.width]
    np.testing.assert_allclose(ours.rgb, (SPP * tiles_own.rgb.astype(np.float64) + n * learnt) / (SPP + n),
                               rtol=1e-5, atol=1e-7)
    assert (ours.spp == SPP + n).all() and ours.timings["learning_spp_in_image"] == n
    # More samples, less variance (the learning's guided samples: 1.15-1.65x the tiles' per sample).
    assert ours.variance.mean() < tiles_own.variance.mean()
    # learning_in_image off: the frame's image is the tiles' own samples alone.
    _, off = _learnt(MANY_LIGHTS, RES, SPP, world_cells=64, learning_in_image=False)
    assert off.pays and off.learning_image is None
