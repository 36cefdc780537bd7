"""The tile runner: determinism, kernel reuse across tiles, the schedule, zero-radiance statistics."""

import numpy as np
import pytest

from services.render_spec import GuidingSpec, RenderSpec, Tile, split_tiles
from tests.worker.render_helpers import SCENES
from worker.engine.schedule import plan_iterations
from worker.engine.tile_runner import FrameRenderer, SceneError

DOOR = SCENES / "door-gap" / "scene.xml"


def test_schedule_follows_the_paper():
    # 1/8 of the budget collects, in one iteration up to 1024 spp and two above.
    plan = plan_iterations(512, GuidingSpec.paper())
    assert [(it.spp, it.collect, it.final) for it in plan] == [(64, True, False), (448, False, True)]
    plan = plan_iterations(4096, GuidingSpec.paper())
    assert [(it.spp, it.collect) for it in plan] == [(256, True), (256, True), (3584, False)]
    assert sum(it.spp for it in plan) == 4096
    # Too small a budget to collect anything: everything renders, unguided.
    assert [(it.spp, it.collect) for it in plan_iterations(4, GuidingSpec.paper())] == [(4, False)]
    assert [(it.spp, it.final) for it in plan_iterations(64, GuidingSpec(enabled=False))] == [(64, True)]


def test_same_tile_gives_identical_bytes():
    spec = RenderSpec(spp=32, resolution=(64, 36), tile_size=32)
    tile = Tile(1, 32, 0, 32, 32)
    a = FrameRenderer(DOOR, spec).render_tile(tile, ("job-a", 3))
    b = FrameRenderer(DOOR, spec).render_tile(tile, ("job-a", 3))
    assert a.rgb.tobytes() == b.rgb.tobytes()
    assert a.variance.tobytes() == b.variance.tobytes()
    assert a.spp.tobytes() == b.spp.tobytes()
    assert a.regions == b.regions
    # Another job key gives other samples.
    c = FrameRenderer(DOOR, spec).render_tile(tile, ("job-b", 3))
    assert a.rgb.tobytes() != c.rgb.tobytes()


@pytest.mark.parametrize("integrator, enabled", [("pss_guided", True), ("pss_guided", False), ("path", False)])
def test_kernels_do_not_grow_with_tiles(integrator, enabled):
    # 16 px tiles at odd offsets, and ragged edge tiles: every one must reuse the kernels of the first.
    spec = RenderSpec(spp=16, resolution=(96, 54), tile_size=16, integrator=integrator,
                      guiding=GuidingSpec.paper(enabled=enabled, collect_iterations=2, collect_fraction=0.25))
    renderer = FrameRenderer(DOOR, spec)
    tiles = split_tiles(renderer.width, renderer.height, spec.tile_size)
    assert len(tiles) == 24
    compiled = [renderer.render_tile(t, ("kernels", 0)).timings["kernels_compiled"] for t in tiles]
    # (The collection and render iterations differ in spp, so spp is not baked in either.)
    assert sum(compiled[1:]) == 0, f"kernels compiled per tile: {compiled}"
    # Another seed key must not compile either.
    again = renderer.render_tile(tiles[5], ("other", 1))
    assert again.timings["kernels_compiled"] == 0


def test_farm_preset_compiles_its_kernels_once():
    # Adaptive guiding may switch a later tile to Mitsuba's path (one more kernel, once);
    # a second pass over the same tiles with another seed compiles nothing.
    spec = RenderSpec(spp=64, resolution=(96, 54), tile_size=16, guiding=GuidingSpec(preset="farm"))
    renderer = FrameRenderer(DOOR, spec, {"frame": "5"})
    tiles = split_tiles(renderer.width, renderer.height, spec.tile_size)
    first = sum(renderer.render_tile(t, ("kernels", 0)).timings["kernels_compiled"] for t in tiles)
    second = [renderer.render_tile(t, ("kernels", 1)).timings["kernels_compiled"] for t in tiles]
    assert first <= 4 and sum(second) == 0, (first, second)


def test_stats_per_region_and_iteration():
    spec = RenderSpec(spp=64, resolution=(64, 36), tile_size=64,
                      guiding=GuidingSpec.paper(collect_iterations=2, collect_fraction=0.25))
    result = FrameRenderer(DOOR, spec, {"frame": "6"}).render_tile(Tile(0, 0, 0, 64, 36), ("stats", 0))
    assert len(result.regions) == 4 * 3  # 16 px regions over a 64x36 tile
    for region in result.regions:
        its = region["iterations"]
        assert [it["spp"] for it in its] == [8, 8, 48]
        assert [it["collect"] for it in its] == [True, True, False]
        assert all(0.0 <= it["zero_radiance_ratio"] <= 1.0 for it in its)
        assert region["tree"]["records_total"] == 16 * region["width"] * region["height"]
    assert (result.spp == 48).all()
    assert result.timings["samples"] == 64 * 64 * 36


def test_a_resolution_renders_the_scene_as_if_its_film_had_that_size():
    """A 2:1 frame of the square ``direct`` film: the camera's fov_axis rule gives the frame that
    ``mi.render`` gives the scene loaded with that film size. Against a 2048-spp ``mi.render``
    reference, the farm's 256-spp frame has the relMSE of ``mi.render``'s own 256-spp frame
    (within 30%); the square view squeezed into 2:1 would miss by far more."""
    import mitsuba as mi

    from bench.metrics import relmse

    direct = SCENES / "direct" / "scene.xml"
    renderer = FrameRenderer(direct, RenderSpec(resolution=(32, 16), spp=256, tile_size=8, integrator="path",
                                                guiding=GuidingSpec(enabled=False)))
    assert (renderer.width, renderer.height) == (32, 16)
    frame = np.zeros((16, 32, 3))
    for tile in split_tiles(32, 16, 8):
        frame[tile.y0:tile.y0 + 8, tile.x0:tile.x0 + 8] = renderer.render_tile(tile, ("resize", 0)).rgb
    scene = mi.load_file(str(direct), resx=32, resy=16)
    reference = np.array(mi.render(scene, spp=2048, seed=3))[..., :3]
    theirs = np.array(mi.render(scene, spp=256, seed=4))[..., :3]
    ours_error, their_error = relmse(frame, reference), relmse(theirs, reference)
    assert ours_error < 1.3 * their_error, (ours_error, their_error)
    squeezed = np.array(mi.render(mi.load_file(str(direct), resx=32, resy=32), spp=256, seed=5))[::2, :, :3]
    assert relmse(squeezed, reference) > 3 * their_error


def test_bad_resolution_and_missing_scene_are_clear_errors(tmp_path):
    cropped = tmp_path / "cropped.xml"
    cropped.write_text(DOOR.read_text().replace('            <rfilter type="box"/>', """            <rfilter type="box"/>
            <integer name="crop_offset_x" value="8"/><integer name="crop_offset_y" value="4"/>
            <integer name="crop_width" value="16"/><integer name="crop_height" value="8"/>"""))
    assert FrameRenderer(cropped, RenderSpec()).width == 16  # the crop window is the frame
    with pytest.raises(SceneError, match="cannot resize a film that renders a crop window"):
        FrameRenderer(cropped, RenderSpec(resolution=(64, 64)))
    with pytest.raises(SceneError, match="does not exist"):
        FrameRenderer(tmp_path / "nope.xml", RenderSpec())
    broken = tmp_path / "broken.xml"
    broken.write_text("<scene version='3.0.0'><shape type='no-such-plugin'/></scene>")
    with pytest.raises(SceneError, match="cannot load scene broken.xml"):
        FrameRenderer(broken, RenderSpec())


@pytest.mark.parametrize("integrator, enabled", [("pss_guided", True), ("path", False)])
def test_frozen_kernel_launches_give_the_same_bits(integrator, enabled):
    # dr.freeze replays recorded launches; it must not change a single pixel, on tiles of
    # several sizes (a new size records anew) and across iterations.
    spec = RenderSpec(spp=16, resolution=(96, 54), tile_size=32, integrator=integrator,
                      guiding=GuidingSpec.paper(enabled=enabled, collect_fraction=0.25))
    frozen = FrameRenderer(DOOR, spec, freeze=True)
    plain = FrameRenderer(DOOR, spec, freeze=False)
    for tile in split_tiles(96, 54, 32):
        a = frozen.render_tile(tile, ("freeze", 1))
        b = plain.render_tile(tile, ("freeze", 1))
        assert a.rgb.tobytes() == b.rgb.tobytes() and a.variance.tobytes() == b.variance.tobytes()
        assert a.regions == b.regions


def test_separate_loads_of_a_many_mesh_scene_give_identical_bytes():
    # Two workers load a scene independently: with Mitsuba's shape merging on, staircase2's
    # shapes (and emitters) came out in a different order per load, and so did the pixels.
    from tests.worker.render_helpers import SHARED_SCENES

    scene = SHARED_SCENES / "staircase2" / "scene.xml"
    if not scene.exists():
        pytest.skip(f"{scene} is absent: ../shared/scenes must lie beside the repository")
    spec = RenderSpec(spp=8, resolution=(64, 36), tile_size=32)
    tile = Tile(0, 0, 0, 32, 32)
    a = FrameRenderer(scene, spec).render_tile(tile, ("loads", 0))
    b = FrameRenderer(scene, spec).render_tile(tile, ("loads", 0))
    assert a.rgb.tobytes() == b.rgb.tobytes()


def test_spp_argument_overrides_the_spec_budget():
    spec = RenderSpec(spp=64, resolution=(64, 36), tile_size=32, guiding=GuidingSpec.paper(collect_fraction=0.25))
    renderer = FrameRenderer(DOOR, spec)
    tile = Tile(0, 0, 0, 32, 32)
    result = renderer.render_tile(tile, ("budget", 0), spp=16)
    assert result.timings["samples"] == 16 * 32 * 32
    assert (result.spp == 12).all()  # 16 - 1/4 collection
    assert renderer.render_tile(tile, ("budget", 0)).timings["samples"] == 64 * 32 * 32
    with pytest.raises(ValueError, match="spp must be >= 1"):
        renderer.render_tile(tile, ("budget", 0), spp=0)


def test_a_confined_load_renders_the_same_bytes_as_a_plain_one():
    spec = RenderSpec(spp=8, resolution=(64, 36), tile_size=32)
    tile = Tile(0, 0, 0, 32, 32)
    plain = FrameRenderer(DOOR, spec, {"frame": "4"}).render_tile(tile, ("confined", 0))
    confined = FrameRenderer(DOOR, spec, {"frame": "4"}, confine_to=DOOR.parent).render_tile(tile, ("confined", 0))
    assert plain.rgb.tobytes() == confined.rgb.tobytes()


def test_a_confined_load_refuses_files_outside_the_upload(tmp_path):
    # Defence in depth: a scene that reached a worker's cache without the API's check (or with a
    # link planted beside it) still cannot read the worker's files.
    (tmp_path / "host.ply").write_bytes(b"ply\nsecret\n")
    upload = tmp_path / "upload"
    upload.mkdir()
    text = DOOR.read_text()
    (upload / "scene.xml").write_text(text.replace(
        "</scene>", '<shape type="ply"><string name="filename" value="$mesh"/></shape></scene>'))
    for mesh in (str(tmp_path / "host.ply"), "../host.ply", "pyproject.toml"):
        with pytest.raises(SceneError, match="is not in the upload|absolute path") as caught:
            FrameRenderer(upload / "scene.xml", RenderSpec(), {"mesh": mesh}, confine_to=upload)
        assert "secret" not in str(caught.value)
    (upload / "mesh.ply").symlink_to(tmp_path / "host.ply")
    with pytest.raises(SceneError, match="'mesh.ply' is not in the upload"):
        FrameRenderer(upload / "scene.xml", RenderSpec(), {"mesh": "mesh.ply"}, confine_to=upload)


class TraceLog:
    """Wraps a tracer's ``trace`` to count its calls and keep a digest of each one's inputs and
    outputs, so that two renders that should be the same bits can say where they parted: the
    first wavefront whose inputs differ (something on the host: a guide, the numbers drawn) or
    whose outputs differ for the same inputs (the kernel). (The relay case of the test below
    failed twice in full clean runs, 2026-12-17, and never alone; the log is what the next
    failure will tell.)"""

    def __init__(self, tracer):
        self.calls = 0
        self.entries: list = []
        original = tracer.trace

        def logged_trace(*args, **kwargs):
            self.calls += 1
            out = original(*args, **kwargs)
            self.entries.append({"position": args[:6], "inputs": [self.digest(a) for a in args[6:]],
                                 "options": {k: self.digest(v) for k, v in kwargs.items()},
                                 "rgb": self.digest(out.rgb), "offsets": self.digest(out.film_offset),
                                 "records": self.digest(out.world_records)})
            return out

        tracer.trace = logged_trace

    @classmethod
    def digest(cls, value):
        import hashlib

        if isinstance(value, np.ndarray):
            return hashlib.sha1(np.ascontiguousarray(value).tobytes()).hexdigest()[:12]
        if isinstance(value, tuple):
            return tuple(cls.digest(v) for v in value)
        if hasattr(value, "prob"):  # a world guide's kernel arrays
            return tuple(cls.digest(getattr(value, name, None))
                         for name in ("prob", "threshold", "alias", "cell_alpha", "cell_radiance"))
        return None if value is None else repr(value)[:60]

    def first_difference(self, before: list) -> str:
        for index, (a, b) in enumerate(zip(before, self.entries)):
            if a != b:
                parts = [key for key in a if a[key] != b[key]]
                return f"wavefront {index} of {len(before)} differs in {parts}: before {a}, now {b}"
        return f"every one of {len(before)} wavefronts ({len(self.entries)} now) had the same inputs and outputs"


def test_interruptible_blocks_nest_and_leaving_one_restores_the_outer_check():
    # (The farm worker learns the next frame's guide inside the tile's block, with the same
    # renderer where both frames' scene parameters agree.)
    renderer = FrameRenderer(DOOR, RenderSpec(spp=4, resolution=(32, 18), tile_size=32))

    def outer():
        return False

    def inner():
        return False

    with renderer.interruptible(outer):
        with renderer.interruptible(inner):
            assert renderer.tracer.interrupt is inner and renderer.path_tracer().interrupt is inner
        assert renderer.tracer.interrupt is outer and renderer.path_tracer().interrupt is outer
    assert renderer.tracer.interrupt is None and renderer.path_tracer().interrupt is None


@pytest.mark.parametrize("preset", ["farm", "relay"])
def test_an_interrupted_tile_stops_before_its_next_wavefront_and_the_renderer_renders_on(preset):
    """FrameRenderer.interruptible: the check runs before every wavefront (the relay's frame
    learning pass included); True stops the work there, and outside the block the same renderer
    renders the same bits as one never interrupted."""
    from worker.engine.wavefront import WavefrontInterrupted

    spec = RenderSpec(spp=32, resolution=(64, 36), tile_size=32,
                      guiding=GuidingSpec(preset=preset, collect_iterations=4, collect_fraction=0.5))
    renderer = FrameRenderer(DOOR, spec)
    tile = Tile(0, 0, 0, 32, 32)
    log = TraceLog(renderer.tracer)
    clean = renderer.render_tile(tile, ("interrupt", 0))
    clean_entries, wavefronts = list(log.entries), log.calls
    assert wavefronts >= 5  # four collection passes and the render pass, at least
    checks = []

    def stop_at_the_third():
        checks.append(1)
        return len(checks) >= 3

    log.calls = 0
    renderer._frame_guides.clear()  # (the relay learns its frame guide again, interruptibly)
    with renderer.interruptible(stop_at_the_third):
        with pytest.raises(WavefrontInterrupted):
            renderer.render_tile(tile, ("interrupt", 0))
    assert len(checks) == 3 and log.calls == 3  # (the wrapper counts calls; the third launched nothing)
    assert renderer.tracer.interrupt is None
    renderer._frame_guides.clear()
    log.entries.clear()
    again = renderer.render_tile(tile, ("interrupt", 0))
    assert again.rgb.tobytes() == clean.rgb.tobytes(), log.first_difference(clean_entries)
