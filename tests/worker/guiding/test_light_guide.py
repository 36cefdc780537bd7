"""The light guide (worker/engine/guiding/light_guide.py and its kernel twin): emitter selection per
cell is a distribution with a defensive floor, alias sampling follows it, it learns which
light lights a cell, and the kernel's NEE density is the one MIS is given.

Tolerances: chi-square at significance 1e-4 (fixed seeds, so deterministic); densities equal to
float rounding (1e-5 relative).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from tests.worker.render_helpers import SCENES
from worker.engine.guiding.light_guide import LightGuide
from worker.engine.guiding.world_guide import ORIENTATIONS, GridLayout, WorldGuide

MANY_LIGHTS = SCENES / "many-lights" / "scene.xml"


def random_lights(seed=0, count=5, dims=(2, 2, 2), records=20_000, mix=0.25):
    rng = np.random.default_rng(seed)
    scene_prob = rng.random(count) + 0.1
    guide = LightGuide(dims, ORIENTATIONS, int(np.prod(dims)) * ORIENTATIONS + 3, scene_prob, uniform_mix=mix)
    index = rng.integers(0, guide.num_cells * count, records)
    guide.add(index, rng.exponential(size=records) ** 3 * (rng.random(records) < 0.5))
    guide.build()
    return guide, rng


def test_selection_is_a_distribution_with_a_defensive_floor():
    guide, _ = random_lights()
    prob = guide.arrays.prob.reshape(-1, guide.count).astype(np.float64)
    assert len(prob) == guide.capacity + 1 and guide.arrays.scene_row == guide.capacity
    np.testing.assert_allclose(prob.sum(axis=1), 1.0, rtol=1e-5)
    # Every emitter keeps at least light_mix times the scene's own probability: NEE stays unbiased.
    assert (prob >= 0.25 * guide.scene_prob * (1 - 1e-5)).all()
    # Cells past the grid (the fixed capacity) and the scene row select as the scene does.
    np.testing.assert_allclose(prob[guide.num_cells:], np.tile(guide.scene_prob, (4, 1)), rtol=1e-6)


def test_alias_sampling_follows_the_selection_chi_square():
    guide, rng = random_lights(seed=4, count=9)
    prob = guide.arrays.prob.reshape(-1, guide.count).astype(np.float64)
    n = 200_000
    for cell in (0, 7, guide.num_cells - 1):
        emitter, within = guide.sample(np.full(n, cell), rng.random(n))
        observed = np.bincount(emitter, minlength=guide.count)
        expected = prob[cell] / prob[cell].sum() * n   # float32 probabilities: renormalised
        assert stats.chisquare(observed, expected).pvalue > 1e-4
        # What is left of the number is uniform again (it samples the point on the emitter).
        assert stats.kstest(within, "uniform").pvalue > 1e-4


def test_it_learns_the_light_of_a_cell_and_shrinks_cells_without_records():
    dims, count, o = (4, 1, 1), 3, 2   # four grid cells in a row; orientation 2 (+y) of each
    guide = LightGuide(dims, ORIENTATIONS, 4 * ORIENTATIONS, np.ones(count), uniform_mix=0.25, shrinkage=16)

    def samples_at(grid_cell, bright, dim):
        """1000 emitter samples: ``bright`` brings light on half of its draws, ``dim`` once."""
        cell = grid_cell * ORIENTATIONS + o
        emitters = np.tile(np.arange(count), 334)[:1000]
        value = np.zeros(1000)
        value[np.flatnonzero(emitters == bright)[::2]] = 2.0
        value[np.flatnonzero(emitters == dim)[0]] = 0.5
        guide.add(cell * count + emitters, value)

    samples_at(0, bright=1, dim=2)
    samples_at(3, bright=2, dim=1)
    sel = guide.selection()
    c0, c1, c2, c3 = (g * ORIENTATIONS + o for g in range(4))
    assert sel[c0].argmax() == 1 and sel[c0, 1] > 0.7
    assert sel[c3].argmax() == 2 and sel[c3, 2] > 0.7
    assert sel[c0, 0] == pytest.approx(0.25 / 3, rel=0.05)   # emitter 0 never lit: the floor only
    # Cells without records take their 2 x 2 x 2 block's estimate, itself shrunk toward the whole
    # grid's (which is even between emitters 1 and 2): grid cell 1 leans toward emitter 1 (its
    # block holds cell 0), cell 2 toward emitter 2, both less than the lit cells.
    assert 0.4 < sel[c1, 1] < sel[c0, 1]
    assert 0.4 < sel[c2, 2] < sel[c3, 2]
    # Orientations that saw nothing select as the scene does.
    np.testing.assert_allclose(sel[c0 + 1], 1 / 3)


def test_bad_records_are_dropped():
    guide = LightGuide((1, 1, 1), ORIENTATIONS, ORIENTATIONS, np.ones(2))
    guide.add(np.array([0, 1, 2, 10 ** 9, -1]), np.array([np.nan, np.inf, -1.0, 1.0, 1.0]))
    assert guide.light_samples.sum() == 0 and guide.light_sum.sum() == 0


def test_a_world_guide_with_lights_is_rebuilt_from_its_state():
    layout = GridLayout.for_box([0, 0, 0], [1, 1, 1], 8)
    guide = WorldGuide(layout, capacity=layout.num_cells, resolution=8, light_prob=np.ones(4))
    rng = np.random.default_rng(2)
    guide.add(rng.integers(0, layout.num_cells * 64, 500), rng.random(500),
              light_index=rng.integers(0, layout.num_cells * 4, 3000), light_value=rng.random(3000))
    guide.directions = False
    guide.build()
    clone = WorldGuide(layout, capacity=layout.num_cells, resolution=8,
                       light_prob=np.ones(4)).load_state(guide.state_arrays())
    for name in ("prob", "threshold", "alias"):
        np.testing.assert_array_equal(getattr(clone.arrays.lights, name), getattr(guide.arrays.lights, name))
    assert not clone.directions and (clone.arrays.cell_alpha == 0).all()
    # A guide without lights cannot stand in for one with them (another spec or scene).
    plain = WorldGuide(layout, capacity=layout.num_cells, resolution=8)
    with pytest.raises(ValueError, match="another scene or spec"):
        clone.load_state(plain.state_arrays())


# ------------------------------------------------------------------- the kernel twin ---
@pytest.fixture(scope="module")
def many_lights():
    if not MANY_LIGHTS.exists():
        pytest.skip("scenes/many-lights is missing")
    from worker.engine.mitsuba_env import init_mitsuba

    mi = init_mitsuba("llvm_ad_rgb", 0)
    return mi, mi.load_file(str(MANY_LIGHTS), optimize=False)


def _kernel_world(mi, scene, guide):
    from worker.engine.integrators import light_guide_kernel as lg
    from worker.engine.wavefront import _jit_float, _jit_uint

    keep: list = []
    return lg.kernel_inputs(lg.EmitterTable.of(scene), guide.arrays, keep, _jit_float, _jit_uint), keep


def test_kernel_selection_matches_the_reference(many_lights):
    mi, scene = many_lights
    from worker.engine.integrators import light_guide_kernel as lg

    count = len(scene.emitters())
    guide, rng = random_lights(seed=5, count=count)
    world, _ = _kernel_world(mi, scene, guide)
    n = 50_000
    cell = rng.integers(0, guide.capacity, n).astype(np.uint32)
    u = rng.random(n).astype(np.float32)
    index, within, p_select = lg.select_emitter(world, mi.UInt32(cell), mi.Float(u), True)
    ref_index, ref_within = guide.sample(cell, u)
    assert np.mean(np.array(index) == ref_index) > 0.9999   # float32 rounding at a threshold
    same = np.array(index) == ref_index
    assert np.abs(np.array(within)[same] - ref_within[same]).max() < 1e-4
    np.testing.assert_allclose(np.array(p_select)[same], guide.arrays.prob[cell * count + ref_index][same])
    # Emitter pointers map back to their index in scene.emitters() (and "none" to the count).
    assert np.array(lg.emitter_index(world, scene.emitters_dr(), True)).tolist() == list(range(count))
    assert np.array(lg.emitter_index(world, mi.EmitterPtr(None), True)).tolist() == [count]


def test_the_nee_density_is_the_one_mis_is_given(many_lights):
    """pdf_emitter_direction (what the BSDF's emitter hits are weighed with) equals the density
    sample_emitter_direction drew with, for every area light; the weight is L_e / pdf."""
    mi, scene = many_lights
    from worker.engine.integrators import light_guide_kernel as lg

    count = len(scene.emitters())
    guide, rng = random_lights(seed=6, count=count)
    world, _ = _kernel_world(mi, scene, guide)
    n = 20_000
    # Points just above the floor, facing up: rays cast down onto it from random heights.
    xz = rng.random((n, 2)) * [4, 3] + [-2, -1.8]
    origin = mi.Point3f(mi.Float(xz[:, 0].astype(np.float32)), 0.5, mi.Float(xz[:, 1].astype(np.float32)))
    si = scene.ray_intersect(mi.Ray3f(origin, mi.Vector3f(0, -1, 0)))
    cell = mi.UInt32(rng.integers(0, guide.num_cells, n).astype(np.uint32))
    u = mi.Point2f(mi.Float(rng.random(n).astype(np.float32)), mi.Float(rng.random(n).astype(np.float32)))
    ds, weight, index = lg.sample_emitter_direction(world, cell, si, u, True)
    pdf = lg.pdf_emitter_direction(world, cell, mi.Interaction3f(si), ds, ~ds.delta)
    drawn, again = np.array(ds.pdf), np.array(pdf)
    area = ~np.array(ds.delta) & (drawn > 0)
    assert area.sum() > n // 4
    # float32: the two evaluations round differently near grazing angles (2e-4 seen on one
    # machine's CPU); a density without its selection probability would be off by 1.5x or more.
    np.testing.assert_allclose(again[area], drawn[area], rtol=1e-3)
    # Delta lights (point, spot) carry no density for MIS; the weight is finite everywhere.
    assert np.isfinite(np.array(weight[0])).all()


def test_only_vertices_with_a_diffuse_lobe_use_their_cell(many_lights):
    """Glossy and other vertices select as the scene does (the scene row): a cell's mean over
    its vertices could starve the light a glossy lobe needs (light_guide.py)."""
    mi, scene = many_lights
    from worker.engine.integrators import light_guide_kernel as lg

    guide, _ = random_lights(seed=7, count=len(scene.emitters()))
    world, _ = _kernel_world(mi, scene, guide)
    cell = mi.UInt32([3, 3, 3])
    flags = mi.UInt32([int(mi.BSDFFlags.DiffuseReflection), int(mi.BSDFFlags.GlossyReflection),
                       int(mi.BSDFFlags.DiffuseReflection | mi.BSDFFlags.GlossyReflection)])
    assert np.array(lg.light_row(world, cell, flags)).tolist() == [3, guide.capacity, 3]


def test_the_light_guide_serves_scenes_of_two_to_sixty_four_emitters(tmp_path):
    from services.render_spec import GuidingSpec, RenderSpec
    from worker.engine.tile_runner import FrameRenderer

    def scene_with(lights: int):
        emitters = "".join(f'<emitter type="point"><point name="position" x="{i * 0.1}" y="1" z="0"/></emitter>'
                           for i in range(lights))
        path = tmp_path / f"lights{lights}.xml"
        path.write_text(f'<scene version="3.0.0"><sensor type="perspective"><film type="hdrfilm">'
                        f'<integer name="width" value="16"/><integer name="height" value="16"/></film></sensor>'
                        f'<shape type="rectangle"/>{emitters}</scene>')
        return FrameRenderer(path, RenderSpec(spp=4, guiding=GuidingSpec()))

    assert scene_with(1).light_prob is None
    np.testing.assert_allclose(scene_with(2).light_prob, [0.5, 0.5])
    assert scene_with(64).light_prob is not None and scene_with(65).light_prob is None
    # ... and only where the world guide is on at all.
    off = FrameRenderer(tmp_path / "lights2.xml", RenderSpec(spp=4, guiding=GuidingSpec(preset="farm")))
    assert off.light_prob is None


# ------------------------------------------------------------- the gain meter ---
def _meter_with(rng, width, height, spp, scene_sd, guided_sd, mean=1.0):
    """A GainMeter fed Gaussian samples: odd lanes (scene selection) with standard deviation
    ``scene_sd``, even lanes with ``guided_sd``, around one mean per pixel."""
    from worker.engine.guiding.gain_meter import GainMeter

    meter = GainMeter(width, height)
    pixels = np.repeat(np.arange(width * height), spp)
    lanes = np.arange(len(pixels))
    scene = (lanes & 1) == 1
    lum = mean + rng.standard_normal(len(pixels)) * np.where(scene, scene_sd, guided_sd)
    meter.add_samples(pixels, lum, scene)
    return meter, pixels, lum


def test_the_gain_meter_reads_the_ratio_of_the_two_halves_variances():
    """Known answer: samples of variance 4 (scene) and 1 (guided) around the same mean read 4,
    within 5% (40,000 samples a half: the ratio's standard error is about 1%)."""
    rng = np.random.default_rng(11)
    meter, pixels, lum = _meter_with(rng, 40, 20, 100, scene_sd=2.0, guided_sd=1.0)
    pixel_mean = np.bincount(pixels, weights=lum) / 100
    assert meter.gain(pixel_mean) == pytest.approx(4.0, rel=0.05)
    # Equal halves read 1; a meter that saw nothing reads nan (no frame decides from that).
    same, pixels, lum = _meter_with(rng, 40, 20, 100, scene_sd=1.0, guided_sd=1.0)
    assert same.gain(np.bincount(pixels, weights=lum) / 100) == pytest.approx(1.0, rel=0.05)
    from worker.engine.guiding.gain_meter import GainMeter
    assert np.isnan(GainMeter(4, 4).gain(np.zeros(16)))


def test_the_gain_meter_weighs_pixels_as_relmse_does():
    """A dark pixel's noise weighs more than the same noise on a bright one: the scene half has
    4x the variance on the dark pixels only; weighted as relMSE weighs, the dark pixels rule and
    the gain reads about 4 (the plain ratio of the variance sums would read 2.5)."""
    from worker.engine.guiding.gain_meter import GainMeter

    rng = np.random.default_rng(12)
    width, height, spp = 40, 20, 64
    dark = np.arange(width * height) % width < width // 2            # left half of the frame dark
    mean = np.where(dark, 0.05, 5.0)
    pixels = np.repeat(np.arange(width * height), spp)
    scene = (np.arange(len(pixels)) & 1) == 1
    sd = np.where(scene & dark[pixels], 0.1, 0.05)                   # scene lanes 4x the variance, dark pixels only
    lum = mean[pixels] + rng.standard_normal(len(pixels)) * sd
    meter = GainMeter(width, height)
    meter.add_samples(pixels, lum, scene)
    gain = meter.gain(np.bincount(pixels, weights=lum) / spp)
    assert 3.0 < gain < 4.2, gain   # the dark half rules: its ratio is 4 (bright pixels add 1)


def test_one_firefly_does_not_decide_the_gain():
    """Equal halves and one sample of 10^4 on a scene lane: uncapped it would read about 2,000."""
    from worker.engine.guiding.gain_meter import GainMeter

    rng = np.random.default_rng(13)
    _, pixels, lum = _meter_with(rng, 40, 20, 64, scene_sd=1.0, guided_sd=1.0)
    lum[1] += 1e4   # lane 1: a scene lane
    hot = GainMeter(40, 20)
    hot.add_samples(pixels, lum, (np.arange(len(pixels)) & 1) == 1)
    assert hot.gain(np.bincount(pixels, weights=lum) / 64) < 1.2
