"""Frozen recording with several scenes loaded in one process (worker/engine/live_scenes.py).

A traced virtual call over BSDFs dispatches over every BSDF of the process; a frozen function
reaches only what its inputs lead to. A second loaded scene whose unreferenced BSDF (an unnamed
bumpmap around a named BSDF: ``../shared/scenes/freeze-repro``) no input led to made Dr.Jit's
recording fail, and the tile then traced every wavefront anew. These tests fail on that fallback.
"""

import logging

import pytest

from services.render_spec import GuidingSpec, RenderSpec, Tile
from tests.worker.render_helpers import SHARED_SCENES
from worker.engine import live_scenes
from worker.engine.tile_runner import FrameRenderer

REPRO = SHARED_SCENES / "freeze-repro" / "scene.xml"
TORUS = SHARED_SCENES / "torus" / "scene.xml"
CORNELL = SHARED_SCENES / "cornell-box" / "scene.xml"

pytestmark = pytest.mark.skipif(not REPRO.exists(), reason=f"{REPRO} is absent: ../shared/scenes must lie "
                                                           "beside the repository")

SPEC = RenderSpec(spp=8, resolution=(32, 32), tile_size=32, guiding=GuidingSpec())
TILE = Tile(0, 0, 0, 32, 32)


def render_recorded(renderer: FrameRenderer, caplog) -> dict:
    """Render one tile; fail if any of its kernels could not be recorded. Returns its timings."""
    with caplog.at_level(logging.WARNING, logger="pssfarm.worker"):
        result = renderer.render_tile(TILE, ("recording", 0))
    failures = [r.getMessage() for r in caplog.records if "frozen recording failed" in r.getMessage()]
    assert not failures, failures
    assert result.timings["kernel_unrecorded"] is False
    return result.timings


def test_a_scene_knows_its_unreferenced_top_level_objects():
    mi = FrameRenderer(CORNELL, SPEC).mi  # the variant is set
    repro = mi.load_file(str(REPRO))
    assert [obj.class_name() for obj in live_scenes.unreferenced_objects(repro)] == ["BumpMap"]
    assert live_scenes.unreferenced_objects(mi.load_file(str(CORNELL))) == ()


def test_the_reproducer_records_while_a_second_copy_is_loaded(caplog):
    first = FrameRenderer(REPRO, SPEC)
    second = FrameRenderer(REPRO, SPEC)
    render_recorded(second, caplog)
    render_recorded(first, caplog)  # and the first copy with the second one alive


def test_torus_records_when_it_is_not_the_first_scene_of_its_process(caplog):
    # As in `bench quality` (the reference first, then each method) and in a long-lived worker.
    earlier = FrameRenderer(REPRO, SPEC)
    render_recorded(earlier, caplog)
    render_recorded(FrameRenderer(TORUS, SPEC), caplog)


def test_a_scene_loaded_bare_needs_its_holder_and_the_fallback_says_so(caplog):
    renderer = FrameRenderer(REPRO, SPEC)
    bare = renderer.mi.load_file(str(REPRO))  # not through FrameRenderer: nothing knows it
    with caplog.at_level(logging.WARNING, logger="pssfarm.worker"):
        unrecorded = FrameRenderer(REPRO, SPEC).render_tile(TILE, ("recording", 0))
    assert unrecorded.timings["kernel_unrecorded"] is True  # the stats say so ...
    assert sum("frozen recording failed" in r.getMessage() for r in caplog.records) >= 1  # ... and the log
    caplog.clear()
    held = live_scenes.SceneHolder(bare)  # noqa: F841 - registered while it lives
    timings = render_recorded(FrameRenderer(REPRO, SPEC), caplog)
    # Same bits whether the kernel was recorded or traced anew.
    recorded = FrameRenderer(REPRO, SPEC).render_tile(TILE, ("recording", 0))
    assert recorded.rgb.tobytes() == unrecorded.rgb.tobytes()
    assert timings["samples"] == unrecorded.timings["samples"]


def test_a_collecting_wavefront_never_replays_a_render_recording_of_its_size():
    # Dr.Jit 1.5 replayed a render-mode recording, traced twice, for a collecting call of the same
    # wavefront size (no record outputs); each kernel mode is its own frozen function now.
    from tests.worker.render_helpers import SCENES

    door = SCENES / "door-gap" / "scene.xml"
    spec = RenderSpec(spp=4, resolution=(32, 32), tile_size=32, guiding=GuidingSpec())
    frozen, plain = FrameRenderer(door, spec, {"frame": "3"}), FrameRenderer(door, spec, {"frame": "3"}, freeze=False)
    world = frozen.new_world_guide()
    for _ in range(2):
        frozen.tracer.trace(0, 0, 32, 32, 1, 7, world=world.arrays)
    got = frozen.tracer.trace(0, 0, 32, 32, 1, 8, world=world.arrays, collect_world=True)
    want = plain.tracer.trace(0, 0, 32, 32, 1, 8, world=plain.new_world_guide().arrays, collect_world=True)
    assert got.world_records is not None and len(got.world_records[0]) > 0
    for mine, theirs in zip(got.world_records[:2], want.world_records[:2]):
        assert mine.tobytes() == theirs.tobytes()
    assert got.rgb.tobytes() == want.rgb.tobytes()


ORTHOGRAPHIC = """<scene version="3.0.0">
    <sensor type="orthographic">
        <float name="near_clip" value="0.5"/><float name="far_clip" value="50"/>
        <transform name="to_world"><lookat origin="1, 2, 5" target="0, 0, 0" up="0, 1, 0"/>
            <scale value="1.5"/></transform>
        <film type="hdrfilm"><integer name="width" value="32"/><integer name="height" value="16"/>
            <rfilter type="box"/>CROP</film>
    </sensor>
    <shape type="sphere"><float name="radius" value="0.8"/><bsdf type="diffuse"/></shape>
    <shape type="rectangle"><transform name="to_world"><scale value="4"/><translate z="-1"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.2, 0.5, 0.3"/></bsdf></shape>
    <emitter type="constant"/>
</scene>
"""
CROP = """<integer name="crop_offset_x" value="5"/><integer name="crop_offset_y" value="3"/>
          <integer name="crop_width" value="20"/><integer name="crop_height" value="10"/>"""


THIN_LENS = ORTHOGRAPHIC.replace('<sensor type="orthographic">', """<sensor type="thinlens">
        <float name="aperture_radius" value="0.2"/><float name="focus_distance" value="4"/>
        <float name="fov" value="35"/><string name="fov_axis" value="FOV_AXIS"/>""").replace(
    '<scale value="1.5"/>', "")  # (a thin lens allows no scale in its to_world)


@pytest.mark.parametrize("camera", [ORTHOGRAPHIC] + [THIN_LENS.replace("FOV_AXIS", a) for a in ("x", "y", "smaller")],
                         ids=["orthographic", "thinlens fov x", "thinlens fov y", "thinlens fov smaller"])
@pytest.mark.parametrize("crop", ["", CROP], ids=["full film", "crop window"])
def test_the_rays_the_farm_makes_for_a_camera_are_its_own_sample_rays(camera, crop):
    import mitsuba as mi
    import numpy as np

    from worker.engine.camera_rays import camera_inputs, camera_ray

    FrameRenderer(CORNELL, SPEC)  # (sets the variant)
    sensor = mi.load_string(camera.replace("CROP", crop)).sensors()[0]
    rng = np.random.default_rng(7)
    film_pos = mi.Point2f(rng.random(4096), rng.random(4096))
    aperture = mi.Point2f(rng.random(4096), rng.random(4096))
    time = mi.Float(0.25)
    own, own_weight = sensor.sample_ray(time, 0.0, film_pos, aperture)
    made, made_weight = camera_ray(sensor, time, film_pos, aperture, camera_inputs(sensor))
    np.testing.assert_allclose(np.array(made.o), np.array(own.o), atol=1e-5)
    np.testing.assert_allclose(np.array(made.d), np.array(own.d), atol=1e-6)
    np.testing.assert_allclose(np.array(made.maxt), np.array(own.maxt), rtol=1e-6)
    np.testing.assert_array_equal(np.array(made.time), np.array(own.time))
    np.testing.assert_array_equal(np.array(made_weight), np.array(own_weight))


@pytest.mark.parametrize("camera", [ORTHOGRAPHIC, THIN_LENS.replace("FOV_AXIS", "x")], ids=["orthographic", "thinlens"])
def test_a_scene_seen_by_an_orthographic_or_thin_lens_camera_records_and_renders_what_mitsuba_renders(
        camera, tmp_path, caplog):
    # Mitsuba 3.9's orthographic and thin-lens cameras read a transform their traverse does not
    # list: recorded through their own sample_ray, every tile fell back to the unfrozen trace.
    import mitsuba as mi
    import numpy as np

    from services.render_spec import split_tiles

    scene = tmp_path / "camera.xml"
    scene.write_text(camera.replace("CROP", ""))
    spec = RenderSpec(spp=64, tile_size=16, guiding=GuidingSpec(preset="farm"))
    renderer = FrameRenderer(scene, spec)
    image = np.zeros((16, 32, 3))
    for tile in split_tiles(32, 16, 16):
        with caplog.at_level(logging.WARNING, logger="pssfarm.worker"):
            result = renderer.render_tile(tile, ("ortho", 0))
        assert result.timings["kernel_unrecorded"] is False
        image[tile.y0:tile.y0 + tile.height, tile.x0:tile.x0 + tile.width] = result.rgb
    assert "frozen recording failed" not in caplog.text
    reference = np.array(mi.render(mi.load_file(str(scene)), spp=1024, integrator=mi.load_dict({"type": "path"})))[..., :3]
    # The sphere, the ground and the sky where Mitsuba has them: the mean of each row and of each
    # column within 5% (64 spp against 1024; a mirrored or shifted camera is off by far more).
    np.testing.assert_allclose(image.mean(axis=(1, 2)), reference.mean(axis=(1, 2)), rtol=0.05)
    np.testing.assert_allclose(image.mean(axis=(0, 2)), reference.mean(axis=(0, 2)), rtol=0.05)


def lamp_scene(folder, shape: str = "cube"):
    """A scene lit only by an area light of ``shape`` whose radiance is a texture (a noise EXR)."""
    import mitsuba as mi
    import numpy as np

    FrameRenderer(CORNELL, SPEC)  # (sets the variant)
    texture = np.random.default_rng(3).random((16, 16, 3)).astype(np.float32) * 4
    mi.Bitmap(texture).write(str(folder / "lamp.exr"))
    scene = folder / "lamp.xml"
    scene.write_text(f"""<scene version="3.0.0">
        <sensor type="perspective"><transform name="to_world"><lookat origin="1, 2, 5" target="0, 0, 0" up="0, 1, 0"/>
            </transform><film type="hdrfilm"><integer name="width" value="32"/><integer name="height" value="32"/></film>
        </sensor>
        <shape type="{shape}"><transform name="to_world"><scale value="0.5"/><translate y="1.5"/></transform>
            <emitter type="area"><texture type="bitmap" name="radiance"><string name="filename" value="lamp.exr"/>
            </texture></emitter></shape>
        <shape type="sphere"><float name="radius" value="0.6"/><bsdf type="roughplastic"/></shape>
        <shape type="rectangle"><transform name="to_world"><scale value="4"/><rotate x="1" angle="-90"/>
            <translate y="-0.6"/></transform><bsdf type="diffuse"/></shape>
    </scene>""")
    return scene


@pytest.mark.parametrize("shape", ["rectangle", "cube"], ids=["rectangle", "mesh"])
def test_a_scene_lit_by_a_textured_area_light_records_with_the_unfrozen_bits(shape, tmp_path, caplog):
    # Mitsuba builds a textured emitter's sampling distribution on its first sampling call: made
    # inside the recording, it made every tile fall back (worker/engine/lazy_emitters.py).
    scene = lamp_scene(tmp_path, shape)
    recorded = render_recorded(FrameRenderer(scene, SPEC), caplog)
    assert recorded["samples"] > 0
    frozen = FrameRenderer(scene, SPEC).render_tile(TILE, ("lamp", 0))
    unfrozen = FrameRenderer(scene, SPEC, freeze=False).render_tile(TILE, ("lamp", 0))
    assert frozen.rgb.tobytes() == unfrozen.rgb.tobytes() and frozen.rgb.mean() > 0


def test_a_recording_that_fails_on_lazily_built_state_records_at_its_second_try(tmp_path, caplog, monkeypatch):
    # Without lazy_emitters' warm-up the textured lamp's first recording fails; that wavefront is
    # traced unfrozen (which builds the lamp's distribution), and the next one records.
    from worker.engine import wavefront

    scene = lamp_scene(tmp_path)
    expected = FrameRenderer(scene, SPEC, freeze=False).render_tile(TILE, ("lazy", 0))
    monkeypatch.setattr(wavefront, "build_emitter_sampling", lambda scene: 0)
    renderer = FrameRenderer(scene, SPEC)
    with caplog.at_level(logging.INFO, logger="pssfarm.worker"):
        first = renderer.render_tile(TILE, ("lazy", 0))
    assert "frozen recording failed" in caplog.text and "recorded at the second try" in caplog.text
    assert renderer.tracer.recording_failure is None and renderer.tracer._body is not wavefront._trace_body
    assert first.rgb.tobytes() == expected.rgb.tobytes()
    caplog.clear()
    second = render_recorded(renderer, caplog)  # every later wavefront replays its recording
    assert second["kernel_unrecorded"] is False
