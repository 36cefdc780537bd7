"""The film's reconstruction filter: samples weighed as Mitsuba's film weighs them, no seams.

Known answers come from Mitsuba itself: ``mi.ImageBlock.put`` for the splat, ``mi.render`` of
the scene's own film for whole frames.
"""

from __future__ import annotations

import numpy as np
import pytest

from compositor.assembly import assemble_frame
from services.render_spec import GuidingSpec, RenderSpec, Tile, split_tiles
from worker.engine.mitsuba_env import init_mitsuba
from services.tile_result import TileResult

mi = init_mitsuba("llvm_ad_rgb", 0)

from services.tile_result import develop  # noqa: E402
from worker.engine.film_filter import FilmFilter, FilteredSums  # noqa: E402
from worker.engine.frame_guide import learn_frame_guide  # noqa: E402
from worker.engine.tile_runner import FrameRenderer  # noqa: E402

FILTERS = ["box", "tent", "gaussian", "mitchell", "catmullrom", "lanczos"]


def random_samples(rng, pixels: int, spp: int):
    offsets = rng.random((pixels * spp, 2), dtype=np.float32)
    rgb = rng.random((pixels * spp, 3)).astype(np.float32)
    return rgb, offsets


@pytest.mark.parametrize("name", FILTERS)
def test_the_splat_is_mitsubas_image_block_put(name):
    """Samples of a 13x7 rectangle at (21, 30), splatted in two bands of rows, give the sums
    Mitsuba's own ImageBlock gives the same samples (float32 accumulation there)."""
    rng = np.random.default_rng(7)
    film_filter = FilmFilter(mi.load_dict({"type": name}))
    width, height, spp, x0, y0 = 13, 7, 6, 21, 30
    rgb, offsets = random_samples(rng, width * height, spp)
    sums = FilteredSums(film_filter, x0, y0, width, height)
    split = 3 * width * spp
    sums.add_rows(0, rgb[:split], spp, offsets[:split])
    sums.add_rows(3, rgb[split:], spp, offsets[split:])

    m = film_filter.margin
    block = mi.ImageBlock([width + 2 * m, height + 2 * m], [x0 - m, y0 - m], 4,
                          None if film_filter.box else film_filter._rfilter, border=False)
    pixel = np.repeat(np.arange(width * height), spp)
    position = mi.Point2f((x0 + pixel % width).astype(np.float32) + offsets[:, 0],
                          (y0 + pixel // width).astype(np.float32) + offsets[:, 1])
    block.put(position, [mi.Float(rgb[:, c]) for c in range(3)] + [mi.Float(np.ones(len(rgb), np.float32))])
    expected = np.array(block.tensor())
    assert sums.rgb.shape == expected[..., :3].shape
    scale = np.abs(expected).max()
    np.testing.assert_allclose(sums.rgb, expected[..., :3], atol=1e-5 * scale)
    np.testing.assert_allclose(sums.weight, expected[..., 3], atol=1e-5 * scale)
    if not film_filter.box:
        assert np.abs(sums.weight[:m]).max() > 0  # the margin holds what splatted onto the neighbours


@pytest.mark.parametrize("name", ["tent", "gaussian", "lanczos"])
def test_a_frame_composed_from_tiles_is_the_frame_splatted_whole(name):
    """The same samples, splatted per tile (with margins) and assembled, or splatted as one block:
    the same pixels, tile corners included (tiles that do not divide the frame)."""
    rng = np.random.default_rng(3)
    film_filter = FilmFilter(mi.load_dict({"type": name}))
    width, height, spp = 21, 14, 4
    rgb, offsets = random_samples(rng, width * height, spp)
    rgb[:, :] *= np.repeat((np.arange(width * height) % width < 10)[:, None] * 50.0 + 1.0, spp, axis=0)
    per_pixel_rgb = rgb.reshape(height, width, spp, 3)
    per_pixel_offsets = offsets.reshape(height, width, spp, 2)
    whole = FilteredSums(film_filter, 0, 0, width, height)
    whole.add_rows(0, rgb, spp, offsets)
    whole_rgb, _, whole_weight = whole.interior()
    expected = develop(whole_rgb, whole_weight)

    results = []
    for tile in split_tiles(width, height, 8):
        window = (slice(tile.y0, tile.y0 + tile.height), slice(tile.x0, tile.x0 + tile.width))
        block = FilteredSums(film_filter, tile.x0, tile.y0, tile.width, tile.height)
        block.add_rows(0, per_pixel_rgb[window].reshape(-1, 3), spp, per_pixel_offsets[window].reshape(-1, 2))
        zeros = np.zeros((tile.height, tile.width), np.float32)
        results.append(TileResult(tile=tile, rgb=np.zeros((tile.height, tile.width, 3), np.float32),
                                  spp=zeros.astype(np.uint32), variance=zeros,
                                  rgb_sum=block.rgb.astype(np.float32), weight_sum=block.weight.astype(np.float32),
                                  margin=film_filter.margin))
    rgb_frame, _, _, _ = assemble_frame(width, height, results[::-1])  # in any order
    np.testing.assert_allclose(rgb_frame, expected, rtol=2e-5, atol=1e-6)
    # ... and through the bytes a worker sends.
    again, _, _, _ = assemble_frame(width, height, [TileResult.from_bytes(r.to_bytes()) for r in results])
    assert again.tobytes() == rgb_frame.tobytes()


EDGE_SCENE = """<scene version="3.0.0">
    <integrator type="path"><integer name="max_depth" value="2"/></integrator>
    <sensor type="orthographic">
        <transform name="to_world"><lookat origin="0, 0, 5" target="0, 0, 0" up="0, 1, 0"/></transform>
        <film type="hdrfilm">
            <integer name="width" value="16"/><integer name="height" value="16"/>
            <rfilter type="{filter}"/>
        </film>
        <sampler type="independent"><integer name="sample_count" value="16"/></sampler>
    </sensor>
    <!-- A bright half-plane whose edge runs through the frame's centre, the corner of its four
         8x8 tiles, at 30 degrees. -->
    <shape type="rectangle">
        <transform name="to_world">
            <scale value="10"/><translate x="10"/><rotate z="1" angle="30"/>
        </transform>
        <emitter type="area"><rgb name="radiance" value="4"/></emitter>
    </shape>
</scene>
"""


@pytest.mark.parametrize("name,integrator", [("gaussian", "path"), ("tent", "path"), ("gaussian", "pss_guided")])
def test_a_high_contrast_edge_across_a_tile_corner_renders_as_mitsubas_film(tmp_path, name, integrator):
    """Four 8x8 tiles and one 16x16 tile of the same frame, rendered by the farm (Mitsuba's path
    through the farm's tiles, and the default relay preset), against
    ``mi.render`` of the scene's own film (16384 spp): every pixel within 0.06 of the
    reference's 4 (the position noise of 4096 spp is about 0.01 at the edge; a box filter, or a
    tile without its neighbours' margins, misses by 0.3 or more there)."""
    scene_path = tmp_path / "edge.xml"
    scene_path.write_text(EDGE_SCENE.format(filter=name))
    reference = np.array(mi.render(mi.load_file(str(scene_path)), spp=16384, seed=11))[..., :3]
    assert 0.5 < reference.mean() < 3.5  # the edge is in the frame

    for tile_size in (8, 16):
        guiding = GuidingSpec(enabled=False) if integrator == "path" else GuidingSpec()
        spec = RenderSpec(spp=4096, tile_size=tile_size, integrator=integrator, guiding=guiding)
        renderer = FrameRenderer(scene_path, spec)
        tiles = split_tiles(16, 16, tile_size)
        frame_guide = learn_frame_guide(renderer, ("edge", tile_size), 4096) if renderer.frame_scoped_world else None
        rgb, _, _, _ = assemble_frame(16, 16, [renderer.render_tile(t, ("edge", tile_size), frame_guide=frame_guide)
                                               for t in tiles])
        error = np.abs(rgb - reference)
        assert error.max() < 0.06, (tile_size, error.max(), np.unravel_index(error.argmax(), error.shape[:2]))
        assert renderer.film_filter.margin >= 1


def test_a_box_filter_frame_is_the_pixels_own_samples():
    """With the box filter the margin is 0 and a tile's sums are its pixel means with weight 1
    (the frame is what it was before filters)."""
    film_filter = FilmFilter(mi.load_dict({"type": "box"}))
    assert film_filter.box and film_filter.margin == 0
    tile = Tile(index=0, x0=0, y0=0, width=2, height=1)
    result = TileResult(tile=tile, rgb=np.array([[[1, 2, 3], [4, 5, 6]]], np.float32),
                        spp=np.ones((1, 2), np.uint32), variance=np.zeros((1, 2), np.float32))
    rgb, _, _, _ = assemble_frame(2, 1, [result])
    assert rgb.tobytes() == result.rgb.tobytes()


def test_the_learning_samples_in_the_image_are_splatted_with_the_film_filter_too(tmp_path):
    """A relay frame that drops its guide puts its learning pass's sample per pixel in the image
    beside the tiles' own (frame_guide.image_share): with a tent filter, as filter-weighted sums
    over the whole frame, shipped with the guide's bytes, which each tile adds on its own pixels
    with the count weights of combine "all": (64 x the farm preset's sums + the learning's) / 65."""
    from tests.worker.render_helpers import SCENES

    scene = tmp_path / "direct-tent.xml"
    scene.write_text((SCENES / "direct" / "scene.xml").read_text().replace('<rfilter type="box"/>',
                                                                             '<rfilter type="tent"/>'))
    spec = RenderSpec(spp=64, resolution=(32, 32), tile_size=16,
                      guiding=GuidingSpec(preset="relay", world_cells=8, world_min_records=4))
    relay = FrameRenderer(scene, spec)
    assert relay.film_filter.margin == 1
    guide = learn_frame_guide(relay, ("seed", 1), 64)
    assert not guide.pays
    shipped = relay.load_frame_guide(guide.to_bytes())
    learnt = shipped.learning_image
    assert learnt.count == 1 and learnt.filtered_rgb.shape == (32, 32, 3)
    np.testing.assert_array_equal(learnt.filtered_weight, guide.learning_image.filtered_weight)
    # One sample per pixel, each splatting weights that sum to about 1 over its neighbours.
    assert 0.7 < learnt.filtered_weight[1:-1, 1:-1].mean() < 1.3

    farm = FrameRenderer(scene, spec.model_copy(update={"guiding": GuidingSpec(preset="farm")}))
    results = []
    for tile in split_tiles(32, 32, 16):
        ours, theirs = relay.render_tile(tile, ("seed", 1), frame_guide=shipped), farm.render_tile(tile, ("seed", 1))
        learnt_rgb, learnt_weight = np.zeros_like(ours.rgb_sum), np.zeros_like(ours.weight_sum)
        frame = (slice(tile.y0, tile.y0 + 16), slice(tile.x0, tile.x0 + 16))
        learnt_rgb[1:17, 1:17], learnt_weight[1:17, 1:17] = learnt.filtered_rgb[frame], learnt.filtered_weight[frame]
        # (theirs: the farm preset's 64 spp, each sample weighing 1/64; ours: each of 65 weighing 1/65)
        np.testing.assert_allclose(ours.rgb_sum, (64 * theirs.rgb_sum.astype(np.float64) + learnt_rgb) / 65,
                                   rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(ours.weight_sum, (64 * theirs.weight_sum.astype(np.float64) + learnt_weight) / 65,
                                   rtol=1e-4, atol=1e-6)
        results.append(ours)
    rgb, spp, _, _ = assemble_frame(32, 32, results)
    assert np.isfinite(rgb).all() and (spp == 65).all()
