"""Work a scene cannot use is skipped (worker/engine/scene_features.py): tiles that see only the
background, frames with nothing to guide. Each skip is exact: checked against rays and pixels."""

from __future__ import annotations

import numpy as np
import pytest

from compositor.assembly import assemble_frame, summarize
from services.render_spec import RenderSpec, split_tiles
from worker.engine.scene_features import frustum_misses_box
from worker.engine.tile_runner import FrameRenderer

SCENE = """<scene version="3.0.0">
  <sensor type="perspective">
    <float name="fov" value="40"/>
    <transform name="to_world"><lookat origin="0, 0, 5" target="0, 0, 0" up="0, 1, 0"/></transform>
    <film type="hdrfilm"><integer name="width" value="96"/><integer name="height" value="64"/>
      <rfilter type="box"/></film>
  </sensor>
  <emitter type="constant"><rgb name="radiance" value="0.25, 0.5, 0.75"/></emitter>
  <shape type="sphere"><float name="radius" value="0.6"/>{bsdf}</shape>
  {extra}
</scene>"""


def write_scene(tmp_path, bsdf='<bsdf type="diffuse"/>', extra="", name="scene.xml"):
    path = tmp_path / name
    path.write_text(SCENE.format(bsdf=bsdf, extra=extra))
    return path


def test_the_frustum_test_has_known_answers():
    origin = np.zeros(3)
    # A frustum looking down -z, 10 degrees each way.
    t = np.tan(np.radians(10))
    dirs = np.array([[-t, t, -1], [t, t, -1], [t, -t, -1], [-t, -t, -1]])
    box = lambda lo, hi: np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])  # noqa: E731
                                   for z in (lo[2], hi[2])], dtype=float)
    assert not frustum_misses_box(origin, dirs, box((-1, -1, -6), (1, 1, -4)))   # straight ahead
    assert not frustum_misses_box(origin, dirs, box((-50, -50, -60), (50, 50, 60)))  # around the camera
    assert frustum_misses_box(origin, dirs, box((-1, -1, 4), (1, 1, 6)))          # behind it
    assert frustum_misses_box(origin, dirs, box((3, -1, -6), (5, 1, -4)))         # off to the right
    assert frustum_misses_box(origin, dirs, box((-1, 3, -6), (1, 5, -4)))         # above
    # Grazing: the box reaches just inside the right-hand plane (x = t z at z = -5: 0.88).
    assert not frustum_misses_box(origin, dirs, box((0.87, -1, -6), (3, 1, -4)))


def test_tiles_that_see_only_the_background_render_fewer_samples_and_the_environments_exact_value(tmp_path):
    spec = RenderSpec(spp=64, tile_size=16, background_spp=4)
    renderer = FrameRenderer(write_scene(tmp_path), spec)
    mi, scene, sensor = renderer.mi, renderer.scene, renderer.sensor
    tiles = split_tiles(96, 64, 16)
    background = {t.index for t in tiles if renderer.background_only(t)}
    # Checked against rays: no tile with a camera ray that hits anything is called background
    # (rays through a 9 x 9 grid of each tile's points, edges included), and the test is useful:
    # the sphere covers the middle, most tiles around it are background.
    for t in tiles:
        xs, ys = np.meshgrid(np.linspace(t.x0, t.x0 + t.width, 9) / 96, np.linspace(t.y0, t.y0 + t.height, 9) / 64)
        rays = sensor.sample_ray(0.0, 0.5, mi.Point2f(xs.ravel(), ys.ravel()), mi.Point2f(0.5, 0.5))[0]
        hits = np.array(scene.ray_test(rays))
        if hits.any():
            assert t.index not in background, t
    assert 8 <= len(background) <= len(tiles) - 4, background

    results = [renderer.render_tile(t, ("bg", 0)) for t in tiles]
    assembled = assemble_frame(96, 64, results)
    env = np.array([0.25, 0.5, 0.75])
    for t, result in zip(tiles, results):
        if t.index in background:
            assert result.timings["background_only"] and (result.spp == 4).all()
            np.testing.assert_allclose(result.rgb, np.broadcast_to(env, result.rgb.shape), rtol=1e-6)
        else:
            assert not result.timings["background_only"] and (result.spp >= 64).all()  # (+ learning samples)
    assert summarize(assembled[3])["background_tiles"] == len(background)
    # Off: every tile renders its spp.
    full = FrameRenderer(write_scene(tmp_path), spec.model_copy(update={"background_spp": None}))
    assert not any(full.background_only(t) for t in tiles)


@pytest.mark.parametrize("bsdf, extra, skip", [
    ('<bsdf type="dielectric"/>', "", "guiding: no BSDF has a non-delta lobe"),
])
def test_a_frame_with_nothing_to_guide_renders_with_mitsubas_path_and_says_so(tmp_path, bsdf, extra, skip):
    spec = RenderSpec(spp=16, tile_size=32)
    renderer = FrameRenderer(write_scene(tmp_path, bsdf, extra), spec)
    assert renderer.features.nothing_to_guide and not renderer.frame_scoped_world
    result = renderer.render_tile(split_tiles(96, 64, 32)[1], ("skip", 0))
    assert result.timings["scene_skips"] == [skip]
    assert result.timings["frame_guide_s"] == 0.0  # no learning pass
    assert all(region["iterations"][-1]["sampler"] == "path" for region in result.regions)


def test_a_scene_without_emitters_skips_guiding_and_is_black(tmp_path):
    path = tmp_path / "dark.xml"
    path.write_text(SCENE.format(bsdf='<bsdf type="diffuse"/>', extra="").replace(
        '<emitter type="constant"><rgb name="radiance" value="0.25, 0.5, 0.75"/></emitter>', ""))
    renderer = FrameRenderer(path, RenderSpec(spp=8, tile_size=32))
    assert renderer.features.emitters == 0 and renderer.features.skips == ["guiding and NEE: the scene has no emitter"]
    assert renderer.features.nothing_to_guide and not renderer.frame_scoped_world
    result = renderer.render_tile(split_tiles(96, 64, 32)[1], ("dark", 0))
    assert (result.rgb == 0).all()
    assert result.timings["frame_guide_s"] == 0.0  # no learning pass
    assert all(region["iterations"][-1]["sampler"] == "path" for region in result.regions)
