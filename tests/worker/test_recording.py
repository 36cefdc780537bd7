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
